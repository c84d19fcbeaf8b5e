//! The zenoh door: a thin adapter between the key space of `proto::keys` and the engine.
//!
//! - `publisher`: step results out on `<prefix>/sessions/<id>/twist`: its own steps at
//!   once, and those the engine's events announce (steps through HTTP), so that `servo
//!   watch` over zenoh sees a robot that uses HTTP; and the per-session key declarations.
//! - `subscribers`: measurements, set-points and robots' liveliness tokens in.
//! - `queryables`: `get` on the session list and on each session's state, config,
//!   set-point, history, delete and reset.
//! - `ros2`: sessions that are ROS 2 nodes on rmw_zenoh's keys: twists out as
//!   `TwistStamped`, measurements in as `PolygonStamped`, and the graph's liveliness tokens.
//! - `cluster`: the other services on the prefix: who serves which session, replicas,
//!   takeover ([`crate::cluster`] has the decisions).
//!
//! A liveliness token `<prefix>/service` announces the service. How the door joins zenoh
//! is [`crate::settings::ZenohSettings`]. The door speaks only for the sessions this service
//! serves, and for a session nobody serves only when placement gives it here: a service
//! never answers for another's session.

mod cluster;
mod publisher;
mod queryables;
mod ros2;
mod subscribers;

use std::sync::Arc;

use proto::keys;

use crate::engine::Engine;
use crate::settings::ZenohSettings;
pub use cluster::{Joined, Remote, join};
use publisher::Twists;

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
    /// `engine`, which joins the cluster `joined` learnt.
    pub async fn start(
        engine: Arc<Engine>,
        settings: &ZenohSettings,
        joined: Joined,
    ) -> anyhow::Result<Self> {
        let Joined {
            session,
            cluster,
            declared: joined_declared,
            heard,
            replicate_interval,
        } = joined;
        engine.join(cluster.clone());
        let prefix = settings.prefix.as_str();
        let z = |e: zenoh::Error| anyhow::anyhow!("zenoh: {e}");
        let ownership = cluster::Ownership::new(engine.clone(), session.clone(), prefix.into());
        let (claims, claimed) = tokio::sync::mpsc::unbounded_channel();
        let (twists, key_changes) = Twists::new(
            engine.clone(),
            session.clone(),
            prefix.into(),
            settings.express,
            cluster.me(),
            claims.clone(),
        );
        let mut tasks = vec![
            tokio::spawn(twists.clone().maintain_keys(key_changes)),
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
            let twists = twists.clone();
            async move {
                let mut tick = tokio::time::interval(std::time::Duration::from_secs(1));
                loop {
                    tick.tick().await;
                    twists.forget_unheard();
                }
            }
        }));
        // The sessions restored before the door opened are served from here on.
        for summary in engine.list() {
            let _ = claims.send(cluster::Claim::Serve(summary.id));
        }
        if let Some(events) = engine.events() {
            tasks.push(tokio::spawn(twists.clone().follow(events)));
        }
        // Sessions restored before the door opened; one created meanwhile is also in the
        // events, and following a session twice changes nothing.
        for id in engine.ros2_nodes() {
            twists.follow_node(id);
        }
        let mut declared = subscribers::declare(&session, &engine, &twists, prefix)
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
    pub fn remote(&self, prefix: &str) -> Remote {
        Remote {
            session: self.session.clone(),
            prefix: prefix.into(),
        }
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
