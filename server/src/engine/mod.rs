//! The session engine: every session of the service, behind the one API every door calls,
//! so that the same measurement gives the same twist whichever way it came. Its jobs, a
//! file each:
//!
//! - here: what the doors ask of sessions (create, configure, step, set-points, state);
//! - `registry`: the sessions by id, with no global lock on the per-measurement path;
//! - `replication`: what the other services need (replicas, epochs, takeovers, yielding);
//! - `upkeep`: what the background work does to every session (the watchdog, the store's
//!   flush, the end of recordings).
//!
//! Everything a session does leaves through the outbox (`Outbox`), once; the engine never calls
//! a door.

mod registry;
mod replication;
mod upkeep;

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use proto::compact::Reply;
use proto::{HistoryEntry, SessionConfig, SessionInfo, SessionSummary, StepResult};

use crate::cluster::Cluster;
use crate::error::ServiceError;
use crate::fence::Fence;
use crate::metrics::{Gauges, Metrics};
use crate::outbox::{Change, Follower, Outbox, Outcome};
use crate::recorder::Recordings;
use crate::session::Session;
use crate::settings::LimitSettings;
use crate::store::{PersistedSession, StoreWriter};
use crate::viewers;
use registry::{Refused, Registry, lock};

/// Limits that protect the service.
#[derive(Debug, Clone, Copy)]
pub struct EngineLimits {
    pub max_sessions: usize,
    pub max_points: usize,
}

impl Default for EngineLimits {
    /// The settings' defaults (`[limits]`).
    fn default() -> Self {
        Self::from(&LimitSettings::default())
    }
}

impl From<&LimitSettings> for EngineLimits {
    /// At most the law's points, whatever the settings say.
    fn from(l: &LimitSettings) -> Self {
        Self {
            max_sessions: l.max_sessions,
            max_points: l.max_points.min(servo_law::MAX_POINTS),
        }
    }
}

/// A session of the engine, looked up ([`Engine::handle`]).
pub struct Handle(Arc<Mutex<Session>>);

pub struct Engine {
    sessions: Registry,
    outbox: Outbox,
    limits: EngineLimits,
    store: Option<StoreWriter>,
    recordings: Recordings,
    /// The other services on the zenoh network, when the service joined them.
    cluster: Option<Arc<Cluster>>,
    /// Whether this service may command now, when sessions are owned on a consensus
    /// store (`crate::consensus`): a session steps only while it is open and the session
    /// was claimed (its epoch is not 0).
    fence: Option<Arc<Fence>>,
    metrics: Arc<Metrics>,
}

impl Engine {
    /// An engine with the `saved` sessions, writing changes through `store` if there is one
    /// and recordings into `recordings`.
    pub fn new(
        limits: EngineLimits,
        saved: Vec<PersistedSession>,
        store: Option<StoreWriter>,
        recordings: Option<PathBuf>,
    ) -> Result<Self, ServiceError> {
        let engine = Self {
            sessions: Registry::default(),
            outbox: Outbox::default(),
            limits,
            store,
            recordings: Recordings::new(recordings),
            cluster: None,
            fence: None,
            metrics: Arc::default(),
        };
        let restoring = !saved.is_empty();
        for saved in saved {
            engine.restore(saved)?;
        }
        if restoring {
            tracing::info!(sessions = engine.len(), "sessions restored");
        }
        Ok(engine)
    }

    /// The engine of a service that has joined `cluster`, the other services on its zenoh
    /// network.
    pub fn in_cluster(mut self, cluster: Arc<Cluster>) -> Self {
        self.cluster = Some(cluster);
        self
    }

    /// The engine of a service whose sessions are owned on a consensus store: it steps a
    /// session only while `fence` is open and the session is claimed.
    pub fn fenced_by(mut self, fence: Arc<Fence>) -> Self {
        self.fence = Some(fence);
        self
    }

    /// The fence, when sessions are owned on a consensus store.
    pub fn fence(&self) -> Option<&Arc<Fence>> {
        self.fence.as_ref()
    }

    /// Whether this service is fenced now: then its doors send nothing, not even a
    /// refusal of a session it does not have.
    pub fn fenced(&self) -> bool {
        self.fence.as_ref().is_some_and(|f| !f.open(Instant::now()))
    }

