//! A client of `servo-server`: one API over two transports, zenoh and HTTP, chosen when the
//! client is made. It speaks only the `proto` types.
//!
//! Over zenoh (what a robot uses: measurements out, twists back, no HTTP needed):
//!
//! ```no_run
//! use std::time::Duration;
//! use servo_client::{Client, ZenohOptions};
//! # async fn run() -> Result<(), servo_client::ClientError> {
//! let client = Client::zenoh(&ZenohOptions::connect("tcp/127.0.0.1:7447")).await?;
//! let camera = proto::Camera::pinhole(800.0, 800.0, 320.0, 240.0);
//! let mut config = proto::SessionConfig::new(camera, 4);
//! config.id = Some("arm1".into());
//! config.setpoint = Some(vec![[300.0, 200.0], [340.0, 200.0], [340.0, 280.0], [300.0, 280.0]]);
//! client.configure("arm1", &config).await?;
//! let m = proto::Measurement {
//!     seq: 0,
//!     points: vec![Some([290.0, 190.0]), Some([335.0, 195.0]), Some([345.0, 285.0]), Some([295.0, 290.0])],
//!     depths: None,
//!     velocity: None,
//!     stamp_ns: None,
//!     depth_priors: None,
//!     tool_pose: None,
//! };
//! let result = client.step("arm1", &m, Duration::from_millis(100)).await?;
//! println!("move the camera with {:?}", result.twist);
//! # Ok(()) }
//! ```
//!
//! Over HTTP (what tools and people use):
//!
//! ```no_run
//! use std::time::Duration;
//! use servo_client::Client;
//! # async fn run() -> Result<(), servo_client::ClientError> {
//! let client = Client::http("http://127.0.0.1:8700", None)?;
//! let camera = proto::Camera::pinhole(800.0, 800.0, 320.0, 240.0);
//! let mut config = proto::SessionConfig::new(camera, 4);
//! config.id = Some("cam1".into());
//! config.law = proto::LawConfig::FixedDepth { depth: 0.4, at: proto::InteractionAt::Current };
//! config.setpoint = Some(vec![[300.0, 200.0], [340.0, 200.0], [340.0, 280.0], [300.0, 280.0]]);
//! client.create(&config).await?;
//! let m = proto::Measurement {
//!     seq: 0,
//!     points: vec![Some([290.0, 190.0]), Some([335.0, 195.0]), Some([345.0, 285.0]), Some([295.0, 290.0])],
//!     depths: None,
//!     velocity: None,
//!     stamp_ns: None,
//!     depth_priors: None,
//!     tool_pose: None,
//! };
//! let result = client.step("cam1", &m, Duration::from_secs(1)).await?;
//! println!("{:?}: move the camera with {:?}", result.status, result.twist);
//! # Ok(()) }
//! ```
//!
//! Both examples run as written against a service, in the end-to-end tests
//! (`tests/tests/client.rs`).

#![warn(missing_docs)]

pub mod error;
pub mod event_stream;
pub mod http;
pub mod zenoh_transport;

use std::time::Duration;

use hyper::Method;
use proto::keys::SessionQuery;
use proto::{
    History, Measurement, SessionConfig, SessionInfo, SessionList, Setpoint, StepResult, keys,
};
use tokio::sync::mpsc;

pub use error::ClientError;
pub use zenoh_transport::{Credentials, ZenohOptions};

use crate::http::HttpTransport;
use crate::zenoh_transport::ZenohTransport;

/// How long calls other than `step` wait for the service.
pub const CALL_TIMEOUT: Duration = Duration::from_secs(5);
/// How long a goal image may take: up to 32 MiB sent, read and searched for tags.
pub const GOAL_IMAGE_TIMEOUT: Duration = Duration::from_secs(20);

enum Transport {
    Http(HttpTransport),
    Zenoh(ZenohTransport),
}

/// A connection to the service.
pub struct Client {
    transport: Transport,
}

fn checked(id: &str) -> Result<&str, ClientError> {
    if keys::valid_session_id(id) {
        Ok(id)
    } else {
        Err(ClientError::InvalidArgument(format!(
            "invalid session id {id:?}: use 1 to 64 of A-Z a-z 0-9 - _ ."
        )))
    }
}

