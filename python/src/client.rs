//! `Client`: a connection to the service over HTTP or zenoh, with every call of the Rust
//! client. Each call waits with the GIL released; the twist of a step is the Rust client's,
//! bit for bit (the same code makes and reads the messages).

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use numpy::{AllowTypeChange, PyArrayLike1, PyArrayLike2, PyReadonlyArrayDyn};
use proto::frame::{FrameHeader, ImageEncoding};
use pyo3::prelude::*;
use servo_client::{Credentials, ZenohOptions};
use servo_vision::PixelFormat;

use crate::convert::{self, to_python};
use crate::errors::{OrRaise, invalid};
use crate::result::StepResult;
use crate::runtime::wait;
use crate::streams::{Events, Results};
use crate::vision::pixels;

fn timeout(py: Python<'_>, seconds: f64) -> PyResult<Duration> {
    Duration::try_from_secs_f64(seconds)
        .map_err(|_| invalid(py, format!("timeout {seconds} s: a duration, in seconds")))
}

/// A connection to `servo-server`: `Client.http(...)` or `Client.zenoh(...)`.
///
/// Sessions are made with `create` or `configure` (a dict, or the path of a TOML file, as
/// docs/protocol.md describes them), stepped with `step` (points, px) or `step_image` (a
/// camera frame), and followed with `subscribe` and `events`. Every failure raises a
/// `servo_client.ServoError`, whose `code` is the service's error code.
#[pyclass(module = "servo_client", frozen)]
pub struct Client {
    inner: Arc<servo_client::Client>,
    /// The `seq` of each session's next measurement when the caller gives none.
    next_seq: Mutex<HashMap<String, u64>>,
    door: String,
}

impl Client {
    fn made(inner: servo_client::Client, door: String) -> Client {
        Client {
            inner: Arc::new(inner),
            next_seq: Mutex::new(HashMap::new()),
            door,
        }
    }

    /// A session made afresh counts from 0 again.
    fn forget_seq(&self, id: &str) {
        self.next_seq
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .remove(id);
    }

    /// `given`, or the session's next one from this client.
    fn seq(&self, id: &str, given: Option<u64>) -> u64 {
        let mut next = self.next_seq.lock().unwrap_or_else(|e| e.into_inner());
        let counter = next.entry(id.to_string()).or_insert(0);
        let seq = given.unwrap_or(*counter);
        *counter = seq.wrapping_add(1);
        seq
    }
}

#[pymethods]
impl Client {
    /// Over HTTP(S): `url` like `http://127.0.0.1:8700`; `token` for a service that needs
    /// one (an operator's or a viewer's); `ca`, over https://, the PEM file of the authority
    /// that signed the service's certificate.
    #[staticmethod]
    #[pyo3(signature = (url = "http://127.0.0.1:8700", *, token = None, ca = None))]
    fn http(
        py: Python<'_>,
        url: &str,
        token: Option<String>,
        ca: Option<std::path::PathBuf>,
    ) -> PyResult<Client> {
        let inner = match ca {
            None => servo_client::Client::http(url, token),
            Some(ca) => servo_client::Client::https(url, token, Some(&ca)),
        }
        .or_raise(py)?;
        Ok(Client::made(inner, format!("http {url}")))
    }

    /// Over zenoh: `connect`, the service's (or a router's) endpoints, like
    /// `tcp/127.0.0.1:7447`; `mode` `peer` or `client`; `prefix` the service's key prefix;
    /// `compact` for the compact binary encoding (the same values, read and written faster);
    /// `express` to send each measurement at once (off lets zenoh batch, for many robots on
    /// one session); `user` and `password` to log in (the service's `[zenoh.auth]`);
    /// `services` the ids of the services whose twists count (empty: any);
    /// `config_file` a zenoh configuration file applied first (TLS, say);
    /// `multicast_scouting` to find the service by multicast (off by default).
    #[staticmethod]
    #[pyo3(signature = (connect = vec!["tcp/127.0.0.1:7447".to_string()], *, mode = "peer", prefix = "servo", compact = false, express = true, user = None, password = None, services = Vec::new(), config_file = None, multicast_scouting = false))]
    #[allow(clippy::too_many_arguments)]
    fn zenoh(
        py: Python<'_>,
        connect: Vec<String>,
        mode: &str,
        prefix: &str,
        compact: bool,
        express: bool,
        user: Option<String>,
        password: Option<String>,
        services: Vec<String>,
        config_file: Option<std::path::PathBuf>,
        multicast_scouting: bool,
    ) -> PyResult<Client> {
        let options = ZenohOptions {
            connect: connect.clone(),
            mode: mode.to_string(),
            multicast_scouting,
            prefix: prefix.to_string(),
            express,
            compact,
            credentials: user.map(|user| Credentials {
                user,
                password: password.unwrap_or_default(),
            }),
            services,
            config_file,
        };
        let inner = wait(py, servo_client::Client::zenoh(&options)).or_raise(py)?;
        Ok(Client::made(inner, format!("zenoh {}", connect.join(","))))
    }