    fn restore(&self, saved: PersistedSession) -> Result<(), ServiceError> {
        let id = saved.config.id.clone().unwrap_or_default();
        let mut session = match Session::new(id.clone(), saved.config) {
            Ok(session) => session,
            Err(e) => {
                tracing::warn!(session = %id, error = %e, "stored session not restored");
                return Ok(());
            }
        };
        if let Some(estimates) = &saved.inverse_depths {
            session.restore_estimates(estimates)?;
        }
        session.continue_from(saved.epoch, 0);
        match self.recordings.prepare(&id, session.config()) {
            Ok(Some(prepared)) => session.start_recording(prepared),
            Ok(None) => {}
            Err(e) => tracing::warn!(session = %id, error = %e, "restored session not recorded"),
        }
        self.sessions.insert(id, session);
        Ok(())
    }

    /// The counters every door adds to, for `/metrics`.
    pub fn metrics(&self) -> &Arc<Metrics> {
        &self.metrics
    }

    /// What `/metrics` shows of the engine beside the counters.
    pub fn gauges(&self) -> Gauges {
        Gauges {
            sessions: self.len(),
            store: self.store.as_ref().map(|s| s.stats.gauges()),
            replicas_held: self.cluster.as_ref().map(|c| c.replicas_held()),
            services_live: self.cluster.as_ref().map(|c| c.live().len()),
            commanding: self.fence.as_ref().map(|f| f.open(Instant::now())),
            ..Gauges::default()
        }
    }

    /// Gives the outbox its follower (the zenoh door), and tells it of every session there
    /// is already; `false` if it had one.
    pub fn follow(&self, follower: Arc<dyn Follower>) -> bool {
        if !self.outbox.follow(follower) {
            return false;
        }
        // A session made meanwhile is told twice: a follower takes that as once.
        for session in self.sessions.all() {
            let id = lock(&session).id().to_string();
            self.outbox.change(Change::Configured(id));
        }
        true
    }

    /// Why there is no session `id` here: another service serves it, or nobody does.
    fn absent(&self, id: &str) -> ServiceError {
        match self.cluster.as_ref().and_then(|c| c.owner(id)) {
            Some(owner) => ServiceError::Elsewhere {
                id: id.to_string(),
                service: owner.service,
                http: owner.http,
            },
            None => ServiceError::UnknownSession(id.to_string()),
        }
    }

    fn get(&self, id: &str) -> Result<Arc<Mutex<Session>>, ServiceError> {
        self.sessions.get(id).ok_or_else(|| self.absent(id))
    }

