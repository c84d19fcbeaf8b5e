//! The keys the zenoh door declares per session, and their lifecycle.
//!
//! For each session it serves, the door declares the twist publisher (real-time priority,
//! express delivery as configured, dropped on congestion: a late twist is worth less than the
//! next one) and the features key ([`Declared`] says why the key), and undeclares both when
//! the session goes; `/metrics` counts them. For sessions another service serves, it
//! declares their features keys only ([`SessionKeys::hear`]). Declaring from inside a
//! subscriber callback can stall zenoh's receive path, so one task of ours does it, in the
//! order asked ([`SessionKeys::maintain`]); until it has, twists go out through
//! `Session::put` with the same QoS. The same task keeps each session's ROS 2 node as its
//! configuration says.

use std::sync::Arc;

use dashmap::{DashMap, DashSet};
use proto::keys;
use tokio::sync::mpsc;
use zenoh::bytes::ZBytes;
use zenoh::key_expr::KeyExpr;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};

use super::ros2::Ros2Nodes;
use crate::engine::Engine;
use crate::metrics::Metrics;

/// What the door declares for each session it serves.
pub(super) struct Declared {
    /// On a declared key expression, as zenoh advises for a key put at a high rate: it lets
    /// zenoh refer to the key by a number instead of resolving the string each time.
    pub(super) twist: Publisher<'static>,
    /// The session's features key, declared only so that zenoh keeps a resource for it:
    /// a measurement on a key without one is routed by walking every resource under
    /// `sessions/` (the wildcard subscriber's matches), in time proportional to the number
    /// of sessions. With it, the route is cached.
    features: KeyExpr<'static>,
    /// The session's epoch when the keys were declared, and the twists' attachment for it
    /// (`proto::twist_attachment`), made once.
    pub(super) epoch: u64,
    pub(super) attachment: ZBytes,
}

enum KeyChange {
    Declare(String),
    /// The features key of a session another service serves.
    Hear(String),
    Undeclare(String),
    /// The session's ROS 2 node, if any, may have changed.
    Node(String),
    /// A heard features key no longer needed.
    Unhear(String),
}

pub(super) struct SessionKeys {
    session: zenoh::Session,
    prefix: String,
    /// This service's id, for the twists' attachment.
    service: String,
    express: bool,
    declared: DashMap<String, Arc<Declared>>,
    changes: mpsc::UnboundedSender<KeyChange>,
    /// Sessions asked for and not yet declared: every measurement of such a session would
    /// otherwise queue another request (and allocate its id) until the task gets to it.
    requested: DashSet<String>,
    /// The features keys of sessions another service serves, declared for the reason
    /// [`Declared::features`] gives: this service hears their measurements too (its
    /// subscriber is on every session's key) and drops them, and without a resource zenoh
    /// would route each by a walk over every session's. Only sessions a live service serves
    /// get one, and [`SessionKeys::forget_unheard`] drops those nobody serves any more.
    heard: DashMap<String, KeyExpr<'static>>,
    metrics: Arc<Metrics>,
}

/// The receiving end of the key changes, for [`SessionKeys::maintain`].
pub(super) struct Changes(mpsc::UnboundedReceiver<KeyChange>);

impl SessionKeys {
    pub(super) fn new(
        session: zenoh::Session,
        prefix: String,
        service: String,
        express: bool,
        metrics: Arc<Metrics>,
    ) -> (Arc<Self>, Changes) {
        let (changes, taken) = mpsc::unbounded_channel();
        let keys = Arc::new(Self {
            session,
            prefix,
            service,
            express,
            declared: DashMap::new(),
            changes,
            requested: DashSet::new(),
            heard: DashMap::new(),
            metrics,
        });
        (keys, Changes(taken))
    }

    /// The session's declared keys, if they are declared yet.
    pub(super) fn declared(&self, id: &str) -> Option<Arc<Declared>> {
        // The shard's read lock is held only for the clone of the `Arc`.
        self.declared.get(id).map(|d| d.value().clone())
    }

    /// Asks for the keys of `id`, a session this service serves.
    pub(super) fn request(&self, id: &str) {
        // Checked first, so that a session waiting for its keys allocates no id per step.
        if !self.requested.contains(id) && self.requested.insert(id.to_string()) {
            let _ = self.changes.send(KeyChange::Declare(id.to_string()));
        }
    }

    /// Asks for the features key of `id`, a session another service serves.
    pub(super) fn hear(&self, id: &str) {
        if !self.heard.contains_key(id)
            && !self.requested.contains(id)
            && self.requested.insert(id.to_string())
        {
            let _ = self.changes.send(KeyChange::Hear(id.to_string()));
        }
    }

    /// The session is gone from here: its keys go, and its node.
    pub(super) fn undeclare(&self, id: String) {
        let _ = self.changes.send(KeyChange::Undeclare(id));
    }

    /// Asks for the session's ROS 2 node to follow its configuration.
    pub(super) fn follow_node(&self, id: String) {
        let _ = self.changes.send(KeyChange::Node(id));
    }

    /// Undeclares the features keys of sessions that no live service serves any more, or
    /// that this one serves now.
    pub(super) fn forget_unheard(&self, engine: &Engine) {
        let Some(cluster) = engine.cluster() else {
            return;
        };
        let gone: Vec<String> = self
            .heard
            .iter()
            .filter(|e| engine.has(e.key()) || !cluster.served_elsewhere(e.key()))
            .map(|e| e.key().clone())
            .collect();
        for id in gone {
            let _ = self.changes.send(KeyChange::Unhear(id));
        }
    }

    /// The task that declares and undeclares sessions' keys and ROS 2 nodes, in the order
    /// asked.
    pub(super) async fn maintain(
        self: Arc<Self>,
        Changes(mut changes): Changes,
        nodes: Arc<Ros2Nodes>,
        engine: Arc<Engine>,
    ) {
        while let Some(change) = changes.recv().await {
            match change {
                KeyChange::Declare(id) => {
                    if !self.declared.contains_key(&id) {
                        self.declare(&id, engine.epoch(&id).unwrap_or(0)).await;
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
                    self.remove(&id).await;
                    nodes.follow(&id, &engine).await;
                }
                KeyChange::Node(id) => nodes.follow(&id, &engine).await,
            }
            self.metrics.set_zenoh_declared(self.declared.len());
        }
    }

    async fn declare(&self, id: &str, epoch: u64) {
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
                let attachment = proto::twist_attachment::encode(&self.service, epoch);
                self.declared.insert(
                    id.to_string(),
                    Arc::new(Declared {
                        twist,
                        features,
                        epoch,
                        attachment: ZBytes::from(attachment),
                    }),
                );
            }
            (Err(e), _) | (_, Err(e)) => {
                tracing::warn!(session = %id, error = %e, "cannot declare the session's keys")
            }
        }
    }

    async fn remove(&self, id: &str) {
        if let Some((_, declared)) = self.declared.remove(id)
            && let Err(e) = self.session.undeclare(declared.features.clone()).await
        {
            tracing::warn!(session = %id, error = %e, "cannot undeclare the features key");
        }
    }
}