fn expect<T>(value: Option<T>) -> Result<T, ClientError> {
    value.ok_or_else(|| ClientError::Protocol("empty answer".into()))
}

/// How an image goes over HTTP: its content type, and for raw pixels the query parameters
/// that say what they are.
fn image_params(h: &proto::frame::FrameHeader) -> (Vec<String>, &'static str) {
    use proto::frame::ImageEncoding;
    match h.encoding {
        ImageEncoding::Jpeg => (Vec::new(), "image/jpeg"),
        ImageEncoding::Png => (Vec::new(), "image/png"),
        raw => {
            let mut params = vec![
                format!("encoding={}", raw.name()),
                format!("width={}", h.width),
                format!("height={}", h.height),
            ];
            if h.stride != 0 {
                params.push(format!("stride={}", h.stride));
            }
            (params, "application/octet-stream")
        }
    }
}

/// The route and content type of a goal image over HTTP.
fn goal_image_request(id: &str, h: &proto::frame::FrameHeader) -> (String, &'static str) {
    let (params, content_type) = image_params(h);
    let mut path = format!("/v1/sessions/{id}/setpoint");
    if !params.is_empty() {
        path += &format!("?{}", params.join("&"));
    }
    (path, content_type)
}

/// The route and content type of a frame over HTTP: what its header says, in the query.
fn frame_request(id: &str, h: &proto::frame::FrameHeader) -> (String, &'static str) {
    let (params, content_type) = image_params(h);
    let mut path = format!("/v1/sessions/{id}/images?seq={}", h.seq);
    for p in params {
        path += &format!("&{p}");
    }
    if let Some(stamp) = h.stamp_ns {
        path += &format!("&stamp_ns={stamp}");
    }
    if let Some(v) = h.velocity {
        path += &format!("&velocity={}", joined(v.linear.iter().chain(&v.angular)));
    }
    if let Some(depths) = &h.depths {
        let d: Vec<String> = depths
            .iter()
            .map(|z| z.map_or("nan".to_string(), |z| z.to_string()))
            .collect();
        path += &format!("&depths={}", d.join(","));
    }
    if let Some(p) = h.tool_pose {
        path += &format!(
            "&tool_pose={}",
            joined(p.position.iter().chain(&p.orientation))
        );
    }
    (path, content_type)
}

/// Numbers as a query parameter takes them: comma separated, each exactly.
fn joined<'a>(numbers: impl Iterator<Item = &'a f64>) -> String {
    numbers.map(f64::to_string).collect::<Vec<_>>().join(",")
}

/// How long a subscription over HTTP waits before it opens its stream again.
const REOPEN_AFTER: Duration = Duration::from_millis(250);

fn events_path(id: &str) -> String {
    format!("/v1/sessions/{id}/events")
}

/// Passes the results of a session's `step` events to `tx` until nobody reads them or the
/// session is gone, opening the stream again each time it ends (the service restarted).
async fn follow_steps(
    http: HttpTransport,
    id: String,
    mut events: http::EventStream,
    tx: mpsc::Sender<StepResult>,
) {
    loop {
        loop {
            let next = tokio::select! {
                next = events.next() => next,
                () = tx.closed() => return,
            };
            match next {
                Ok(Some(event)) if event.name == "step" => {
                    match serde_json::from_str::<proto::StepEvent>(&event.data) {
                        // A slow reader loses old twists rather than hold up the stream.
                        Ok(step) => drop(tx.try_send(step.result)),
                        Err(e) => tracing::warn!(error = %e, "unreadable step event skipped"),
                    }
                }
                Ok(Some(event)) if event.name == "deleted" => return,
                Ok(Some(_)) => {}
                Ok(None) | Err(_) => break,
            }
        }
        events = loop {
            tokio::select! {
                () = tokio::time::sleep(REOPEN_AFTER) => {}
                () = tx.closed() => return,
            }
            match http.events(&events_path(&id), Some(&id)).await {
                Ok(events) => break events,
                Err(ClientError::UnknownSession(_)) => return,
                Err(e) => tracing::debug!(error = %e, "the session's stream: trying again"),
            }
        };
    }
}