    /// A session's lock, or `UnknownSession` if it was deleted after it was looked up.
    fn live<'a>(
        &self,
        id: &str,
        session: &'a Mutex<Session>,
    ) -> Result<std::sync::MutexGuard<'a, Session>, ServiceError> {
        let guard = lock(session);
        if guard.is_deleted() {
            return Err(ServiceError::UnknownSession(id.to_string()));
        }
        Ok(guard)
    }

    /// Whether this service has the session `id`.
    pub fn has(&self, id: &str) -> bool {
        self.sessions.has(id)
    }

    pub fn len(&self) -> usize {
        self.sessions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn checked_id(&self, config: &SessionConfig) -> Result<String, ServiceError> {
        match &config.id {
            Some(id) if !proto::keys::valid_session_id(id) => {
                Err(ServiceError::InvalidId(id.clone()))
            }
            Some(id) => Ok(id.clone()),
            None => Ok(self.sessions.new_id()),
        }
    }

    /// Checks the point count (what the features give, when they give it) against the
    /// service's limit.
    fn check_points(&self, config: &SessionConfig) -> Result<(), ServiceError> {
        let points = config
            .derived_points()
            .map_err(ServiceError::InvalidConfig)?;
        if points > self.limits.max_points {
            return Err(ServiceError::LimitReached(format!(
                "{points} points; this service takes at most {} per session",
                self.limits.max_points
            )));
        }
        Ok(())
    }

    /// Queues the session's record for the store; called under the session's lock (or, for
    /// a new session, its shard's), so that one session's records reach the disk in order.
    fn persist(&self, session: &Session) {
        if let Some(store) = &self.store {
            store.send(crate::store::Change::Save(Box::new(session.persisted())));
        }
    }

    /// Creates a session; 409 if the id is taken.
    pub fn create(&self, config: SessionConfig) -> Result<SessionInfo, ServiceError> {
        let id = self.checked_id(&config)?;
        self.check_points(&config)?;
        if let e @ ServiceError::Elsewhere { .. } = self.absent(&id) {
            return Err(e);
        }
        let mut session = Session::new(id.clone(), config)?;
        let recording = self.recordings.prepare(&id, session.config())?;
        let mut info = None;
        let inserted = self
            .sessions
            .insert_vacant(&id, Some(self.limits.max_sessions), || {
                // Before any step can reach it, so that the recording misses none.
                if let Some(prepared) = recording {
                    session.start_recording(prepared);
                }
                self.persist(&session);
                info = Some(session.info());
                session
            });
        match inserted {
            Err(Refused::Taken) => return Err(ServiceError::DuplicateSession(id)),
            Err(Refused::Full) => {
                return Err(ServiceError::LimitReached(format!(
                    "this service holds at most {} sessions",
                    self.limits.max_sessions
                )));
            }
            Ok(()) => {}
        }
        self.outbox.change(Change::Configured(id.clone()));
        tracing::info!(session = %id, "session created");
        info.ok_or(ServiceError::UnknownSession(id))
    }

    /// Creates the session `id`, or replaces its configuration (and state). A configuration
    /// without a set-point keeps the old one. `Ok((info, created))`.
    pub fn configure(
        &self,
        id: &str,
        mut config: SessionConfig,
    ) -> Result<(SessionInfo, bool), ServiceError> {
        if let Some(given) = &config.id
            && given != id
        {
            return Err(ServiceError::InvalidConfig(format!(
                "the configuration names session {given:?}, not {id:?}"
            )));
        }
        config.id = Some(id.to_string());
        let existing = match self.get(id) {
            Ok(existing) => existing,
            Err(ServiceError::UnknownSession(_)) => return Ok((self.create(config)?, true)),
            Err(e) => return Err(e),
        };
        self.check_points(&config)?;
        let mut session = self.live(id, &existing)?;
        let points = config.derived_points().unwrap_or(config.points);
        if config.setpoint.is_none() && points == session.config().points {
            config.setpoint = session.config().setpoint.clone();
        }
        let mut replacement = Session::new(id.to_string(), config)?;
        let recording = self.recordings.prepare(id, replacement.config())?;
        replacement.replace_viewers_of(&mut session);
        if let Some(prepared) = recording {
            replacement.start_recording(prepared);
        }
        self.persist(&replacement);
        *session = replacement;
        self.outbox.change(Change::Configured(id.to_string()));
        tracing::info!(session = %id, "session reconfigured");
        Ok((session.info(), false))
    }

    pub fn delete(&self, id: &str) -> Result<(), ServiceError> {
        self.remove(id, Change::Deleted(id.to_string()))?;
        tracing::info!(session = %id, "session deleted");
        Ok(())
    }

    fn remove(&self, id: &str, change: Change) -> Result<(), ServiceError> {
        let Some(session) = self.sessions.remove(id) else {
            return Err(self.absent(id));
        };
        self.outbox.change(change);
        // Under the session's lock: no record of it can be queued after its removal.
        let mut session = lock(&session);
        session.mark_deleted();
        if let Some(store) = &self.store {
            store.send(crate::store::Change::Remove(id.to_string()));
        }
        Ok(())
    }

    /// One measurement through the session's law; its outcome, stepped or refused, also
    /// leaves through the outbox (the twist key has it in JSON).
    pub fn step(&self, id: &str, m: &proto::Measurement) -> Result<StepResult, ServiceError> {
        self.step_at(id, m, Instant::now())
    }

    /// [`Engine::step`] as if the measurement came at `now`, which drives the session's
    /// watchdog: for a program that feeds recorded measurements at their own times.
    pub fn step_at(
        &self,
        id: &str,
        m: &proto::Measurement,
        now: Instant,
    ) -> Result<StepResult, ServiceError> {
        let session = self.get(id).inspect_err(|_| self.metrics.count_error())?;
        self.run_step(id, &session, m, Reply::Json, now, None)
    }

    /// [`Engine::step`] of a measurement made from a camera frame, its result carrying the
    /// frame's `detections`.
    pub fn step_frame(
        &self,
        id: &str,
        m: &proto::Measurement,
        detections: Vec<proto::TagDetection>,
        frame: &crate::camera_frame::Frame,
    ) -> Result<StepResult, ServiceError> {
        let session = self.get(id).inspect_err(|_| self.metrics.count_error())?;
        self.run_step(
            id,
            &session,
            m,
            Reply::Json,
            Instant::now(),
            Some((detections, frame)),
        )
    }

    /// Whether anyone watches session `id` (a viewer of its events, a recording).
    pub fn watched(&self, id: &str) -> bool {
        self.sessions.get(id).is_some_and(|s| lock(&s).is_watched())
    }

    /// The detector and tags of session `id`, if its points come from camera frames.
    pub fn vision(&self, id: &str) -> Option<Arc<crate::session::vision::TagVision>> {
        let session = self.sessions.get(id)?;
        let session = lock(&session);
        (!session.is_deleted()).then(|| session.vision()).flatten()
    }

    /// The session's vision, for `what` (frames, a goal image, tag goals) that needs one.
    pub fn vision_of(
        &self,
        id: &str,
        what: &str,
    ) -> Result<Arc<crate::session::vision::TagVision>, ServiceError> {
        self.vision(id).ok_or_else(|| {
            if self.has(id) {
                ServiceError::InvalidPayload(format!(
                    "session {id:?} takes points, not {what}: its configuration has no `features`"
                ))
            } else {
                ServiceError::UnknownSession(id.to_string())
            }
        })
    }

    /// The session `id`, looked up once, for [`Engine::step_on`].
    pub fn handle(&self, id: &str) -> Option<Handle> {
        self.sessions.get(id).map(Handle)
    }

    /// [`Engine::step`] on session `id`, already looked up (for a door that finds out whose
    /// a measurement is before it reads it), its result out in the encoding `reply`.
    pub fn step_on(
        &self,
        id: &str,
        session: &Handle,
        m: &proto::Measurement,
        reply: Reply,
    ) -> Result<StepResult, ServiceError> {
        self.run_step(id, &session.0, m, reply, Instant::now(), None)
    }

    fn run_step(
        &self,
        id: &str,
        session: &Mutex<Session>,
        m: &proto::Measurement,
        reply: Reply,
        now: Instant,
        seen: Option<(Vec<proto::TagDetection>, &crate::camera_frame::Frame)>,
    ) -> Result<StepResult, ServiceError> {
        let started = Instant::now();
        let result = match self.live(id, session) {
            Ok(session) if !self.commands(&session, started) => {
                self.metrics.count_fenced();
                Err(ServiceError::NotOwner(id.to_string()))
            }
            Ok(mut session) => session.step(m, now, reply, &self.outbox, seen),
            Err(e) => Err(e),
        };
        match &result {
            Ok(r) => {
                self.metrics.count_step(started.elapsed());
                if r.status == proto::StepStatus::Stalled {
                    self.metrics.count_stalled();
                }
            }
            Err(_) => self.metrics.count_error(),
        }
        result
    }

    /// Whether `session` may command at `now`: always, unless sessions are owned on a
    /// consensus store; then only once claimed, and while the fence is open. A fenced
    /// step leaves nothing through the outbox: the robot hears silence, not a twist.
    fn commands(&self, session: &Session, now: Instant) -> bool {
        self.fence
            .as_ref()
            .is_none_or(|f| session.epoch() != 0 && f.open(now))
    }

    /// A payload for session `id` that its door could not read as a measurement: counted,
    /// and its refusal (`seq` when the door could tell it) out through the outbox if the
    /// session is here. `false` if it is not: the door answers its sender itself.
    pub fn refuse_unread(
        &self,
        id: &str,
        seq: Option<u64>,
        error: proto::ErrorDetail,
        reply: Reply,
    ) -> bool {
        self.metrics.count_error();
        let Some(session) = self.sessions.get(id) else {
            return false;
        };
        let session = lock(&session);
        if session.is_deleted() {
            return false;
        }
        if !self.commands(&session, Instant::now()) {
            return true;
        }
        let refusal = StepResult {
            frame: session.config().twist_frame,
            ..StepResult::rejected(id, seq, error)
        };
        self.outbox.post_unread(&Outcome {
            session: id,
            result: &refusal,
            reply,
            stamp_ns: None,
            epoch: session.epoch(),
        });
        true
    }

    /// Sets the session's set-point, given in pixels or as its tags' poses; the desired
    /// points it now has.
    pub fn set_setpoint(
        &self,
        id: &str,
        setpoint: &proto::Setpoint,
    ) -> Result<Vec<[f64; 2]>, ServiceError> {
        let points = match (setpoint.points.is_empty(), setpoint.tags.is_empty()) {
            (false, true) => setpoint.points.clone(),
            (true, false) => self
                .vision_of(id, "tag goals")?
                .goal_points(&setpoint.tags)?,
            (false, false) => {
                return Err(ServiceError::InvalidPayload(
                    "a set-point is `points` or `tags`, not both".into(),
                ));
            }
            (true, true) => {
                return Err(ServiceError::InvalidPayload(
                    "a set-point needs `points` (px) or `tags` (their poses)".into(),
                ));
            }
        };
        self.set_setpoint_points(id, &points)?;
        Ok(points)
    }

    /// Sets the session's desired points, px.
    pub fn set_setpoint_points(&self, id: &str, points: &[[f64; 2]]) -> Result<(), ServiceError> {
        let session = self.get(id)?;
        let mut session = self.live(id, &session)?;
        session.set_setpoint(points)?;
        self.persist(&session);
        Ok(())
    }

    /// Replaces the session's camera model (a ROS 2 `CameraInfo`); whether it changed.
    pub fn set_camera(&self, id: &str, camera: proto::Camera) -> Result<bool, ServiceError> {
        let session = self.get(id)?;
        let mut session = self.live(id, &session)?;
        let changed = session.set_camera(camera)?;
        if changed {
            self.persist(&session);
            tracing::info!(session = %id, camera = ?camera, "camera model replaced");
        }
        Ok(changed)
    }

    pub fn reset(&self, id: &str) -> Result<(), ServiceError> {
        let session = self.get(id)?;
        let mut session = self.live(id, &session)?;
        session.reset();
        self.persist(&session);
        Ok(())
    }

    pub fn mark_stale(&self, id: &str) -> Result<(), ServiceError> {
        lock(&*self.get(id)?).mark_stale();
        Ok(())
    }

    /// The session now and a live viewer of its events from here on.
    pub fn watch(&self, id: &str) -> Result<(SessionInfo, viewers::Receiver), ServiceError> {
        let session = self.get(id)?;
        Ok(self.live(id, &session)?.watch())
    }

    fn service(&self) -> Option<String> {
        self.cluster.as_ref().map(|c| c.me().to_string())
    }

    pub fn info(&self, id: &str) -> Result<SessionInfo, ServiceError> {
        let mut info = lock(&*self.get(id)?).info();
        info.service = self.service();
        Ok(info)
    }

    pub fn history(&self, id: &str, last: usize) -> Result<Vec<HistoryEntry>, ServiceError> {
        Ok(lock(&*self.get(id)?).history(last))
    }

    /// What `read` takes of the configuration of session `id`, if it is here.
    pub fn config_of<T>(&self, id: &str, read: impl FnOnce(&SessionConfig) -> T) -> Option<T> {
        let session = self.sessions.get(id)?;
        let session = lock(&session);
        (!session.is_deleted()).then(|| read(session.config()))
    }

    /// Every session, sorted by id.
    pub fn list(&self) -> Vec<SessionSummary> {
        let service = self.service();
        let mut list: Vec<SessionSummary> = self
            .sessions
            .all()
            .iter()
            .map(|s| {
                let mut summary = lock(s).summary();
                summary.service.clone_from(&service);
                summary
            })
            .collect();
        list.sort_by(|a, b| a.id.cmp(&b.id));
        list
    }
}
