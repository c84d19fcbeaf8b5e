//! The twist side of the zenoh door: every step result goes out on its session's twist key,
//! through a publisher declared once per session with real-time priority, express delivery
//! (configurable) and drop-on-congestion (a late twist is worth less than the next one).
//!
//! For each session it has stepped, the door declares the twist publisher and the features
//! key ([`Declared`] says why the key), and undeclares both when the session is deleted;
//! `/metrics` counts them. Declaring from inside a subscriber callback can stall zenoh's
//! receive path, so one task of ours does it, in order; until it has, twists go out through
//! `Session::put` with the same QoS.

use std::sync::Arc;

use proto::compact::{self, Reply};
use proto::{StepResult, keys};
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};

use dashmap::{DashMap, DashSet};

use super::cluster::Claim;
use super::ros2::Ros2Nodes;
use crate::engine::{Engine, EngineEvent};
use proto::ros2::Time;
use zenoh::bytes::ZBytes;

/// Room for a 12-point result in JSON (about 800 bytes) so that encoding does not regrow
/// the buffer; the compact form is about 220.
const RESULT_BYTES: usize = 1024;

/// Publishes step results; shared by the door's subscribers and the engine's observer.
pub(super) struct Twists {
    engine: Arc<Engine>,
    session: zenoh::Session,
    prefix: String,
    express: bool,
    json: Encoding,
    compact: Encoding,
    publishers: DashMap<String, Arc<Declared>>,
    keys: tokio::sync::mpsc::UnboundedSender<KeyChange>,
    /// Sessions asked for and not yet declared: every measurement of such a session would
    /// otherwise queue another request (and allocate its id) until the task gets to it.
    requested: DashSet<String>,
    /// The features keys of sessions another service serves, declared for the reason
    /// [`Declared::features`] gives: this service hears their measurements too (its
    /// subscriber is on every session's key) and drops them, and without a resource zenoh
    /// would route each by a walk over every session's. Only sessions a live service
    /// serves get one, and [`Twists::forget_unheard`] drops those nobody serves any more.
    heard: DashMap<String, zenoh::key_expr::KeyExpr<'static>>,
    /// The sessions that are ROS 2 nodes: each result also goes out on their twist topic.
    pub(super) ros2: Ros2Nodes,
    /// This service's id, as every twist's attachment: a robot (or a test) can tell which
    /// service a twist came from.
    source: ZBytes,
    /// Changes to what this service serves, for the owner tokens.
    claims: tokio::sync::mpsc::UnboundedSender<Claim>,
}

pub(super) enum KeyChange {
    Declare(String),
    /// The features key of a session another service serves.
    Hear(String),
    Undeclare(String),
    /// The session's ROS 2 node, if any, may have changed.
    Node(String),
    /// A heard features key no longer needed.
    Unhear(String),
}

/// What the door declares for each session it has seen a message for.
struct Declared {
    /// On a declared key expression, as zenoh advises for a key put at a high rate: it lets
    /// zenoh refer to the key by a number instead of resolving the string each time.
    twist: Publisher<'static>,
    /// The session's features key, declared only so that zenoh keeps a resource for it:
    /// a measurement on a key without one is routed by walking every resource under
    /// `sessions/` (the wildcard subscriber's matches), in time proportional to the number
    /// of sessions. With it, the route is cached.
    features: zenoh::key_expr::KeyExpr<'static>,
}