/// Results of one session as they are produced.
pub struct TwistStream {
    rx: mpsc::Receiver<StepResult>,
}

impl TwistStream {
    /// The next result; `None` when the client is gone.
    pub async fn next(&mut self) -> Option<StepResult> {
        self.rx.recv().await
    }
}

impl Client {
    /// Over HTTP, `base` like `http://127.0.0.1:8700`; `token` for a service that needs one.
    pub fn http(base: &str, token: Option<String>) -> Result<Self, ClientError> {
        Ok(Self {
            transport: Transport::Http(HttpTransport::new(base, token)?),
        })
    }

    /// Over HTTPS (or HTTP), trusting the authority whose certificate is the PEM file `ca`
    /// (cargo feature `tls`).
    pub fn https(
        base: &str,
        token: Option<String>,
        ca: Option<&std::path::Path>,
    ) -> Result<Self, ClientError> {
        Ok(Self {
            transport: Transport::Http(HttpTransport::with_ca(base, token, ca)?),
        })
    }

    /// Over zenoh.
    pub async fn zenoh(options: &ZenohOptions) -> Result<Self, ClientError> {
        Ok(Self {
            transport: Transport::Zenoh(ZenohTransport::open(options).await?),
        })
    }

    /// A session's live events (`session`, `step`, `setpoint`, ...: docs/protocol.md), over
    /// HTTP; the zenoh door has no streams of its own ([`Client::subscribe`] has the
    /// results over either).
    pub async fn events(&self, id: &str) -> Result<http::EventStream, ClientError> {
        let id = checked(id)?;
        match &self.transport {
            Transport::Http(h) => h.events(&events_path(id), Some(id)).await,
            Transport::Zenoh(_) => Err(ClientError::InvalidArgument(
                "a session's live events are on the HTTP door (--http)".into(),
            )),
        }
    }

    /// The zenoh transport, for what only zenoh has (a robot's liveliness token).
    pub fn zenoh_transport(&self) -> Option<&ZenohTransport> {
        match &self.transport {
            Transport::Zenoh(z) => Some(z),
            Transport::Http(_) => None,
        }
    }

    /// Creates a session (`config.id` names it, or the service picks an id). Over zenoh the
    /// id is required, and an existing session of that id is reconfigured.
    pub async fn create(&self, config: &SessionConfig) -> Result<SessionInfo, ClientError> {
        match &self.transport {
            Transport::Http(h) => expect(
                h.call(
                    Method::POST,
                    "/v1/sessions",
                    Some(config),
                    None,
                    CALL_TIMEOUT,
                )
                .await?,
            ),
            Transport::Zenoh(_) => {
                let id = config.id.as_deref().ok_or_else(|| {
                    ClientError::InvalidArgument("over zenoh a session needs an id".into())
                })?;
                self.configure(id, config).await
            }
        }
    }

    /// Creates the session `id` or replaces its configuration (and state).
    pub async fn configure(
        &self,
        id: &str,
        config: &SessionConfig,
    ) -> Result<SessionInfo, ClientError> {
        let id = checked(id)?;
        match &self.transport {
            Transport::Http(h) => expect(
                h.call(
                    Method::PUT,
                    &format!("/v1/sessions/{id}"),
                    Some(config),
                    Some(id),
                    CALL_TIMEOUT,
                )
                .await?,
            ),
            Transport::Zenoh(z) => {
                z.query(
                    keys::config(z.prefix(), id),
                    Some(config),
                    Some(id),
                    CALL_TIMEOUT,
                )
                .await
            }
        }
    }

    /// Deletes the session.
    pub async fn delete(&self, id: &str) -> Result<(), ClientError> {
        self.act::<proto::Deleted>(id, Method::DELETE, "", SessionQuery::Delete)
            .await
    }

