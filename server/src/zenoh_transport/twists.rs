//! The twists the zenoh door sends, and the door as the engine's follower.
//!
//! Every outcome the engine posts ([`crate::outbox`]) goes out on its session's twist key,
//! in the encoding its sender asked for (JSON when the result has no compact form), with
//! the session's ownership epoch and this service's id as the attachment
//! ([`proto::twist_attachment`]), then on the session's ROS 2 twist topic if it is a node; every change of a session goes to the keys' task and to the owner tokens. The
//! door's own answers, to a put for a session that is not here, go out on the twist key
//! only ([`Twists::answer`]): the sender waits there.

use std::sync::Arc;

use proto::compact::{self, Reply};
use proto::ros2::Time;
use proto::{StepResult, keys, twist_attachment};
use tokio::sync::mpsc;
use zenoh::Wait;
use zenoh::bytes::{Encoding, ZBytes};
use zenoh::qos::{CongestionControl, Priority};

use super::cluster::Claim;
use super::ros2::Ros2Nodes;
use super::session_keys::SessionKeys;
use crate::outbox::{Change, Follower, Outcome};

/// Room for a 12-point result in JSON (about 800 bytes) so that encoding does not regrow
/// the buffer; the compact form is about 220.
const RESULT_BYTES: usize = 1024;

/// Puts results on twist keys.
pub(super) struct Twists {
    session: zenoh::Session,
    prefix: String,
    express: bool,
    json: Encoding,
    compact: Encoding,
    keys: Arc<SessionKeys>,
    /// This service's id, in every twist's attachment with the session's epoch: a robot
    /// can tell which service a twist came from, and whether that one still owns it.
    service: String,
}

impl Twists {
    pub(super) fn new(
        session: zenoh::Session,
        prefix: String,
        express: bool,
        keys: Arc<SessionKeys>,
        service: &str,
    ) -> Self {
        Self {
            session,
            prefix,
            express,
            json: Encoding::APPLICATION_JSON,
            compact: Encoding::from(compact::RESULT_ENCODING),
            keys,
            service: service.to_string(),
        }
    }

    /// `result` as `reply` asks, or as JSON when it has no compact form.
    fn encode(&self, id: &str, result: &StepResult, reply: Reply) -> Option<(Vec<u8>, Reply)> {
        // The buffer goes to zenoh as the payload.
        let mut bytes = Vec::with_capacity(RESULT_BYTES);
        if reply == Reply::Compact {
            match result.encode_compact(&mut bytes) {
                Ok(()) => return Some((bytes, Reply::Compact)),
                Err(e) => {
                    tracing::warn!(session = %id, error = %e, "result sent as JSON");
                    bytes.clear();
                }
            }
        }
        match serde_json::to_writer(&mut bytes, result) {
            Ok(()) => Some((bytes, Reply::Json)),
            Err(e) => {
                tracing::error!(session = %id, error = %e, "cannot encode result");
                None
            }
        }
    }

    /// The door's answer to a put for session `id`, which is not here (an unknown session,
    /// a payload it could not read): on the twist key, where its sender waits, and with no
    /// keys declared for it (declaring keys for every id a sender makes up would grow
    /// without bound).
    /// It carries epoch 0: it is no controller's.
    pub(super) fn answer(&self, id: &str, result: &StepResult, reply: Reply) {
        self.put(id, result, reply, None);
    }

    /// Puts a result on the session's twist key with the attachment of `epoch`, asking for
    /// its keys to be declared when it has one (a session this service serves) and they are
    /// not yet.
    fn put(&self, id: &str, result: &StepResult, reply: Reply, epoch: Option<u64>) {
        let Some((bytes, reply)) = self.encode(id, result, reply) else {
            return;
        };
        let encoding = match reply {
            Reply::Json => self.json.clone(),
            Reply::Compact => self.compact.clone(),
        };
        let fresh = |epoch| ZBytes::from(twist_attachment::encode(&self.service, epoch));
        let sent = match self.keys.declared(id) {
            Some(declared) => declared
                .twist
                .put(bytes)
                .encoding(encoding)
                .attachment(match epoch {
                    // Made when the keys were declared: no allocation per twist.
                    Some(e) if e == declared.epoch => declared.attachment.clone(),
                    e => fresh(e.unwrap_or(0)),
                })
                .wait(),
            None => {
                if epoch.is_some() {
                    self.keys.request(id);
                }
                self.session
                    .put(keys::twist(&self.prefix, id), bytes)
                    .encoding(encoding)
                    .attachment(fresh(epoch.unwrap_or(0)))
                    .priority(Priority::RealTime)
                    .express(self.express)
                    .congestion_control(CongestionControl::Drop)
                    .wait()
            }
        };
        if let Err(e) = sent {
            tracing::warn!(session = %id, error = %e, "twist not sent");
        }
    }
}

/// The zenoh door as it follows the engine's outbox.
pub(super) struct DoorFollower {
    pub(super) twists: Arc<Twists>,
    pub(super) nodes: Arc<Ros2Nodes>,
    pub(super) keys: Arc<SessionKeys>,
    /// Changes to what this service serves, for the owner tokens.
    pub(super) claims: mpsc::UnboundedSender<Claim>,
}

impl Follower for DoorFollower {
    fn outcome(&self, o: &Outcome<'_>) {
        self.twists.put(o.session, o.result, o.reply, Some(o.epoch));
        // Second: a robot on the session's own key does not wait behind the ROS 2 copy.
        let stamp = o.stamp_ns.map(Time::from_nanos);
        self.nodes.publish(o.session, &o.result.twist, stamp);
    }

    fn change(&self, change: Change) {
        match change {
            Change::Configured(id) => {
                let _ = self.claims.send(Claim::Serve(id.clone()));
                self.keys.follow_node(id);
            }
            Change::Deleted(id) => {
                let _ = self.claims.send(Claim::Deleted(id.clone()));
                self.keys.undeclare(id);
            }
            Change::Yielded(id) => {
                let _ = self.claims.send(Claim::Yielded(id.clone()));
                self.keys.undeclare(id);
            }
        }
    }
}