impl Twists {
    /// The publisher and the receiving end of its key changes, for [`Twists::maintain_keys`].
    pub(super) fn new(
        engine: Arc<Engine>,
        session: zenoh::Session,
        prefix: String,
        express: bool,
        service: &str,
        claims: tokio::sync::mpsc::UnboundedSender<Claim>,
    ) -> (Arc<Self>, tokio::sync::mpsc::UnboundedReceiver<KeyChange>) {
        let (keys, changes) = tokio::sync::mpsc::unbounded_channel();
        let twists = Arc::new(Twists {
            engine,
            session: session.clone(),
            prefix,
            express,
            json: Encoding::APPLICATION_JSON,
            compact: Encoding::from(compact::RESULT_ENCODING),
            publishers: DashMap::new(),
            keys,
            requested: DashSet::new(),
            heard: DashMap::new(),
            ros2: Ros2Nodes::new(session.clone(), express),
            source: ZBytes::from(service.as_bytes().to_vec()),
            claims,
        });
        (twists, changes)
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

    /// Publishes a result on the session's twist key. Only a stepped session asks for its
    /// keys to be declared: a refusal may be for an id nobody created, and declaring keys
    /// for every id a sender makes up would grow without bound.
    pub(super) fn send(
        &self,
        id: &str,
        result: &StepResult,
        reply: Reply,
        declare_if_missing: bool,
    ) {
        self.send_stamped(id, result, reply, declare_if_missing, None);
    }

    /// [`Twists::send`], and the twist on the session's ROS 2 twist topic if it is a node,
    /// stamped `stamp` (the service's clock when `None`).
    pub(super) fn send_stamped(
        &self,
        id: &str,
        result: &StepResult,
        reply: Reply,
        declare_if_missing: bool,
        stamp: Option<Time>,
    ) {
        self.put_result(id, result, reply, declare_if_missing);
        // Second: a robot on the session's own key does not wait behind the ROS 2 copy.
        self.ros2.publish(&self.engine, id, &result.twist, stamp);
    }

    fn put_result(&self, id: &str, result: &StepResult, reply: Reply, declare_if_missing: bool) {
        let Some((bytes, reply)) = self.encode(id, result, reply) else {
            return;
        };
        let encoding = match reply {
            Reply::Json => self.json.clone(),
            Reply::Compact => self.compact.clone(),
        };
        // The shard's read lock is held only for the clone of the `Arc`.
        let declared = self.publishers.get(id).map(|d| d.value().clone());
        let sent = match declared {
            Some(declared) => declared
                .twist
                .put(bytes)
                .encoding(encoding)
                .attachment(self.source.clone())
                .wait(),
            None => {
                if declare_if_missing {
                    self.request_keys(id);
                }
                self.session
                    .put(keys::twist(&self.prefix, id), bytes)
                    .encoding(encoding)
                    .attachment(self.source.clone())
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

    /// Asks for the features key of `id`, a session another service serves.
    pub(super) fn hear(&self, id: &str) {
        if !self.heard.contains_key(id)
            && !self.requested.contains(id)
            && self.requested.insert(id.to_string())
        {
            let _ = self.keys.send(KeyChange::Hear(id.to_string()));
        }
    }

    /// Undeclares the features keys of sessions that no live service serves any more, or
    /// that this one serves now.
    pub(super) fn forget_unheard(&self) {
        let Some(cluster) = self.engine.cluster() else {
            return;
        };
        let gone: Vec<String> = self
            .heard
            .iter()
            .filter(|e| self.engine.has(e.key()) || !cluster.served_elsewhere(e.key()))
            .map(|e| e.key().clone())
            .collect();
        for id in gone {
            let _ = self.keys.send(KeyChange::Unhear(id));
        }
    }

    fn request_keys(&self, id: &str) {
        // Checked first, so that a session waiting for its keys allocates no id per step.
        if !self.requested.contains(id) && self.requested.insert(id.to_string()) {
            let _ = self.keys.send(KeyChange::Declare(id.to_string()));
        }
    }

    /// The task that declares and undeclares sessions' keys and ROS 2 nodes, in the order
    /// asked.
    pub(super) async fn maintain_keys(
        self: Arc<Self>,
        mut changes: tokio::sync::mpsc::UnboundedReceiver<KeyChange>,
    ) {
        while let Some(change) = changes.recv().await {
            match change {
                KeyChange::Declare(id) => {
                    if !self.publishers.contains_key(&id) {
                        self.declare(&id).await;
                    }
                    // Declared, or failed and to be asked for again by a later step.
                    self.requested.remove(&id);
                }
                KeyChange::Hear(id) => {
                    if !self.heard.contains_key(&id) {
                        let key = keys::features(&self.prefix, &id);
                        match self.session.declare_keyexpr(key).await {
                            Ok(key) => {
                                self.heard.insert(id.clone(), key);
                            }
                            Err(e) => {
                                tracing::warn!(session = %id, error = %e, "cannot declare a heard features key")
                            }
                        }
                    }
                    self.requested.remove(&id);
                }
                KeyChange::Unhear(id) => {
                    if let Some((_, key)) = self.heard.remove(&id)
                        && let Err(e) = self.session.undeclare(key).await
                    {
                        tracing::warn!(session = %id, error = %e, "cannot undeclare a heard features key");
                    }
                }
                KeyChange::Undeclare(id) => {
                    self.undeclare(&id).await;
                    self.ros2
                        .follow(&id, &self.engine, Arc::downgrade(&self))
                        .await;
                }
                KeyChange::Node(id) => {
                    self.ros2
                        .follow(&id, &self.engine, Arc::downgrade(&self))
                        .await;
                }
            }
            self.engine
                .metrics
                .set_zenoh_declared(self.publishers.len());
        }
    }

    /// Asks for the session's ROS 2 node to follow its configuration.
    pub(super) fn follow_node(&self, id: String) {
        let _ = self.keys.send(KeyChange::Node(id));
    }

    async fn declare(&self, id: &str) {
        let twist = match self
            .session
            .declare_keyexpr(keys::twist(&self.prefix, id))
            .await
        {
            Ok(key) => {
                self.session
                    .declare_publisher(key)
                    .priority(Priority::RealTime)
                    .express(self.express)
                    .congestion_control(CongestionControl::Drop)
                    .await
            }
            Err(e) => Err(e),
        };
        let features = self
            .session
            .declare_keyexpr(keys::features(&self.prefix, id))
            .await;
        match (twist, features) {
            (Ok(twist), Ok(features)) => {
                self.publishers
                    .insert(id.to_string(), Arc::new(Declared { twist, features }));
            }
            (Err(e), _) | (_, Err(e)) => {
                tracing::warn!(session = %id, error = %e, "cannot declare the session's keys")
            }
        }
    }

    async fn undeclare(&self, id: &str) {
        if let Some((_, declared)) = self.publishers.remove(id)
            && let Err(e) = self.session.undeclare(declared.features.clone()).await
        {
            tracing::warn!(session = %id, error = %e, "cannot undeclare the features key");
        }
    }
}

impl Twists {
    /// The task that publishes what other doors announce (their steps, in JSON), and passes
    /// on to [`Twists::maintain_keys`] which sessions are ROS 2 nodes and which are deleted. The door's own steps never pass here: its
    /// subscriber sends them at once, in the encoding the robot asked for.
    pub(super) async fn follow(
        self: Arc<Self>,
        mut events: tokio::sync::mpsc::UnboundedReceiver<EngineEvent>,
    ) {
        while let Some(event) = events.recv().await {
            match event {
                EngineEvent::Stepped {
                    id,
                    result,
                    stamp_ns,
                } => {
                    let stamp = stamp_ns.map(Time::from_nanos);
                    self.send_stamped(&id, &result, Reply::Json, true, stamp)
                }
                EngineEvent::Configured { id } => {
                    let _ = self.claims.send(Claim::Serve(id.clone()));
                    self.follow_node(id);
                }
                EngineEvent::Deleted { id } => {
                    let _ = self.claims.send(Claim::Deleted(id.clone()));
                    let _ = self.keys.send(KeyChange::Undeclare(id));
                }
                EngineEvent::Yielded { id } => {
                    let _ = self.claims.send(Claim::Yielded(id.clone()));
                    let _ = self.keys.send(KeyChange::Undeclare(id));
                }
            }
        }
    }
}
