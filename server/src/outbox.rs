//! The one way out of the engine. Each measurement a session is given leaves it once, as
//! its step or its refusal, and each change of a session (made or reconfigured, deleted,
//! given up to another service) once too. Every door and watcher follows that, and none is
//! called by another:
//!
//! - the session's event ring ([`crate::viewers`]): its event streams on the HTTP door and
//!   its recording, in order with its set-points and resets;
//! - the follower, the zenoh door ([`Follower`]): the session's twist key and its ROS 2 copy,
//!   and the keys, tokens and nodes that come and go with sessions.
//!
//! An outcome is posted under the session's lock, so that the twists of one session leave in
//! the order its steps were made. The HTTP door answers its own request from what the engine
//! returns, and does nothing more: a robot on HTTP is seen on the twist key all the same.

use std::sync::{Arc, OnceLock};

use proto::StepResult;
use proto::compact::Reply;

use crate::camera_frame::Frame;
use crate::viewers::{SessionEvent, Stepped, Viewers};

/// What one measurement came to, as it leaves the engine.
#[derive(Debug, Clone, Copy)]
pub struct Outcome<'a> {
    pub session: &'a str,
    /// Its step's result, or its refusal (a zero twist, `rejected`).
    pub result: &'a StepResult,
    /// The encoding its sender asked results in.
    pub reply: Reply,
    /// When its image was taken, ns by the robot's clock (`Measurement::stamp_ns`).
    pub stamp_ns: Option<i64>,
    /// The session's ownership epoch here, which its twist carries
    /// (`proto::twist_attachment`).
    pub epoch: u64,
}

/// A change of what sessions the engine has.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Change {
    /// Created, reconfigured, restored or taken over.
    Configured(String),
    /// Deleted.
    Deleted(String),
    /// Given up to another service, which serves it now: gone from here, not deleted.
    Yielded(String),
}

/// Whoever follows the engine from outside its sessions' locks' reach: the zenoh door.
/// Both calls come from the thread that made the change and must not block it.
pub trait Follower: Send + Sync {
    fn outcome(&self, outcome: &Outcome<'_>);
    fn change(&self, change: Change);
}

/// The engine's outbox: the session's ring, and the follower once there is one.
#[derive(Default)]
pub struct Outbox {
    follower: OnceLock<Arc<dyn Follower>>,
}

impl Outbox {
    /// Gives the outbox its follower; `false` if it has one already.
    pub fn follow(&self, follower: Arc<dyn Follower>) -> bool {
        self.follower.set(follower).is_ok()
    }

    /// A measurement's outcome, read and stepped or refused by its session: into the
    /// session's ring when someone watches (`event` is built only then, and the `frame` it
    /// was made from goes with it, shared), then to the follower.
    pub fn post(
        &self,
        viewers: &mut Viewers,
        event: impl FnOnce() -> proto::StepEvent,
        frame: Option<&Frame>,
        outcome: &Outcome<'_>,
    ) {
        if viewers.watched() {
            viewers.send(SessionEvent::Step(Box::new(Stepped {
                event: event(),
                frame: frame.cloned(),
            })));
        }
        self.post_unread(outcome);
    }

    /// The refusal of a payload the door could not read as a measurement: to the follower
    /// only, since the session's ring shows measurements.
    pub fn post_unread(&self, outcome: &Outcome<'_>) {
        if let Some(follower) = self.follower.get() {
            follower.outcome(outcome);
        }
    }

    pub fn change(&self, change: Change) {
        if let Some(follower) = self.follower.get() {
            follower.change(change);
        }
    }
}
