//! When a session's robot was last heard: its liveness, its rate, and the watchdog that
//! marks it stale after a silence (or when its robot's liveliness token goes).

use std::time::Instant;

use proto::Liveness;

#[derive(Debug, Default)]
pub(super) struct Activity {
    last_seen: Option<Instant>,
    stale: bool,
    /// Seconds between steps lately (exponential average), 0 before the second step.
    interval_s: f64,
}

impl Activity {
    /// Whether a step at `now` follows an interruption: a silence past the watchdog time,
    /// or the session marked stale.
    pub(super) fn interrupted(&self, now: Instant, watchdog: f64) -> bool {
        self.stale
            || self
                .last_seen
                .is_some_and(|t| now.duration_since(t).as_secs_f64() > watchdog)
    }

    /// A step at `now`.
    pub(super) fn heard(&mut self, now: Instant) {
        if let Some(t) = self.last_seen {
            let dt = now.duration_since(t).as_secs_f64();
            self.interval_s = if self.interval_s == 0.0 {
                dt
            } else {
                0.8 * self.interval_s + 0.2 * dt
            };
        }
        self.last_seen = Some(now);
        self.stale = false;
    }

    /// Marks the session stale; `true` if it was not already.
    pub(super) fn mark_stale(&mut self) -> bool {
        !std::mem::replace(&mut self.stale, true)
    }

    /// Heard before, not stale yet, and silent past `watchdog` seconds at `now`.
    pub(super) fn silent_past(&self, now: Instant, watchdog: f64) -> bool {
        !self.stale
            && self
                .last_seen
                .is_some_and(|t| now.duration_since(t).as_secs_f64() > watchdog)
    }

    pub(super) fn liveness(&self) -> Liveness {
        match (self.last_seen, self.stale) {
            (None, _) => Liveness::Idle,
            (Some(_), true) => Liveness::Stale,
            (Some(_), false) => Liveness::Active,
        }
    }

    /// Steps per second lately; 0 for a session that went quiet, `None` before two steps.
    pub(super) fn rate_hz(&self) -> Option<f64> {
        match self.liveness() {
            _ if self.interval_s <= 0.0 => None,
            Liveness::Active => Some(1.0 / self.interval_s),
            Liveness::Idle | Liveness::Stale => Some(0.0),
        }
    }

    pub(super) fn last_seen_s(&self) -> Option<f64> {
        self.last_seen.map(|t| t.elapsed().as_secs_f64())
    }
}
