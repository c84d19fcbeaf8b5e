//! What zenoh refuses, counted for `/metrics` and reported in the service's log.
//!
//! zenoh applies logins and access rules itself and tells only its own trace log: a
//! refused login is a debug event of its transport, a denied message a trace event of its
//! access control. [`layer`] listens to those two sources only, so the rest of zenoh's
//! tracing stays off. Access control also traces every message it allows: the first event
//! of each such call site marks it, and [`report`] then turns it off (tracing's interest
//! cache), so that allowed messages cost nothing after the first second. The events carry
//! peer ids, user names, actions and keys, never a password. A layer cannot log from inside
//! itself (tracing drops nested events), so [`report`] writes the summary from the
//! service's background work.

use std::collections::HashSet;
use std::fmt::Write;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{LazyLock, Mutex};

use tracing::callsite::Identifier;
use tracing::field::{Field, Visit};
use tracing::subscriber::Interest;
use tracing::{Metadata, Subscriber};
use tracing_subscriber::Layer;
use tracing_subscriber::layer::{Context, Filter};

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

/// Access control's call sites that trace allowed messages, once seen.
static ALLOWING: LazyLock<Mutex<HashSet<Identifier>>> = LazyLock::new(Default::default);
/// A call site joined [`ALLOWING`] since tracing last asked.
static NEWLY_ALLOWING: AtomicBool = AtomicBool::new(false);

/// The layer to add to the service's subscriber.
pub fn layer<S>() -> impl Layer<S>
where
    S: Subscriber + for<'a> tracing_subscriber::registry::LookupSpan<'a>,
{
    Audit.with_filter(Sources)
}

/// Which events the layer hears: its two sources, less the call sites that only allow.
struct Sources;

fn from_a_source(meta: &Metadata<'_>) -> bool {
    meta.is_event()
        && (meta.target() == ACCESS_CONTROL
            || (meta.target() == ACCEPT && *meta.level() <= tracing::Level::DEBUG))
}

impl<S> Filter<S> for Sources {
    fn enabled(&self, meta: &Metadata<'_>, _: &Context<'_, S>) -> bool {
        from_a_source(meta)
    }

    fn callsite_enabled(&self, meta: &'static Metadata<'static>) -> Interest {
        let allowing = ALLOWING
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .contains(&meta.callsite());
        if from_a_source(meta) && !allowing {
            Interest::always()
        } else {
            Interest::never()
        }
    }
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

impl<S: Subscriber> Layer<S> for Audit {
    fn on_event(&self, event: &tracing::Event<'_>, _: Context<'_, S>) {
        let mut message = Message::default();
        event.record(&mut message);
        let text = message.0;
        if event.metadata().target() == ACCESS_CONTROL {
            if text.contains(" is unauthorized to ") {
                REFUSED.note(&REFUSED.denied, text);
            } else if text.contains(" is authorized to ") {
                ALLOWING
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .insert(event.metadata().callsite());
                NEWLY_ALLOWING.store(true, Ordering::Relaxed);
            }
        } else if text.contains("UsrPwd extension") || text.contains("certificate") {
            REFUSED.note(&REFUSED.logins, text);
        }
    }
}

/// Logs what was refused since the last call, if anything: one line, with the latest; and
/// turns off the call sites found to trace allowed messages.
pub fn report() {
    if NEWLY_ALLOWING.swap(false, Ordering::Relaxed) {
        tracing::callsite::rebuild_interest_cache();
    }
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