    /// A call that changes a session: HTTP `method` on `/v1/sessions/{id}{http_suffix}`
    /// (answered with no body), or a `get` on `<prefix>/sessions/<id>/<leaf>` answered with
    /// an `A`.
    async fn act<A: serde::de::DeserializeOwned>(
        &self,
        id: &str,
        method: Method,
        http_suffix: &str,
        query: SessionQuery,
    ) -> Result<(), ClientError> {
        let id = checked(id)?;
        match &self.transport {
            Transport::Http(h) => {
                let path = format!("/v1/sessions/{id}{http_suffix}");
                h.call::<(), serde_json::Value>(method, &path, None, Some(id), CALL_TIMEOUT)
                    .await?;
            }
            Transport::Zenoh(z) => {
                let key = keys::session_query(z.prefix(), id, query);
                z.query::<(), A>(key, None, Some(id), CALL_TIMEOUT).await?;
            }
        }
        Ok(())
    }

    /// Sets the session's set-point: desired points in pixels (`Setpoint::points`), or the
    /// poses its tags should have (`tags`). The answer has the desired points it now has.
    pub async fn set_setpoint(
        &self,
        id: &str,
        setpoint: &Setpoint,
    ) -> Result<proto::SetpointAccepted, ClientError> {
        let id = checked(id)?;
        let answer = match &self.transport {
            Transport::Http(h) => {
                h.call(
                    Method::PUT,
                    &format!("/v1/sessions/{id}/setpoint"),
                    Some(setpoint),
                    Some(id),
                    CALL_TIMEOUT,
                )
                .await?
            }
            Transport::Zenoh(z) => Some(
                z.query(
                    keys::setpoint(z.prefix(), id),
                    Some(setpoint),
                    Some(id),
                    CALL_TIMEOUT,
                )
                .await?,
            ),
        };
        // An older service answers 204, without the points.
        Ok(answer.unwrap_or_else(|| proto::SetpointAccepted {
            setpoint: id.to_string(),
            points: setpoint.points.clone(),
        }))
    }

    /// Teaches the session its set-point from a goal image: the image the camera takes where
    /// the robot should end up, in which the service finds every one of the session's tags.
    /// `header` says what `image` is (its `seq` is not read). The answer has the desired
    /// points the tags gave.
    pub async fn teach(
        &self,
        id: &str,
        header: &proto::frame::FrameHeader,
        image: &[u8],
    ) -> Result<proto::SetpointAccepted, ClientError> {
        let id = checked(id)?;
        match &self.transport {
            Transport::Zenoh(z) => {
                z.query_bytes(
                    keys::setpoint(z.prefix(), id),
                    Some(header.encode(image)),
                    Some(id),
                    GOAL_IMAGE_TIMEOUT,
                )
                .await
            }
            Transport::Http(h) => {
                let (path, content_type) = goal_image_request(id, header);
                let body = bytes::Bytes::copy_from_slice(image);
                expect(
                    h.call_with(
                        Method::PUT,
                        &path,
                        (content_type, body),
                        Some(id),
                        GOAL_IMAGE_TIMEOUT,
                    )
                    .await?,
                )
            }
        }
    }

    /// Sends a measurement and waits up to `timeout` for its twist. A refused measurement is
    /// [`ClientError::Rejected`] (the service then commands no motion).
    pub async fn step(
        &self,
        id: &str,
        m: &Measurement,
        timeout: Duration,
    ) -> Result<StepResult, ClientError> {
        let id = checked(id)?;
        match &self.transport {
            Transport::Http(h) => expect(
                h.call(
                    Method::POST,
                    &format!("/v1/sessions/{id}/measurements"),
                    Some(m),
                    Some(id),
                    timeout,
                )
                .await?,
            ),
            Transport::Zenoh(z) => z.step(id, m, timeout).await,
        }
    }

    /// Sends a camera frame of a session whose points the service finds (`features`), and
    /// waits up to `timeout` for its step; the result carries the tags found. `header`
    /// says what `image` is (raw pixels and their size, or a JPEG or PNG file) and holds the
    /// measurement's `seq`, stamp, velocity and depths.
    pub async fn step_frame(
        &self,
        id: &str,
        header: &proto::frame::FrameHeader,
        image: &[u8],
        timeout: Duration,
    ) -> Result<StepResult, ClientError> {
        let id = checked(id)?;
        match &self.transport {
            Transport::Zenoh(z) => z.step_frame(id, header, image, timeout).await,
            Transport::Http(h) => {
                let (path, content_type) = frame_request(id, header);
                let body = bytes::Bytes::copy_from_slice(image);
                expect(
                    h.call_with(Method::POST, &path, (content_type, body), Some(id), timeout)
                        .await?,
                )
            }
        }
    }

