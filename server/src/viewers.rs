//! Live viewers of a session (the dashboard, `curl -N`): what happens to the session goes to
//! each of them, in order, through a bounded ring (`tokio::sync::broadcast`).
//!
//! The control path never waits for a viewer: a step writes its event into the ring and goes
//! on; a viewer that falls more than [`RING`] events behind loses the oldest ones and is told
//! how many ([`Receiver`] skips straight to the latest). Memory is bounded by the ring,
//! whatever the viewers do. A session nobody watches pays one `Option` check per step: the
//! ring exists only while someone is subscribed. An event is encoded once, by the first
//! viewer that sends it, however many viewers there are ([`Published::encoded`]).

use std::sync::{Arc, OnceLock};

use tokio::sync::broadcast;

/// Events a viewer may fall behind before it loses some: about 5 s at 12.5 Hz.
pub const RING: usize = 64;

/// What a viewer of a session is told.
#[derive(Debug, Clone, PartialEq)]
pub enum SessionEvent {
    /// A measurement was stepped.
    Step(Box<Stepped>),
    /// New desired points.
    Setpoint(Vec<[f64; 2]>),
    /// The estimates went back to their initial values.
    Reset,
    /// The configuration was replaced.
    Configured,
    /// The session is gone; nothing follows.
    Deleted,
}

/// A step, and the camera frame it was made from (for a recording; a live stream sends the
/// step alone).
#[derive(Debug, Clone, PartialEq)]
pub struct Stepped {
    pub event: proto::StepEvent,
    pub frame: Option<crate::camera_frame::Frame>,
}

/// An event as the viewers share it.
#[derive(Debug)]
pub struct Published {
    pub event: SessionEvent,
    /// When it happened, ns since the Unix epoch.
    pub at_ns: u64,
    encoded: OnceLock<String>,
}

impl Published {
    /// The event's encoding for viewers: made by `encode` the first time it is asked for,
    /// and shared by every viewer after.
    pub fn encoded(&self, encode: impl FnOnce(&SessionEvent) -> String) -> &str {
        self.encoded.get_or_init(|| encode(&self.event))
    }
}

/// The sending side, kept in the session (so events leave under its lock, in order).
#[derive(Debug, Default)]
pub struct Viewers {
    ring: Option<broadcast::Sender<Arc<Published>>>,
}

impl Viewers {
    /// Whether anyone may be watching: the step builds its event only then.
    pub fn watched(&self) -> bool {
        self.ring.is_some()
    }

    pub fn subscribe(&mut self) -> Receiver {
        let ring = self.ring.get_or_insert_with(|| broadcast::channel(RING).0);
        Receiver {
            ring: ring.subscribe(),
        }
    }

    /// Sends `event` to every viewer; when the last one has gone, the ring goes too.
    pub fn send(&mut self, event: SessionEvent) {
        if let Some(ring) = &self.ring
            && ring
                .send(Arc::new(Published {
                    event,
                    at_ns: crate::clock::unix_ns(),
                    encoded: OnceLock::new(),
                }))
                .is_err()
        {
            self.ring = None;
        }
    }
}

/// What a viewer reads next.
#[derive(Debug, Clone)]
pub enum Next {
    Event(Arc<Published>),
    /// The viewer fell behind: `skipped` events were lost, the next one is the latest.
    Lagged {
        skipped: u64,
    },
    /// The session's sending side is gone (the service is stopping, or the session was
    /// deleted and its `Deleted` already read).
    Closed,
}

/// The receiving side of one viewer.
#[derive(Debug)]
pub struct Receiver {
    ring: broadcast::Receiver<Arc<Published>>,
}

impl Receiver {
    pub async fn next(&mut self) -> Next {
        match self.ring.recv().await {
            Ok(event) => Next::Event(event),
            Err(broadcast::error::RecvError::Lagged(lost)) => {
                // What is still in the ring is old too: go to the newest event, so that a
                // slow viewer shows the present rather than catching up on the past.
                Next::Lagged {
                    skipped: lost + self.skip_to_latest(),
                }
            }
            Err(broadcast::error::RecvError::Closed) => Next::Closed,
        }
    }

    /// The next event if there is one already, skipping only what was lost: for a
    /// recorder, which wants every event it can get. Looking never registers a waker, so
    /// a session's step wakes nobody on its account.
    pub fn try_next_exact(&mut self) -> Option<Next> {
        match self.ring.try_recv() {
            Ok(event) => Some(Next::Event(event)),
            Err(broadcast::error::TryRecvError::Lagged(skipped)) => Some(Next::Lagged { skipped }),
            Err(broadcast::error::TryRecvError::Closed) => Some(Next::Closed),
            Err(broadcast::error::TryRecvError::Empty) => None,
        }
    }

    /// The next event if there is one already, without waiting.
    pub fn try_next(&mut self) -> Option<Next> {
        match self.ring.try_recv() {
            Ok(event) => Some(Next::Event(event)),
            Err(broadcast::error::TryRecvError::Lagged(lost)) => Some(Next::Lagged {
                skipped: lost + self.skip_to_latest(),
            }),
            Err(broadcast::error::TryRecvError::Closed) => Some(Next::Closed),
            Err(broadcast::error::TryRecvError::Empty) => None,
        }
    }

    /// Drops all but the newest event in the ring; returns how many were dropped in all.
    fn skip_to_latest(&mut self) -> u64 {
        let mut skipped = 0;
        while self.ring.len() > 1 {
            match self.ring.try_recv() {
                Ok(_) => skipped += 1,
                Err(broadcast::error::TryRecvError::Lagged(n)) => skipped += n,
                Err(_) => break,
            }
        }
        skipped
    }
}
