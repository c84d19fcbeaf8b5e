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
//!
//! A liveliness token `<prefix>/service` announces the service. How the door joins zenoh
//! is [`crate::settings::ZenohSettings`].

mod publisher;
mod queryables;
mod ros2;
mod subscribers;

use std::sync::Arc;

use proto::keys;

use crate::engine::Engine;
use crate::settings::ZenohSettings;
use publisher::Twists;

/// The running zenoh door; dropping it undeclares everything, [`ZenohDoor::close`] also
/// closes the session.
pub struct ZenohDoor {
    session: zenoh::Session,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    declared: Vec<Box<dyn Send + Sync>>,
}

impl ZenohDoor {
    /// Opens the zenoh session and declares everything the door serves.
    pub async fn start(engine: Arc<Engine>, settings: &ZenohSettings) -> anyhow::Result<Self> {
        anyhow::ensure!(
            keys::valid_prefix(&settings.prefix),
            "invalid key prefix {:?}",
            settings.prefix
        );
        let session = zenoh::open(settings.to_config()?)
            .await
            .map_err(|e| anyhow::anyhow!("opening the zenoh session: {e}"))?;
        let prefix = settings.prefix.as_str();
        let z = |e: zenoh::Error| anyhow::anyhow!("zenoh: {e}");
        let (twists, key_changes) = Twists::new(
            engine.clone(),
            session.clone(),
            prefix.into(),
            settings.express,
        );
        let mut tasks = vec![tokio::spawn(twists.clone().maintain_keys(key_changes))];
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
        tracing::info!(prefix = %prefix, listen = ?settings.listen, connect = ?settings.connect, "zenoh door open");
        Ok(Self {
            session,
            tasks,
            declared,
        })
    }

    /// Closes the zenoh session (bounded in time).
    pub async fn close(self) {
        for task in &self.tasks {
            task.abort();
        }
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
