//! What zenoh refuses, counted for `/metrics` and reported in the service's log.
//!
//! zenoh applies logins and access rules itself and tells only its own trace log: a
//! refused login is a debug event of its transport, a denied message a trace event of its
//! access control. [`layer`] listens to those two sources only, so the rest of zenoh's
//! tracing stays off. The events carry peer ids, user names, actions and keys, never a
//! password. A layer cannot log from inside itself (tracing drops nested events), so
//! [`report`] writes the summary from the service's background work.

use std::fmt::Write;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

use tracing::field::{Field, Visit};
use tracing_subscriber::Layer;
use tracing_subscriber::filter::filter_fn;

const ACCESS_CONTROL: &str = "zenoh::net::routing::interceptor::access_control";
const ACCEPT: &str = "zenoh_transport::unicast::establishment::accept";

/// What was refused since the process started.
#[derive(Debug, Default)]
pub struct Refusals {
    logins: AtomicU64,
    denied: AtomicU64,
    last: Mutex<Option<String>>,
    reported: Mutex<(u64, u64)>,
}

/// The one record: tracing's subscriber is the process's, so is what it saw.
pub static REFUSED: Refusals = Refusals {
    logins: AtomicU64::new(0),
    denied: AtomicU64::new(0),
    last: Mutex::new(None),
    reported: Mutex::new((0, 0)),
};

impl Refusals {
    /// Peers whose zenoh login was refused (no credentials, unknown user, wrong password).
    pub fn logins(&self) -> u64 {
        self.logins.load(Ordering::Relaxed)
    }

    /// Messages zenoh's access rules dropped, both ways.
    pub fn denied(&self) -> u64 {
        self.denied.load(Ordering::Relaxed)
    }

    fn note(&self, counter: &AtomicU64, what: String) {
        counter.fetch_add(1, Ordering::Relaxed);
        *self.last.lock().unwrap_or_else(|p| p.into_inner()) = Some(what);
    }
}

/// The layer to add to the service's subscriber.
pub fn layer<S>() -> impl Layer<S>
where
    S: tracing::Subscriber + for<'a> tracing_subscriber::registry::LookupSpan<'a>,
{
    Audit.with_filter(filter_fn(|meta| {
        meta.is_event()
            && (meta.target() == ACCESS_CONTROL
                || (meta.target() == ACCEPT && *meta.level() <= tracing::Level::DEBUG))
    }))
}

struct Audit;

#[derive(Default)]
struct Message(String);

impl Visit for Message {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            let _ = write!(self.0, "{value:?}");
        }
    }
}

impl<S: tracing::Subscriber> Layer<S> for Audit {
    fn on_event(&self, event: &tracing::Event<'_>, _: tracing_subscriber::layer::Context<'_, S>) {
        let mut message = Message::default();
        event.record(&mut message);
        let text = message.0;
        if event.metadata().target() == ACCESS_CONTROL {
            if text.contains(" is unauthorized to ") {
                REFUSED.note(&REFUSED.denied, text);
            }
        } else if text.contains("UsrPwd extension") || text.contains("certificate") {
            REFUSED.note(&REFUSED.logins, text);
        }
    }
}

/// Logs what was refused since the last call, if anything: one line, with the latest.
pub fn report() {
    let (logins, denied) = (REFUSED.logins(), REFUSED.denied());
    let mut reported = REFUSED.reported.lock().unwrap_or_else(|p| p.into_inner());
    if (logins, denied) == *reported {
        return;
    }
    let last = REFUSED
        .last
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .clone()
        .unwrap_or_default();
    tracing::warn!(
        logins_refused = logins - reported.0,
        messages_denied = denied - reported.1,
        latest = %last,
        "zenoh refused peers or messages"
    );
    *reported = (logins, denied);
}