    /// Creates a session from `config` (a dict, or the path of a TOML or JSON file); its
    /// `id` names it (over HTTP the service picks one when there is none). Returns the
    /// session's state.
    fn create<'py>(
        &self,
        py: Python<'py>,
        config: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let config = convert::config(py, config)?;
        let info = wait(py, self.inner.create(&config)).or_raise(py)?;
        self.forget_seq(&info.id);
        to_python(py, &info)
    }

    /// Creates session `id` or replaces its configuration (and state) with `config` (a
    /// dict, or the path of a TOML or JSON file). Returns the session's state.
    fn configure<'py>(
        &self,
        py: Python<'py>,
        id: &str,
        config: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let config = convert::config(py, config)?;
        let info = wait(py, self.inner.configure(id, &config)).or_raise(py)?;
        self.forget_seq(id);
        to_python(py, &info)
    }

    /// Deletes session `id`.
    fn delete(&self, py: Python<'_>, id: &str) -> PyResult<()> {
        wait(py, self.inner.delete(id)).or_raise(py)?;
        self.forget_seq(id);
        Ok(())
    }

    /// Every session (of every service on the zenoh network): `{"sessions": [...]}`.
    fn list<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let list = wait(py, self.inner.list()).or_raise(py)?;
        to_python(py, &list)
    }

    /// Session `id`'s configuration, liveness, estimates and last result.
    fn state<'py>(&self, py: Python<'py>, id: &str) -> PyResult<Bound<'py, PyAny>> {
        let info = wait(py, self.inner.state(id)).or_raise(py)?;
        to_python(py, &info)
    }

    /// The last `last` steps of session `id`, oldest first.
    #[pyo3(signature = (id, last = 100))]
    fn history<'py>(&self, py: Python<'py>, id: &str, last: usize) -> PyResult<Bound<'py, PyAny>> {
        let history = wait(py, self.inner.history(id, last)).or_raise(py)?;
        to_python(py, &history)
    }

    /// Back to the initial depth estimates.
    fn reset(&self, py: Python<'_>, id: &str) -> PyResult<()> {
        wait(py, self.inner.reset(id)).or_raise(py)
    }

    /// Sets session `id`'s set-point: `points`, the desired points, shape (N, 2), px; or
    /// `tags`, the poses its tags should have (a list of dicts: `{"id": 7, "distance": 0.3}`,
    /// with `offset` and `roll_deg`, or `{"id": 7, "pose": {"position": [...],
    /// "orientation": [x, y, z, w]}}`, m). Returns `{"setpoint": id, "points": [...]}`.
    #[pyo3(signature = (id, points = None, *, tags = None))]
    fn set_setpoint<'py>(
        &self,
        py: Python<'py>,
        id: &str,
        points: Option<PyArrayLike2<'py, f64, AllowTypeChange>>,
        tags: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let setpoint = match (points, tags) {
            (Some(points), None) => proto::Setpoint::points(convert::setpoint_points(py, points)?),
            (None, Some(tags)) => proto::Setpoint {
                points: Vec::new(),
                tags: convert::from_python(py, "tags", tags)?,
            },
            _ => return Err(invalid(py, "a set-point is points or tags: one of them")),
        };
        let accepted = wait(py, self.inner.set_setpoint(id, &setpoint)).or_raise(py)?;
        to_python(py, &accepted)
    }

    /// Teaches session `id` its set-point from a goal image (uint8, (H, W) grey or (H, W, 3)
    /// RGB), taken where the robot should end up: every one of the session's tags must be
    /// in it. Returns `{"setpoint": id, "points": [...]}`.
    fn teach<'py>(
        &self,
        py: Python<'py>,
        id: &str,
        image: PyReadonlyArrayDyn<'py, u8>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let p = pixels(py, &image)?;
        drop(image);
        let header = raw_header(0, &p);
        let accepted = wait(py, self.inner.teach(id, &header, &p.bytes)).or_raise(py)?;
        to_python(py, &accepted)
    }

    /// One measurement of session `id`, and its twist: `points`, shape (N, 2), px (the
    /// camera's, through its lens), a row of NaN for a point out of view; `depths`, shape
    /// (N,), m, for the `known_depth` law (NaN where unknown); `velocity`, the camera twist
    /// measured over the last period (vx, vy, vz m/s, wx, wy, wz rad/s); `stamp_ns`, when
    /// the image was taken (ns); `tool_pose`, the tool's pose in the robot's base frame (x,
    /// y, z m, qx, qy, qz, qw), for a session whose `twist_frame` is `base`; `seq`, the
    /// sample's number (by default this client's next for the session, from 0); `timeout`,
    /// s. A refused measurement raises `Rejected` (and the service commands no motion).
    /// `velocity` is in the session's `velocity_frame` (its `twist_frame` by default).
    #[pyo3(signature = (id, points, *, depths = None, velocity = None, stamp_ns = None, tool_pose = None, seq = None, timeout = 1.0))]
    #[allow(clippy::too_many_arguments)]
    fn step<'py>(
        &self,
        py: Python<'py>,
        id: &str,
        points: PyArrayLike2<'py, f64, AllowTypeChange>,
        depths: Option<PyArrayLike1<'py, f64, AllowTypeChange>>,
        velocity: Option<PyArrayLike1<'py, f64, AllowTypeChange>>,
        stamp_ns: Option<i64>,
        tool_pose: Option<PyArrayLike1<'py, f64, AllowTypeChange>>,
        seq: Option<u64>,
        timeout: f64,
    ) -> PyResult<StepResult> {
        let limit = self::timeout(py, timeout)?;
        let m = proto::Measurement {
            points: convert::points(py, points)?,
            depths: depths.map(convert::per_point),
            velocity: velocity.map(|v| convert::twist(py, v)).transpose()?,
            stamp_ns,
            depth_priors: None,
            tool_pose: tool_pose.map(|p| convert::pose(py, p)).transpose()?,
            seq: self.seq(id, seq),
        };
        let result = wait(py, self.inner.step(id, &m, limit)).or_raise(py)?;
        Ok(StepResult::new(py, result))
    }

    /// One camera frame of session `id` (a session of tags: its `features`), and its twist:
    /// `image` uint8, (H, W) grey or (H, W, 3) RGB; the service finds the tags and steps on
    /// their corners (the result's `detections`). `velocity`, `stamp_ns`, `tool_pose`, `seq`
    /// and `timeout` as for `step`.
    #[pyo3(signature = (id, image, *, velocity = None, stamp_ns = None, tool_pose = None, seq = None, timeout = 2.0))]
    #[allow(clippy::too_many_arguments)]
    fn step_image<'py>(
        &self,
        py: Python<'py>,
        id: &str,
        image: PyReadonlyArrayDyn<'py, u8>,
        velocity: Option<PyArrayLike1<'py, f64, AllowTypeChange>>,
        stamp_ns: Option<i64>,
        tool_pose: Option<PyArrayLike1<'py, f64, AllowTypeChange>>,
        seq: Option<u64>,
        timeout: f64,
    ) -> PyResult<StepResult> {
        let limit = self::timeout(py, timeout)?;
        let tool_pose = tool_pose.map(|p| convert::pose(py, p)).transpose()?;
        let p = pixels(py, &image)?;
        drop(image);
        let mut header = raw_header(self.seq(id, seq), &p);
        header.stamp_ns = stamp_ns;
        header.velocity = velocity.map(|v| convert::twist(py, v)).transpose()?;
        header.tool_pose = tool_pose;
        let result = wait(py, self.inner.step_frame(id, &header, &p.bytes, limit)).or_raise(py)?;
        Ok(StepResult::new(py, result))
    }

    /// Every result of session `id` from now on, refusals included, as an iterator (and an
    /// async iterator); a reader that falls behind loses the oldest.
    fn subscribe(&self, py: Python<'_>, id: &str) -> PyResult<Results> {
        let client = self.inner.clone();
        let id = id.to_string();
        let stream = wait(py, async move { client.subscribe(&id).await }).or_raise(py)?;
        Ok(Results::new(stream))
    }

    /// Session `id`'s live events (`session`, `step`, `setpoint`, ...), over HTTP, as an
    /// iterator (and an async iterator) of `Event`s.
    fn events(&self, py: Python<'_>, id: &str) -> PyResult<Events> {
        let stream = wait(py, self.inner.events(id)).or_raise(py)?;
        Ok(Events::new(stream))
    }

    /// Closes the connection (a zenoh session ends; bounded in time). Calls after it fail.
    fn close(&self, py: Python<'_>) {
        let client = self.inner.clone();
        wait(py, async move {
            if let Some(z) = client.zenoh_transport() {
                z.close().await;
            }
        });
    }

    fn __enter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    fn __exit__(
        &self,
        py: Python<'_>,
        _kind: Option<&Bound<'_, PyAny>>,
        _value: Option<&Bound<'_, PyAny>>,
        _traceback: Option<&Bound<'_, PyAny>>,
    ) {
        self.close(py);
    }

    fn __repr__(&self) -> String {
        format!("Client({})", self.door)
    }
}

/// The header of raw pixels `p`, sample `seq`.
fn raw_header(seq: u64, p: &crate::vision::Pixels) -> FrameHeader {
    let encoding = match p.format {
        PixelFormat::Mono8 => ImageEncoding::Mono8,
        PixelFormat::Rgb8 => ImageEncoding::Rgb8,
        PixelFormat::Bgr8 => ImageEncoding::Bgr8,
    };
    FrameHeader::raw(seq, encoding, p.width as u32, p.height as u32)
}
