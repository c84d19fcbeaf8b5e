//! The live streams of the HTTP door, as server-sent events (`text/event-stream`):
//!
//! - `GET /v1/sessions/{id}/events`: first `session` (the session as it is), then, in order,
//!   `step` ([`proto::StepEvent`]), `setpoint`, `reset`, `configured` (the new
//!   [`proto::SessionInfo`]), `lagged` when the viewer fell behind, and `deleted`, after
//!   which the stream ends.
//! - `GET /v1/events`: `sessions` ([`proto::SessionList`]) every `interval_ms`.
//!
//! A viewer never holds up a step: [`crate::viewers`] drops what a slow one cannot take.

use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

use axum::extract::{Path, State};
use axum::response::sse::{Event, KeepAlive, Sse};
use futures_util::Stream;
use futures_util::stream;
use serde::Deserialize;
use utoipa::IntoParams;

use super::{ApiError, ApiQuery, HttpState};
use crate::engine::Engine;
use crate::viewers::{Next, Receiver, SessionEvent};
use proto::{ErrorCode, SessionList};

/// Comments sent on a quiet stream, so that proxies and browsers keep it open.
const KEEP_ALIVE: Duration = Duration::from_secs(15);

/// How often a viewer of an active session looks for new events: 25 times a second, more
/// than a screen needs to follow a robot, and everything since the last look leaves in one
/// write.
const LOOK_EVERY: Duration = Duration::from_millis(40);

/// Looks that found nothing before a viewer waits to be woken instead.
const LOOKS_BEFORE_WAITING: u32 = 25;

/// Counts an open stream in `/metrics` for as long as it lives.
struct Open(Arc<Engine>);

impl Open {
    fn new(engine: &Arc<Engine>) -> Self {
        engine.metrics().viewer_opened();
        Self(engine.clone())
    }
}

impl Drop for Open {
    fn drop(&mut self) {
        self.0.metrics().viewer_closed();
    }
}

fn event<T: serde::Serialize>(name: &str, data: &T) -> Event {
    Event::default().event(name).data(json(data))
}

fn json<T: serde::Serialize>(data: &T) -> String {
    // Our own types, with no map keys that are not strings: this cannot fail.
    serde_json::to_string(data).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
}

fn name_of(event: &SessionEvent) -> &'static str {
    match event {
        SessionEvent::Step(_) => "step",
        SessionEvent::Setpoint(_) => "setpoint",
        SessionEvent::Reset => "reset",
        SessionEvent::Configured => "configured",
        SessionEvent::Deleted => "deleted",
    }
}

/// The data of an event that is the same for every viewer.
fn shared_data(event: &SessionEvent, id: &str) -> String {
    let id = id.to_string();
    match event {
        SessionEvent::Step(step) => json(&step.event),
        SessionEvent::Setpoint(points) => json(&proto::Setpoint::points(points.clone())),
        SessionEvent::Reset => json(&proto::Reset { reset: id }),
        SessionEvent::Configured | SessionEvent::Deleted => json(&proto::Deleted { deleted: id }),
    }
}

struct Viewer {
    id: String,
    rx: Receiver,
    open: Open,
    done: bool,
    look: tokio::time::Interval,
    empty_looks: u32,
}

fn looking() -> tokio::time::Interval {
    let mut look = tokio::time::interval(LOOK_EVERY);
    look.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    look
}

/// The next event for a session's viewer, or `None` when the stream is over.
async fn next_event(mut v: Viewer) -> Option<(Result<Event, Infallible>, Viewer)> {
    if v.done {
        return None;
    }
    // While the session steps, the viewer looks at the ring on its own clock, so that a step
    // wakes no task: the step's twist is not kept waiting by viewers' work, whose time
    // falls on the service's timer instead. A session that went quiet wakes its viewers at
    // its next event.
    let next = loop {
        if let Some(next) = v.rx.try_next() {
            v.empty_looks = 0;
            break next;
        }
        if v.empty_looks < LOOKS_BEFORE_WAITING {
            v.look.tick().await;
            v.empty_looks += 1;
        } else {
            let next = v.rx.next().await;
            v.empty_looks = 0;
            v.look.reset();
            break next;
        }
    };
    let e = match next {
        Next::Event(published) => match &published.event {
            SessionEvent::Configured => match v.open.0.info(&v.id) {
                Ok(info) => event("configured", &info),
                Err(_) => {
                    v.done = true;
                    event(
                        "deleted",
                        &proto::Deleted {
                            deleted: v.id.clone(),
                        },
                    )
                }
            },
            other => {
                v.done = matches!(other, SessionEvent::Deleted);
                let data = published.encoded(|e| shared_data(e, &v.id));
                Event::default().event(name_of(other)).data(data)
            }
        },
        Next::Lagged { skipped } => {
            v.open.0.metrics().count_viewer_skipped(skipped);
            event("lagged", &proto::Lagged { skipped })
        }
        Next::Closed => return None,
    };
    Some((Ok(e), v))
}

/// The session's events as they happen.
#[utoipa::path(get, path = "/v1/sessions/{id}/events", params(("id" = String, Path)),
    responses((status = 200, content_type = "text/event-stream",
        description = "`session`, then `step`, `setpoint`, `reset`, `configured`, `lagged`, `deleted`"),
        (status = 404, body = proto::ErrorBody)))]
pub(super) async fn session_events(
    State(s): State<HttpState>,
    Path(id): Path<String>,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, ApiError> {
    let (info, rx) = s.engine.watch(&id)?;
    let first = stream::once(async move { Ok(event("session", &info)) });
    let viewer = Viewer {
        id,
        rx,
        open: Open::new(&s.engine),
        done: false,
        look: looking(),
        empty_looks: 0,
    };
    let rest = stream::unfold(viewer, next_event);
    Ok(Sse::new(futures_util::StreamExt::chain(first, rest))
        .keep_alive(KeepAlive::new().interval(KEEP_ALIVE)))
}

/// `GET /v1/events`.
#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
pub(super) struct EventsQuery {
    /// Milliseconds between two `sessions` events, 100 to 60000 (default 1000).
    interval_ms: Option<u64>,
}

/// Every session's summary, every `interval_ms`.
#[utoipa::path(get, path = "/v1/events", params(EventsQuery),
    responses((status = 200, content_type = "text/event-stream", description = "`sessions` (a SessionList) at each interval"),
        (status = 400, body = proto::ErrorBody)))]
pub(super) async fn all_events(
    State(s): State<HttpState>,
    ApiQuery(q): ApiQuery<EventsQuery>,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, ApiError> {
    let ms = q.interval_ms.unwrap_or(1000);
    if !(100..=60_000).contains(&ms) {
        return Err(ApiError::new(
            ErrorCode::BadQuery,
            format!("interval_ms is {ms}; it must be 100 to 60000"),
        ));
    }
    let mut tick = tokio::time::interval(Duration::from_millis(ms));
    // A viewer that was not reading gets the present, not a burst of the past.
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let open = Open::new(&s.engine);
    let summaries = stream::unfold((tick, open), |(mut tick, open)| async move {
        tick.tick().await;
        let engine = open.0.clone();
        // Listing visits every session: off the async workers, like the watchdog sweep.
        let list = tokio::task::spawn_blocking(move || engine.list())
            .await
            .unwrap_or_default();
        let e = event("sessions", &SessionList { sessions: list });
        Some((Ok(e), (tick, open)))
    });
    Ok(Sse::new(summaries).keep_alive(KeepAlive::new().interval(KEEP_ALIVE)))
}