    /// Every result of the session from now on, refusals included: over zenoh the twists
    /// published on its key; over HTTP the `step` events of its live stream, which is
    /// opened again when the service comes back. A reader that falls behind loses the
    /// oldest results rather than hold anything up.
    pub async fn subscribe(&self, id: &str) -> Result<TwistStream, ClientError> {
        let id = checked(id)?.to_string();
        match &self.transport {
            Transport::Zenoh(z) => Ok(TwistStream {
                rx: z.subscribe(&id).await?,
            }),
            Transport::Http(h) => {
                let events = h.events(&events_path(&id), Some(&id)).await?;
                let (tx, rx) = mpsc::channel(64);
                tokio::spawn(follow_steps(h.clone(), id, events, tx));
                Ok(TwistStream { rx })
            }
        }
    }

    /// The session's configuration, liveness, estimates and last result.
    pub async fn state(&self, id: &str) -> Result<SessionInfo, ClientError> {
        let id = checked(id)?;
        match &self.transport {
            Transport::Http(h) => expect(
                h.call::<(), _>(
                    Method::GET,
                    &format!("/v1/sessions/{id}"),
                    None,
                    Some(id),
                    CALL_TIMEOUT,
                )
                .await?,
            ),
            Transport::Zenoh(z) => {
                z.query::<(), _>(keys::state(z.prefix(), id), None, Some(id), CALL_TIMEOUT)
                    .await
            }
        }
    }

    /// Every session: of every service on the zenoh network, whichever door asks (each
    /// summary's `service` says which serves it).
    pub async fn list(&self) -> Result<SessionList, ClientError> {
        match &self.transport {
            Transport::Http(h) => expect(
                h.call::<(), _>(Method::GET, "/v1/sessions", None, None, CALL_TIMEOUT)
                    .await?,
            ),
            Transport::Zenoh(z) => z.list(CALL_TIMEOUT).await,
        }
    }

    /// The last `last` steps of the session's history, oldest first.
    pub async fn history(&self, id: &str, last: usize) -> Result<History, ClientError> {
        let id = checked(id)?;
        match &self.transport {
            Transport::Http(h) => expect(
                h.call::<(), _>(
                    Method::GET,
                    &format!("/v1/sessions/{id}/history?last={last}"),
                    None,
                    Some(id),
                    CALL_TIMEOUT,
                )
                .await?,
            ),
            Transport::Zenoh(z) => {
                let key = keys::session_query(z.prefix(), id, SessionQuery::History);
                z.query(
                    key,
                    Some(&proto::HistoryQuery { last: Some(last) }),
                    Some(id),
                    CALL_TIMEOUT,
                )
                .await
            }
        }
    }

    /// Back to the initial depth estimates.
    pub async fn reset(&self, id: &str) -> Result<(), ClientError> {
        self.act::<proto::Reset>(id, Method::POST, "/reset", SessionQuery::Reset)
            .await
    }

    /// Closes the transport (bounded in time).
    pub async fn close(self) {
        if let Transport::Zenoh(z) = &self.transport {
            z.close().await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frames_query_carries_what_its_header_does() {
        let header = proto::frame::FrameHeader {
            velocity: Some(proto::Twist {
                linear: [0.1, 0.0, -0.5],
                angular: [0.0, 0.25, 0.0],
            }),
            tool_pose: Some(proto::Pose {
                position: [0.5, -0.25, 1.0],
                orientation: [0.0, 0.6, 0.0, 0.8],
            }),
            ..proto::frame::FrameHeader::file(7, proto::frame::ImageEncoding::Png)
        };
        let (path, content_type) = frame_request("arm", &header);
        assert_eq!(content_type, "image/png");
        assert!(path.starts_with("/v1/sessions/arm/images?seq=7"), "{path}");
        assert!(path.contains("&velocity=0.1,0,-0.5,0,0.25,0"), "{path}");
        assert!(
            path.contains("&tool_pose=0.5,-0.25,1,0,0.6,0,0.8"),
            "{path}"
        );
    }
}
