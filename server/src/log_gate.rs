//! Refusals are logged without letting a flood of them flood the log: a [`LogGate`] lets
//! one event of a burst through, the first, then none until its interval has passed
//! since the last one it let through. The events in between are only counted (by whoever
//! keeps the count). Lock-free: a refused request's path takes no lock for its log line.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// One gate per kind of event.
#[derive(Debug)]
pub struct LogGate {
    interval: Duration,
    /// When an event was last let through: ns after [`origin`], plus one (0: never).
    last: AtomicU64,
}

/// The instant the gates measure from: the first use of any.
fn origin() -> Instant {
    static ORIGIN: OnceLock<Instant> = OnceLock::new();
    *ORIGIN.get_or_init(Instant::now)
}

impl LogGate {
    /// A gate that lets one event through per `interval`.
    pub const fn new(interval: Duration) -> Self {
        Self {
            interval,
            last: AtomicU64::new(0),
        }
    }

    /// A gate of one event a second, the service's rule for refusals.
    pub const fn per_second() -> Self {
        Self::new(Duration::from_secs(1))
    }

    /// Whether the event at `now` is let through.
    pub fn admit_at(&self, now: Instant) -> bool {
        let at = now.saturating_duration_since(origin()).as_nanos() as u64 + 1;
        let interval = self.interval.as_nanos() as u64;
        let mut last = self.last.load(Ordering::Relaxed);
        loop {
            if last != 0 && at.saturating_sub(last) < interval {
                return false;
            }
            match self
                .last
                .compare_exchange_weak(last, at, Ordering::Relaxed, Ordering::Relaxed)
            {
                Ok(_) => return true,
                Err(seen) => last = seen,
            }
        }
    }

    /// Whether an event now is let through.
    pub fn admit(&self) -> bool {
        self.admit_at(Instant::now())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_burst_is_let_through_once_and_the_next_burst_again() {
        let gate = LogGate::per_second();
        let t0 = origin() + Duration::from_secs(5);
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        // A burst: the first is let through, the rest within a second of it are not.
        assert!(gate.admit_at(at(0)));
        assert!(!gate.admit_at(at(10)));
        assert!(!gate.admit_at(at(999)));
        // A second after the last one let through, the next burst is let through again.
        assert!(gate.admit_at(at(1000)));
        assert!(!gate.admit_at(at(1500)));
        assert!(gate.admit_at(at(2000)));
        // An instant before the first use of any gate counts as that first use.
        let early = LogGate::per_second();
        assert!(early.admit_at(origin() - Duration::from_secs(1)));
        assert!(!early.admit_at(origin()));
    }

    #[test]
    fn threads_racing_on_one_gate_let_one_through() {
        let gate = std::sync::Arc::new(LogGate::new(Duration::from_secs(3600)));
        let now = Instant::now();
        let admitted: usize = (0..8)
            .map(|_| {
                let gate = gate.clone();
                std::thread::spawn(move || (0..1000).filter(|_| gate.admit_at(now)).count())
            })
            .collect::<Vec<_>>()
            .into_iter()
            .map(|t| t.join().unwrap())
            .sum();
        assert_eq!(admitted, 1);
    }
}
