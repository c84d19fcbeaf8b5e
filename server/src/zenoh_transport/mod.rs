//! The zenoh door: a thin adapter between the key space of `proto::keys` and the engine.
//!
//! - [`config`]: how the service joins zenoh (its settings as a zenoh configuration).
//! - `subscribers`: measurements, camera frames, set-points and robots' liveliness tokens
//!   in.
//! - `twists`: results out on `<prefix>/sessions/<id>/twist`; the door as the follower of
//!   the engine's outbox, so that every step goes out there, whichever door it came in by.
//! - `session_keys`: the keys declared per session, and their lifecycle.
//! - `queryables`: `get` on the session list and on each session's state, config,
//!   set-point, history, delete and reset.
//! - `ros2`: sessions that are ROS 2 nodes on rmw_zenoh's keys: twists out as
//!   `TwistStamped`, measurements in as `PolygonStamped`, and the graph's liveliness tokens.
//! - `cluster`: the other services on the prefix: who serves which session, replicas,
//!   takeover ([`crate::cluster`] has the decisions).
//!
//! A liveliness token `<prefix>/service` announces the service. The door speaks only for
//! the sessions this service serves, and for a session nobody serves only when placement
//! gives it here: a service never answers for another's session.

mod cluster;
pub mod config;
mod queryables;
mod ros2;
mod session_keys;
mod subscribers;
mod twists;

use std::sync::Arc;

use proto::keys;

use crate::consensus::Consensus;
use crate::engine::Engine;
use crate::frames::Frames;
use crate::settings::ZenohSettings;
pub use cluster::{Joined, join};
use ros2::Ros2Nodes;
use session_keys::SessionKeys;
use twists::{DoorFollower, Twists};

/// Whether the door speaks for session `id`: this service has it, or nobody serves it and
/// placement gives it here (or there is no other service to ask).
pub(super) fn speaks_for(engine: &Engine, id: &str) -> bool {
    engine.has(id) || engine.cluster().is_none_or(|c| c.answers_for_absent(id))
}

/// The running zenoh door; dropping it undeclares everything, [`ZenohDoor::close`] also
/// closes the session.
pub struct ZenohDoor {
    session: zenoh::Session,
    engine: Arc<Engine>,
    prefix: String,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    declared: Vec<Box<dyn Send + Sync>>,
}

impl ZenohDoor {
    /// Declares everything the door serves on the zenoh session `joined` opened, for
    /// `engine` (made in the cluster `joined` learnt), and follows the engine's outbox.
    pub async fn start(
        engine: Arc<Engine>,
        frames: Arc<Frames>,
        settings: &ZenohSettings,
        joined: Joined,
        consensus: Option<Arc<Consensus>>,
    ) -> anyhow::Result<Self> {
        let Joined {
            session,
            cluster,
            declared: joined_declared,
            heard,
            replicate_interval,
        } = joined;
        let prefix = settings.prefix.as_str();
        let z = |e: zenoh::Error| anyhow::anyhow!("zenoh: {e}");
        let metrics = engine.metrics().clone();
        let (claims, claimed) = tokio::sync::mpsc::unbounded_channel();
        let (session_keys, key_changes) = SessionKeys::new(
            session.clone(),
            prefix.into(),
            cluster.me().to_string(),
            settings.express,
            metrics.clone(),
        );
        let ownership = cluster::Ownership::new(
            engine.clone(),
            session.clone(),
            prefix.into(),
            session_keys.clone(),
            consensus,
        );
        let nodes = Arc::new(Ros2Nodes::new(
            session.clone(),
            settings.express,
            metrics,
            &frames,
        ));
        let twists = Arc::new(Twists::new(
            session.clone(),
            prefix.into(),
            settings.express,
            session_keys.clone(),
            cluster.me(),
        ));
        let mut tasks = vec![
            tokio::spawn(
                session_keys
                    .clone()
                    .maintain(key_changes, nodes.clone(), engine.clone()),
            ),
            tokio::spawn(ownership.maintain(claimed)),
            tokio::spawn(cluster::follow(engine.clone(), heard)),
            tokio::spawn(cluster::replicate(
                engine.clone(),
                session.clone(),
                prefix.into(),
                replicate_interval,
            )),
        ];
        tasks.push(tokio::spawn({
            let (keys, engine) = (session_keys.clone(), engine.clone());
            async move {
                let mut tick = tokio::time::interval(std::time::Duration::from_secs(1));
                loop {
                    tick.tick().await;
                    keys.forget_unheard(&engine);
                }
            }
        }));
        // Before anything is heard: every outcome from here on goes out. The sessions
        // restored before the door opened are told to it as configured: served from here,
        // and ROS 2 nodes where they are.
        engine.follow(Arc::new(DoorFollower {
            twists: twists.clone(),
            nodes,
            keys: session_keys.clone(),
            claims,
        }));
        let doors = subscribers::Doors {
            engine: engine.clone(),
            frames,
            twists: twists.clone(),
            keys: session_keys.clone(),
            prefix: prefix.to_string(),
            runtime: tokio::runtime::Handle::current(),
        };
        let mut declared = subscribers::declare(&session, Arc::new(doors))
            .await
            .map_err(z)?;
        declared.extend(joined_declared);
        let replicas = session
            .declare_queryable(keys::replication(prefix, cluster.me()))
            .await
            .map_err(z)?;
        tasks.push(tokio::spawn(cluster::answer_replicas(
            engine.clone(),
            replicas,
            prefix.into(),
        )));
        let token = session
            .liveliness()
            .declare_token(keys::service(prefix))
            .await
            .map_err(z)?;
        declared.push(Box::new(token));
        tasks.extend(
            queryables::declare(&session, &engine, prefix)
                .await
                .map_err(z)?,
        );
        tracing::info!(prefix = %prefix, service = %cluster.me(), listen = ?settings.listen, connect = ?settings.connect, "zenoh door open");
        Ok(Self {
            session,
            engine,
            prefix: prefix.into(),
            tasks,
            declared,
        })
    }

    /// What the HTTP door asks the other services (their session lists).
    pub fn others(&self) -> Arc<dyn crate::cluster::OtherServices> {
        Arc::new(cluster::Remote {
            session: self.session.clone(),
            prefix: self.prefix.clone(),
        })
    }

    /// Closes the zenoh session (bounded in time).
    pub async fn close(self) {
        for task in &self.tasks {
            task.abort();
        }
        // A service that stops on purpose hands over exactly: every session's replica
        // before its tokens go, so that whoever takes it over loses no step.
        cluster::hand_over(&self.engine, &self.session, &self.prefix).await;
        drop(self.declared);
        let closing = self.session.close();
        if tokio::time::timeout(std::time::Duration::from_secs(3), closing)
            .await
            .is_err()
        {
            tracing::warn!("zenoh session did not close within 3 s");
        }
    }
}
