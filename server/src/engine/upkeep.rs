//! What the service's background work does to every session: the watchdog sweep, the
//! flush of changed estimates to the store, and the end of every recording when the service
//! stops. Each visits every session, so each runs off the async workers.

use std::time::{Instant, SystemTime};

use crate::store::Change;

use super::Engine;
use super::registry::lock;

impl Engine {
    /// Marks sessions silent past their watchdog time as stale; returns how many.
    pub fn sweep_watchdogs(&self, now: Instant) -> usize {
        self.sessions
            .all()
            .iter()
            .filter(|s| lock(s).check_watchdog(now))
            .count()
    }

    /// Queues for the store the record of every session whose estimates changed since the
    /// last flush (all of them with `everything`); returns how many.
    pub fn flush(&self, everything: bool) -> usize {
        let Some(store) = &self.store else {
            return 0;
        };
        let started = SystemTime::now();
        let mut queued = 0;
        for session in self.sessions.all() {
            let mut s = lock(&session);
            if !s.is_deleted() && (s.take_unsaved() || everything) {
                store.send(Change::Save(Box::new(s.persisted())));
                queued += 1;
            }
        }
        store.mark(started);
        queued
    }

    /// Blocks until the store has committed everything queued so far (never on an async
    /// worker).
    pub fn sync_store(&self) {
        if let Some(store) = &self.store {
            store.sync();
        }
    }

    /// Finishes every recording's file with what has happened so far (the service is
    /// stopping), and waits until they are written.
    pub fn finish_recordings(&self) {
        let recordings: Vec<_> = self
            .sessions
            .all()
            .iter()
            .filter_map(|s| lock(s).recording())
            .collect();
        recordings.iter().for_each(|r| r.stop());
        for r in &recordings {
            if !r.wait() {
                tracing::warn!(path = %r.state().path, "a recording was not finished in time");
            }
        }
    }
}
