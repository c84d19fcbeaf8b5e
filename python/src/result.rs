//! `StepResult`: what the service answered to one measurement or frame, its arrays as
//! numpy arrays, the rest as attributes; `to_dict()` has all of it as the protocol's JSON.

use numpy::PyArray1;
use pyo3::prelude::*;

use crate::convert::to_python;
use crate::vision::Detection;

/// Snake-case name of a serde enum, as the protocol spells it.
pub fn name_of<T: serde::Serialize + std::fmt::Debug>(value: &T) -> String {
    match serde_json::to_value(value) {
        Ok(serde_json::Value::String(s)) => s,
        _ => format!("{value:?}"),
    }
}

fn per_point<'py>(py: Python<'py>, values: &[Option<f64>]) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_iter(py, values.iter().map(|z| z.unwrap_or(f64::NAN)))
}

/// The result of one step: the twist to apply and the step's report.
#[pyclass(module = "servo_client", frozen)]
pub struct StepResult {
    inner: proto::StepResult,
    /// The twist to apply, shape (6,): vx, vy, vz (m/s), wx, wy, wz (rad/s), in `frame`
    /// (the session's `twist_frame`); zero unless `status` allows motion.
    #[pyo3(get)]
    twist: Py<PyArray1<f64>>,
    /// Each point's depth after the step, m, shape (N,); NaN where unknown.
    #[pyo3(get)]
    depths: Py<PyArray1<f64>>,
    /// Each depth's standard deviation, m, shape (N,), for the `observer` law; None for the
    /// others.
    #[pyo3(get)]
    depth_std: Option<Py<PyArray1<f64>>>,
    /// Why the twist is what it is: `tracking`, `converged`, `frozen`, `holding`,
    /// `singular`, `too_few_points`, `stalled` (or `rejected`, in a live stream's result).
    #[pyo3(get)]
    status: String,
    /// What the depth estimator did: `updated`, `tracking_only`, `frozen`, `not_run`.
    #[pyo3(get)]
    estimator: String,
}

impl StepResult {
    pub fn new(py: Python<'_>, inner: proto::StepResult) -> StepResult {
        let t = &inner.twist;
        let twist = [
            t.linear[0],
            t.linear[1],
            t.linear[2],
            t.angular[0],
            t.angular[1],
            t.angular[2],
        ];
        StepResult {
            twist: PyArray1::from_slice(py, &twist).unbind(),
            depths: per_point(py, &inner.depths).unbind(),
            depth_std: inner.depth_std.as_ref().map(|s| per_point(py, s).unbind()),
            status: name_of(&inner.status),
            estimator: name_of(&inner.estimator),
            inner,
        }
    }
}

#[pymethods]
impl StepResult {
    /// The session the result is for.
    #[getter]
    fn session(&self) -> &str {
        &self.inner.session
    }

    /// The measurement's `seq` (None when it could not be read).
    #[getter]
    fn seq(&self) -> Option<u64> {
        self.inner.seq
    }

    /// RMS of the points' image errors after the step, px; None with no point in view.
    #[getter]
    fn image_error_rms(&self) -> Option<f64> {
        self.inner.image_error.map(|e| e.rms_px)
    }

    /// Norm of the image error after the step, px; None with no point in view.
    #[getter]
    fn image_error_norm(&self) -> Option<f64> {
        self.inner.image_error.map(|e| e.norm_px)
    }

    /// The Lyapunov function V = |p~|^2, px^2; None with no point in view.
    #[getter]
    fn lyapunov(&self) -> Option<f64> {
        self.inner.lyapunov
    }

    /// Points in view this step.
    #[getter]
    fn visible_points(&self) -> usize {
        self.inner.visible_points
    }

    /// Whether the twist was scaled down to the velocity limits.
    #[getter]
    fn saturated(&self) -> bool {
        self.inner.saturated
    }

    /// Whether the acceleration or jerk limit held the twist back from the one computed.
    #[getter]
    fn shaped(&self) -> bool {
        self.inner.shaped
    }

    /// The frame `twist` is in: `camera`, `tool` or `base`.
    #[getter]
    fn frame(&self) -> &'static str {
        self.inner.frame.as_str()
    }

    /// The singularity speed factor applied, 1 = full speed.
    #[getter]
    fn slowdown(&self) -> f64 {
        self.inner.slowdown
    }

    /// 2-norm condition number of the interaction matrix; None when infinite.
    #[getter]
    fn condition_number(&self) -> Option<f64> {
        self.inner.condition_number
    }

    /// Whether the step moves the camera: its twist is not zero. A `converged` step still
    /// moves a little; under acceleration limits a `too_few_points` or `singular` one moves
    /// while the twist ramps down.
    #[getter]
    fn moving(&self) -> bool {
        let t = &self.inner.twist;
        t.linear.iter().chain(&t.angular).any(|c| *c != 0.0)
    }

    /// For a step from a camera frame: the tags found in it; None otherwise.
    #[getter]
    fn detections(&self, py: Python<'_>) -> PyResult<Option<Vec<Py<Detection>>>> {
        self.inner
            .detections
            .as_ref()
            .map(|found| {
                found
                    .iter()
                    .map(|d| {
                        Py::new(
                            py,
                            Detection::new(
                                py,
                                d.id,
                                d.corners,
                                d.centre,
                                d.decision_margin,
                                d.hamming,
                            ),
                        )
                    })
                    .collect()
            })
            .transpose()
    }

    /// Everything the service answered, as the protocol's JSON (docs/protocol.md).
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_python(py, &self.inner)
    }

    fn __repr__(&self) -> String {
        let t = &self.inner.twist;
        format!(
            "StepResult(session={:?}, seq={}, status={:?}, twist=[{:.6}, {:.6}, {:.6}, {:.6}, {:.6}, {:.6}], image_error_rms={})",
            self.inner.session,
            self.inner.seq.map_or("None".to_string(), |s| s.to_string()),
            self.status,
            t.linear[0],
            t.linear[1],
            t.linear[2],
            t.angular[0],
            t.angular[1],
            t.angular[2],
            self.inner
                .image_error
                .map_or("None".to_string(), |e| format!("{:.3}", e.rms_px))
        )
    }
}
