//! What the other services on the zenoh network need of this engine's sessions: their
//! epochs, their replicas (what changed, spread over the replication interval), and the
//! two moves between services: taking a session over from its replica, and giving one up
//! to a service that serves it at a higher epoch. The decisions are `crate::cluster`'s.

use std::sync::Arc;

use crate::cluster::Cluster;
use crate::error::ServiceError;
use crate::outbox::Change;
use crate::session::Session;

use super::Engine;
use super::registry::lock;

impl Engine {
    /// The other services on the zenoh network, if the service joined them.
    pub fn cluster(&self) -> Option<&Arc<Cluster>> {
        self.cluster.as_ref()
    }

    /// The session's epoch, if this service has it.
    pub fn epoch(&self, id: &str) -> Option<u64> {
        let session = self.sessions.get(id)?;
        Some(lock(&session).epoch())
    }

    /// Sets the session's ownership epoch: it was claimed on the consensus store, by the
    /// write of that revision.
    pub fn set_epoch(&self, id: &str, epoch: u64) {
        if let Some(session) = self.sessions.get(id) {
            lock(&session).set_epoch(epoch);
        }
    }

    /// The session was claimed again, at a new epoch: its doors are told, as of a session
    /// reconfigured (its owner token and twists' attachment follow).
    pub fn claimed(&self, id: &str) {
        if self.has(id) {
            self.outbox.change(Change::Configured(id.to_string()));
        }
    }

    /// The ids of every session here.
    pub fn ids(&self) -> Vec<String> {
        self.sessions
            .all()
            .iter()
            .filter_map(|s| {
                let s = lock(s);
                (!s.is_deleted()).then(|| s.id().to_string())
            })
            .collect()
    }

    /// The replica of every session of `slot` (of `slots`, by id) that changed since its
    /// last one, for the other services: a replication interval visits every slot once, so
    /// that the replicas go out spread over it rather than in one burst.
    pub fn replicas_due(&self, slot: u64, slots: u64) -> Vec<proto::Replica> {
        let Some(cluster) = self.cluster() else {
            return Vec::new();
        };
        let slots = slots.max(1);
        self.sessions
            .all_where(|id| proto::placement::score(cluster.me(), id) % slots == slot)
            .iter()
            .filter_map(|s| {
                let mut s = lock(s);
                (!s.is_deleted())
                    .then(|| s.take_replica(cluster.me(), cluster.http()))
                    .flatten()
            })
            .collect()
    }

    /// The replica of every session, changed or not (for a service that starts).
    pub fn replicas_now(&self) -> Vec<proto::Replica> {
        let Some(cluster) = self.cluster() else {
            return Vec::new();
        };
        self.sessions
            .all()
            .iter()
            .filter_map(|s| {
                let s = lock(s);
                (!s.is_deleted()).then(|| s.replica(cluster.me(), cluster.http()))
            })
            .collect()
    }

    /// The replica of one session, whether or not it changed.
    pub fn replica(&self, id: &str) -> Option<proto::Replica> {
        let cluster = self.cluster()?;
        let session = self.sessions.get(id)?;
        let s = lock(&session);
        (!s.is_deleted()).then(|| s.replica(cluster.me(), cluster.http()))
    }

    /// Takes over a session that another service served, from its replica: the same id,
    /// configuration, set-point, estimates and step count, one epoch later. `false` if this
    /// service has it already.
    pub fn adopt(&self, replica: proto::Replica) -> Result<bool, ServiceError> {
        let epoch = replica.epoch.saturating_add(1);
        self.adopt_at(replica, epoch)
    }

    /// [`Engine::adopt`] at the ownership epoch `epoch` (the revision of the store's write
    /// that gave the session to this service).
    pub fn adopt_at(&self, replica: proto::Replica, epoch: u64) -> Result<bool, ServiceError> {
        let id = replica.id.clone();
        if !proto::keys::valid_session_id(&id) {
            return Err(ServiceError::InvalidId(id));
        }
        let config = replica.config.ok_or_else(|| {
            ServiceError::InvalidConfig(format!("the replica of {id:?} has no configuration"))
        })?;
        self.check_points(&config)?;
        let mut session = Session::new(id.clone(), config)?;
        if let Some(estimates) = &replica.inverse_depths {
            session.restore_estimates(estimates)?;
        }
        session.continue_from(epoch, replica.steps);
        // A recording cannot go on from another host's file: it starts anew here.
        let recording = self
            .recordings
            .prepare(&id, session.config())
            .unwrap_or_else(|e| {
                tracing::warn!(session = %id, error = %e, "taken-over session not recorded");
                None
            });
        let inserted = self.sessions.insert_vacant(&id, None, || {
            if let Some(prepared) = recording {
                session.start_recording(prepared);
            }
            self.persist(&session);
            session
        });
        if inserted.is_err() {
            return Ok(false);
        }
        self.outbox.change(Change::Configured(id.clone()));
        self.metrics.count_takeover();
        tracing::info!(session = %id, from = %replica.service, steps = replica.steps, "session taken over");
        Ok(true)
    }

    /// Gives the session up to the other service that serves it too (`Cluster::yields`):
    /// gone from here and from this service's store, its robot served by the other.
    pub fn yield_session(&self, id: &str) -> Result<(), ServiceError> {
        self.remove(id, Change::Yielded(id.to_string()))?;
        self.metrics.count_yielded();
        tracing::warn!(session = %id, "session served by another service too: given up to it");
        Ok(())
    }
}
