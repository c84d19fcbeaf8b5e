//! Python values to and from the `proto` types. Arrays (points, depths, twists) go through
//! numpy, each copied once; configurations, session states and other documents through
//! Python's `json`, since they are read once and are the protocol's JSON anyway.

use numpy::{AllowTypeChange, PyArrayLike1, PyArrayLike2};
use pyo3::prelude::*;
use pyo3::types::PyString;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::errors::invalid;

/// Points of shape (N, 2), px; a row with a NaN is a point out of view.
pub fn points(
    py: Python<'_>,
    points: PyArrayLike2<'_, f64, AllowTypeChange>,
) -> PyResult<Vec<Option<[f64; 2]>>> {
    let a = points.as_array();
    if a.ncols() != 2 {
        return Err(invalid(
            py,
            format!("points: shape {:?}, not (N, 2)", a.shape()),
        ));
    }
    Ok(a.rows()
        .into_iter()
        .map(|r| {
            let (u, v) = (r[0], r[1]);
            (!u.is_nan() && !v.is_nan()).then_some([u, v])
        })
        .collect())
}

/// Set-point points: (N, 2), none out of view.
pub fn setpoint_points(
    py: Python<'_>,
    given: PyArrayLike2<'_, f64, AllowTypeChange>,
) -> PyResult<Vec<[f64; 2]>> {
    points(py, given)?
        .into_iter()
        .collect::<Option<Vec<_>>>()
        .ok_or_else(|| invalid(py, "a set-point's points are all in view: no NaN"))
}

/// One value per point; NaN where there is none.
pub fn per_point(values: PyArrayLike1<'_, f64, AllowTypeChange>) -> Vec<Option<f64>> {
    values
        .as_array()
        .iter()
        .map(|&z| (!z.is_nan()).then_some(z))
        .collect()
}

/// A twist from six numbers: linear (m/s), then angular (rad/s).
pub fn twist(
    py: Python<'_>,
    values: PyArrayLike1<'_, f64, AllowTypeChange>,
) -> PyResult<proto::Twist> {
    let a = values.as_array();
    if a.len() != 6 {
        return Err(invalid(
            py,
            format!(
                "a twist is six numbers (vx, vy, vz, wx, wy, wz), not {}",
                a.len()
            ),
        ));
    }
    Ok(proto::Twist {
        linear: [a[0], a[1], a[2]],
        angular: [a[3], a[4], a[5]],
    })
}

/// A pose from seven numbers: `x, y, z` (m) and the quaternion `qx, qy, qz, qw`.
pub fn pose(
    py: Python<'_>,
    values: PyArrayLike1<'_, f64, AllowTypeChange>,
) -> PyResult<proto::Pose> {
    let a = values.as_array();
    if a.len() != 7 {
        return Err(invalid(
            py,
            format!(
                "a pose is seven numbers (x, y, z, qx, qy, qz, qw), not {}",
                a.len()
            ),
        ));
    }
    Ok(proto::Pose {
        position: [a[0], a[1], a[2]],
        orientation: [a[3], a[4], a[5], a[6]],
    })
}

/// `value` as the Python object its JSON is (dicts, lists, numbers, strings).
pub fn to_python<'py, T: Serialize>(py: Python<'py>, value: &T) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(value)
        .map_err(|e| pyo3::exceptions::PyRuntimeError::new_err(e.to_string()))?;
    py.import("json")?.call_method1("loads", (text,))
}

/// A Python object (a dict, say) read as a `T`, through its JSON; `what` names it in the
/// error.
pub fn from_python<T: DeserializeOwned>(
    py: Python<'_>,
    what: &str,
    value: &Bound<'_, PyAny>,
) -> PyResult<T> {
    let text: String = py
        .import("json")?
        .call_method1("dumps", (value,))
        .map_err(|e| invalid(py, format!("{what}: not JSON: {e}")))?
        .extract()?;
    serde_json::from_str(&text).map_err(|e| invalid(py, format!("{what}: {e}")))
}

/// A session configuration: a dict, or the path of a TOML (or JSON) file of one.
pub fn config(py: Python<'_>, value: &Bound<'_, PyAny>) -> PyResult<proto::SessionConfig> {
    let os = py.import("os")?;
    let is_path =
        value.is_instance_of::<PyString>() || value.is_instance(&os.getattr("PathLike")?)?;
    if !is_path {
        return from_python(py, "the session configuration", value);
    }
    let path: std::path::PathBuf = os.call_method1("fspath", (value,))?.extract()?;
    let text = std::fs::read_to_string(&path)
        .map_err(|e| invalid(py, format!("{}: {e}", path.display())))?;
    let read = if path.extension().is_some_and(|e| e == "json") {
        serde_json::from_str(&text).map_err(|e| e.to_string())
    } else {
        toml::from_str(&text).map_err(|e| e.to_string())
    };
    read.map_err(|e| invalid(py, format!("{}: {e}", path.display())))
}
