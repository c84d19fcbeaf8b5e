//! Whether this service may command robots now: the self-fence of a service whose sessions
//! are owned on a consensus store (`crate::consensus`). The store's lease decides who owns a
//! session; this service believes it still holds its lease only until the time its last
//! renewal makes sure of, less a margin, by its own monotonic clock. Past that it stops
//! commanding, before any other service can have been given its sessions.
//!
//! The per-measurement path reads one atomic here, never the store.

use std::sync::atomic::{AtomicU8, AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// How the store was when it was last asked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum StoreState {
    /// Not yet reached since the service started.
    Starting = 0,
    /// The lease was renewed.
    Leased = 1,
    /// No member answered, or none had a quorum.
    Unreachable = 2,
    /// The store answered that the lease is gone: the service gave up what it owned.
    Lost = 3,
}

impl StoreState {
    pub fn as_str(self) -> &'static str {
        match self {
            StoreState::Starting => "starting",
            StoreState::Leased => "leased",
            StoreState::Unreachable => "unreachable",
            StoreState::Lost => "lost",
        }
    }

    fn from_u8(v: u8) -> Self {
        match v {
            1 => StoreState::Leased,
            2 => StoreState::Unreachable,
            3 => StoreState::Lost,
            _ => StoreState::Starting,
        }
    }
}

/// The fence: open until a deadline, closed from the start.
#[derive(Debug)]
pub struct Fence {
    origin: Instant,
    /// Microseconds after `origin` up to which the service commands; 0: closed.
    until_us: AtomicU64,
    store: AtomicU8,
}

impl Default for Fence {
    fn default() -> Self {
        Self::new()
    }
}

impl Fence {
    pub fn new() -> Self {
        Self {
            origin: Instant::now(),
            until_us: AtomicU64::new(0),
            store: AtomicU8::new(StoreState::Starting as u8),
        }
    }

    fn micros(&self, at: Instant) -> u64 {
        at.saturating_duration_since(self.origin).as_micros() as u64
    }

    /// The fence, the lease renewed at `renewed` (the time the renewal was sent) for `ttl`:
    /// open until `renewed + ttl - margin`.
    pub fn renewed(&self, renewed: Instant, ttl: Duration, margin: Duration) {
        let until = self.micros(renewed + ttl.saturating_sub(margin));
        self.until_us.fetch_max(until, Ordering::Release);
        self.store
            .store(StoreState::Leased as u8, Ordering::Relaxed);
    }

    /// Closed at once: the lease is gone.
    pub fn close(&self, state: StoreState) {
        self.until_us.store(0, Ordering::Release);
        self.store.store(state as u8, Ordering::Relaxed);
    }

    /// The store could not be asked; the fence closes by itself at its deadline.
    pub fn unreachable(&self) {
        self.store
            .store(StoreState::Unreachable as u8, Ordering::Relaxed);
    }

    /// Whether the service commands at `now`.
    pub fn open(&self, now: Instant) -> bool {
        self.micros(now) < self.until_us.load(Ordering::Acquire)
    }

    /// How long it stays open after `now` (zero when closed).
    pub fn remaining(&self, now: Instant) -> Duration {
        let until = self.until_us.load(Ordering::Acquire);
        Duration::from_micros(until.saturating_sub(self.micros(now)))
    }

    pub fn store(&self) -> StoreState {
        StoreState::from_u8(self.store.load(Ordering::Relaxed))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn it_opens_until_the_renewal_less_the_margin_and_no_longer() {
        let fence = Fence::new();
        let t = Instant::now();
        assert!(!fence.open(t), "closed until a first renewal");
        fence.renewed(t, Duration::from_secs(1), Duration::from_millis(200));
        assert!(fence.open(t + Duration::from_millis(799)));
        assert!(!fence.open(t + Duration::from_millis(800)));
        assert_eq!(fence.store(), StoreState::Leased);
        // An answer to an older renewal that arrives late never shortens it.
        fence.renewed(
            t - Duration::from_millis(500),
            Duration::from_secs(1),
            Duration::ZERO,
        );
        assert!(fence.open(t + Duration::from_millis(799)));
        fence.unreachable();
        assert!(
            fence.open(t + Duration::from_millis(799)),
            "open until its deadline"
        );
        assert_eq!(fence.store(), StoreState::Unreachable);
        fence.close(StoreState::Lost);
        assert!(!fence.open(t));
        assert_eq!(fence.remaining(t), Duration::ZERO);
    }
}
