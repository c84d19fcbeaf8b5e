//! The session engine: every session of the service, behind one API that both doors (HTTP
//! and zenoh) call, so the same measurement gives the same twist whichever way it came.
//!
//! Sessions live in a sharded map (`dashmap`): a measurement takes a shard's read lock just
//! long enough to clone the session's `Arc`, then locks only its own session. There is no
//! global lock on the per-measurement path, and sessions never wait on one another.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Instant, SystemTime};

use dashmap::DashMap;
use dashmap::mapref::entry::Entry;

use proto::{HistoryEntry, SessionConfig, SessionInfo, SessionSummary, StepResult};

use crate::cluster::Cluster;
use crate::error::ServiceError;
use crate::metrics::Metrics;
use crate::recorder::{self, Prepared};
use crate::session::Session;
use crate::store::{Change, PersistedSession, StoreWriter};
use crate::viewers;

/// Limits that protect the service.
#[derive(Debug, Clone, Copy)]
pub struct EngineLimits {
    pub max_sessions: usize,
    pub max_points: usize,
}

impl Default for EngineLimits {
    fn default() -> Self {
        Self {
            max_sessions: 20_000,
            max_points: servo_law::MAX_POINTS,
        }
    }
}

/// What the engine tells whoever listens (the zenoh door): the result of a step that a
/// door announced, and deleted sessions. The flow is one-way: the engine never calls back
/// into a door.
#[derive(Debug, Clone, PartialEq)]
pub enum EngineEvent {
    /// A step made through a door that does not publish its own results (HTTP), so that
    /// the session's twist key carries every step.
    Stepped {
        id: String,
        result: Box<StepResult>,
        /// The measurement's `stamp_ns`.
        stamp_ns: Option<i64>,
    },
    /// The session was created or reconfigured.
    Configured { id: String },
    /// The session is gone.
    Deleted { id: String },
    /// The session is served by another service now (it had the higher epoch): gone from
    /// here, but not deleted.
    Yielded { id: String },
}

/// A session of the engine, looked up ([`Engine::handle`]).
pub struct Handle(Arc<Mutex<Session>>);

pub struct Engine {
    sessions: DashMap<String, Arc<Mutex<Session>>>,
    events: std::sync::OnceLock<tokio::sync::mpsc::UnboundedSender<EngineEvent>>,
    count: AtomicUsize,
    next_id: AtomicU64,
    limits: EngineLimits,
    store: Option<StoreWriter>,
    /// Where sessions with `record = true` are recorded; `None` refuses them.
    recordings: Option<PathBuf>,
    /// The other services on the zenoh network, once the zenoh door has joined them.
    cluster: std::sync::OnceLock<Arc<Cluster>>,
    pub metrics: Metrics,
}

fn lock(session: &Mutex<Session>) -> MutexGuard<'_, Session> {
    // A panic while a session was locked leaves it as the last complete step left it.
    session
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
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
            sessions: DashMap::new(),
            events: std::sync::OnceLock::new(),
            count: AtomicUsize::new(0),
            next_id: AtomicU64::new(1),
            limits,
            store,
            recordings,
            cluster: std::sync::OnceLock::new(),
            metrics: Metrics::default(),
        };
        let restoring = !saved.is_empty();
        for saved in saved {
            let id = saved.config.id.clone().unwrap_or_default();
            match Session::new(id.clone(), saved.config) {
                Ok(mut session) => {
                    if let Some(estimates) = &saved.inverse_depths {
                        session.restore_estimates(estimates)?;
                    }
                    session.continue_from(saved.epoch, 0);
                    match engine.prepare_recording(&session) {
                        Ok(Some(prepared)) => session.start_recording(prepared),
                        Ok(None) => {}
                        Err(e) => {
                            tracing::warn!(session = %id, error = %e, "restored session not recorded")
                        }
                    }
                    engine.insert(id, session);
                }
                Err(e) => {
                    tracing::warn!(session = %id, error = %e, "stored session not restored")
                }
            }
        }
        if restoring {
            tracing::info!(sessions = engine.len(), "sessions restored");
        }
        Ok(engine)
    }

    fn insert(&self, id: String, session: Session) {
        if self
            .sessions
            .insert(id, Arc::new(Mutex::new(session)))
            .is_none()
        {
            self.count.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn get(&self, id: &str) -> Result<Arc<Mutex<Session>>, ServiceError> {
        // The shard's read lock is held only for the clone of the `Arc`.
        match self.sessions.get(id) {
            Some(s) => Ok(s.value().clone()),
            None => Err(self.absent(id)),
        }
    }

    /// Why there is no session `id` here: another service serves it, or nobody does.
    fn absent(&self, id: &str) -> ServiceError {
        match self.cluster().and_then(|c| c.owner(id)) {
            Some(owner) => ServiceError::Elsewhere {
                id: id.to_string(),
                service: owner.service,
                http: owner.http,
            },
            None => ServiceError::UnknownSession(id.to_string()),
        }
    }

    /// Joins the other services on the zenoh network (once; the zenoh door calls it).
    pub fn join(&self, cluster: Arc<Cluster>) {
        let _ = self.cluster.set(cluster);
    }

    pub fn cluster(&self) -> Option<&Arc<Cluster>> {
        self.cluster.get()
    }

    /// Whether this service has the session `id`.
    pub fn has(&self, id: &str) -> bool {
        self.sessions.contains_key(id)
    }

    pub fn len(&self) -> usize {
        self.count.load(Ordering::Relaxed)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn new_id(&self) -> String {
        loop {
            let id = format!("s{}", self.next_id.fetch_add(1, Ordering::Relaxed));
            if self.get(&id).is_err() {
                return id;
            }
        }
    }

    fn checked_id(&self, config: &SessionConfig) -> Result<String, ServiceError> {
        match &config.id {
            Some(id) if !proto::keys::valid_session_id(id) => {
                Err(ServiceError::InvalidId(id.clone()))
            }
            Some(id) => Ok(id.clone()),
            None => Ok(self.new_id()),
        }
    }

    fn check_points(&self, config: &SessionConfig) -> Result<(), ServiceError> {
        if config.points > self.limits.max_points {
            return Err(ServiceError::LimitReached(format!(
                "{} points; this service takes at most {} per session",
                config.points, self.limits.max_points
            )));
        }
        Ok(())
    }

    /// Queues the session's record for the store; called under the session's lock (or, for
    /// a new session, its shard's), so that one session's records reach the disk in order.
    fn persist(&self, session: &Session) {
        if let Some(store) = &self.store {
            store.send(Change::Save(Box::new(PersistedSession::of(session))));
        }
    }

    /// A session's lock, or `UnknownSession` if it was deleted after it was looked up.
    fn live<'a>(
        &self,
        id: &str,
        session: &'a Mutex<Session>,
    ) -> Result<MutexGuard<'a, Session>, ServiceError> {
        let guard = lock(session);
        if guard.is_deleted() {
            return Err(ServiceError::UnknownSession(id.to_string()));
        }
        Ok(guard)
    }

    /// The recording a session's configuration asks for, its file made: before anything
    /// changes, since this can fail. A configuration that asks to be recorded needs a
    /// folder to record into.
    fn prepare_recording(&self, session: &Session) -> Result<Option<Prepared>, ServiceError> {
        match (&self.recordings, session.config().record) {
            (_, false) => Ok(None),
            (None, true) => Err(ServiceError::InvalidConfig(
                "`record` is set, but this service records nowhere (no recording folder)".into(),
            )),
            (Some(dir), true) => recorder::prepare(dir, session.id(), session.config()).map(Some),
        }
    }

    /// Finishes every recording's file with what has happened so far (the service is
    /// stopping), and waits until they are written.
    pub fn finish_recordings(&self) {
        let recordings: Vec<_> = self
            .all()
            .iter()
            .filter_map(|s| lock(s).recording())
            .collect();
        recordings.iter().for_each(|r| r.stop());
        for r in &recordings {
            if !r.wait() {
                tracing::warn!(path = %r.state().path, "a recording was not finished in time");
            }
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
        let recording = self.prepare_recording(&session)?;
        // Checked and inserted under the shard's lock, so that two creations of one id
        // cannot both succeed, nor the loser's configuration reach the store.
        let info = match self.sessions.entry(id.clone()) {
            Entry::Occupied(_) => return Err(ServiceError::DuplicateSession(id)),
            Entry::Vacant(_) if self.len() >= self.limits.max_sessions => {
                return Err(ServiceError::LimitReached(format!(
                    "this service holds at most {} sessions",
                    self.limits.max_sessions
                )));
            }
            Entry::Vacant(slot) => {
                // Before any step can reach it, so that the recording misses none.
                if let Some(prepared) = recording {
                    session.start_recording(prepared);
                }
                self.persist(&session);
                let info = session.info();
                slot.insert(Arc::new(Mutex::new(session)));
                self.count.fetch_add(1, Ordering::Relaxed);
                self.tell(EngineEvent::Configured { id: id.clone() });
                info
            }
        };
        tracing::info!(session = %id, "session created");
        Ok(info)
    }

    /// Creates the session `id`, or replaces its configuration (and state). A configuration
    /// without a set-point keeps the old one.
    pub fn configure(
        &self,
        id: &str,
        mut config: SessionConfig,
    ) -> Result<SessionInfo, ServiceError> {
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
            Err(ServiceError::UnknownSession(_)) => return self.create(config),
            Err(e) => return Err(e),
        };
        self.check_points(&config)?;
        let mut session = self.live(id, &existing)?;
        if config.setpoint.is_none() && config.points == session.config().points {
            config.setpoint = session.config().setpoint.clone();
        }
        let mut replacement = Session::new(id.to_string(), config)?;
        let recording = self.prepare_recording(&replacement)?;
        replacement.replace_viewers_of(&mut session);
        if let Some(prepared) = recording {
            replacement.start_recording(prepared);
        }
        self.persist(&replacement);
        self.tell(EngineEvent::Configured { id: id.to_string() });
        *session = replacement;
        tracing::info!(session = %id, "session reconfigured");
        Ok(session.info())
    }

    pub fn delete(&self, id: &str) -> Result<(), ServiceError> {
        self.remove(id, EngineEvent::Deleted { id: id.to_string() })?;
        tracing::info!(session = %id, "session deleted");
        Ok(())
    }

    /// Gives the session up to the other service that serves it too ([`Cluster::yields`]):
    /// gone from here and from this service's store, its robot served by the other.
    pub fn yield_session(&self, id: &str) -> Result<(), ServiceError> {
        self.remove(id, EngineEvent::Yielded { id: id.to_string() })?;
        self.metrics.count_yielded();
        tracing::warn!(session = %id, "session served by another service too: given up to it");
        Ok(())
    }

    fn remove(&self, id: &str, event: EngineEvent) -> Result<(), ServiceError> {
        let Some((_, session)) = self.sessions.remove(id) else {
            return Err(self.absent(id));
        };
        self.count.fetch_sub(1, Ordering::Relaxed);
        self.tell(event);
        // Under the session's lock: no record of it can be queued after its removal.
        let mut session = lock(&session);
        session.mark_deleted();
        if let Some(store) = &self.store {
            store.send(Change::Remove(id.to_string()));
        }
        Ok(())
    }

    /// Takes over a session that another service served, from its replica: the same id,
    /// configuration, set-point, estimates and step count, one epoch later. `false` if this
    /// service has it already.
    pub fn adopt(&self, replica: proto::Replica) -> Result<bool, ServiceError> {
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
        session.continue_from(replica.epoch + 1, replica.steps);
        // A recording cannot go on from another host's file: it starts anew here.
        let recording = self.prepare_recording(&session).unwrap_or_else(|e| {
            tracing::warn!(session = %id, error = %e, "taken-over session not recorded");
            None
        });
        match self.sessions.entry(id.clone()) {
            Entry::Occupied(_) => return Ok(false),
            Entry::Vacant(slot) => {
                if let Some(prepared) = recording {
                    session.start_recording(prepared);
                }
                self.persist(&session);
                slot.insert(Arc::new(Mutex::new(session)));
                self.count.fetch_add(1, Ordering::Relaxed);
                self.tell(EngineEvent::Configured { id: id.clone() });
            }
        }
        self.metrics.count_takeover();
        tracing::info!(session = %id, from = %replica.service, steps = replica.steps, "session taken over");
        Ok(true)
    }

    /// The session's epoch, if this service has it.
    pub fn epoch(&self, id: &str) -> Option<u64> {
        let session = self.sessions.get(id)?.value().clone();
        Some(lock(&session).epoch())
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
            .iter()
            .filter(|e| proto::placement::score(cluster.me(), e.key()) % slots == slot)
            .map(|e| e.value().clone())
            .collect::<Vec<_>>()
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
        self.all()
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
        let session = self.sessions.get(id)?.value().clone();
        let s = lock(&session);
        (!s.is_deleted()).then(|| s.replica(cluster.me(), cluster.http()))
    }

    /// The engine's events, for the one listener there may be (the zenoh door); `None`
    /// after the first call.
    pub fn events(&self) -> Option<tokio::sync::mpsc::UnboundedReceiver<EngineEvent>> {
        let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
        self.events.set(tx).ok().map(|()| rx)
    }

    fn tell(&self, event: EngineEvent) {
        if let Some(events) = self.events.get() {
            let _ = events.send(event);
        }
    }

    /// One measurement through the session's law.
    pub fn step(&self, id: &str, m: &proto::Measurement) -> Result<StepResult, ServiceError> {
        let started = Instant::now();
        let session = self.get(id).inspect_err(|_| self.metrics.count_error())?;
        self.run_step(&session, m, started)
    }

    /// The session `id`, looked up once, for [`Engine::step_on`].
    pub fn handle(&self, id: &str) -> Option<Handle> {
        self.sessions.get(id).map(|s| Handle(s.value().clone()))
    }

    /// [`Engine::step`] on a session already looked up: for a door that finds out whose
    /// a measurement is before it reads it.
    pub fn step_on(
        &self,
        session: &Handle,
        m: &proto::Measurement,
    ) -> Result<StepResult, ServiceError> {
        self.run_step(&session.0, m, Instant::now())
    }

    fn run_step(
        &self,
        session: &Mutex<Session>,
        m: &proto::Measurement,
        started: Instant,
    ) -> Result<StepResult, ServiceError> {
        let result = lock(session).step(m, started);
        match &result {
            Ok(_) => self.metrics.count_step(started.elapsed()),
            Err(_) => self.metrics.count_error(),
        }
        result
    }

    /// Tells the listener of a step's result: for a door that does not publish results
    /// itself, so that the session's twist key carries every step.
    pub fn announce(&self, id: &str, result: &StepResult, stamp_ns: Option<i64>) {
        // Nothing is copied when nobody listens.
        if let Some(events) = self.events.get() {
            let _ = events.send(EngineEvent::Stepped {
                id: id.to_string(),
                result: Box::new(result.clone()),
                stamp_ns,
            });
        }
    }

    pub fn set_setpoint(&self, id: &str, points: &[[f64; 2]]) -> Result<(), ServiceError> {
        let session = self.get(id)?;
        let mut session = self.live(id, &session)?;
        session.set_setpoint(points)?;
        self.persist(&session);
        Ok(())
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

    pub fn info(&self, id: &str) -> Result<SessionInfo, ServiceError> {
        let mut info = lock(&*self.get(id)?).info();
        info.service = self.cluster().map(|c| c.me().to_string());
        Ok(info)
    }

    pub fn history(&self, id: &str, last: usize) -> Result<Vec<HistoryEntry>, ServiceError> {
        Ok(lock(&*self.get(id)?).history(last))
    }

    /// A snapshot of every session, so that none is locked while the map is.
    fn all(&self) -> Vec<Arc<Mutex<Session>>> {
        self.sessions.iter().map(|s| s.value().clone()).collect()
    }

    /// The ROS 2 node the session is now, if it exists and is one.
    pub fn ros2_of(&self, id: &str) -> Option<proto::Ros2Config> {
        let session = self.get(id).ok()?;
        let session = lock(&session);
        (!session.is_deleted())
            .then(|| session.config().ros2.clone())
            .flatten()
    }

    /// The ids of the sessions that are ROS 2 nodes: for a door that starts after sessions
    /// were restored.
    pub fn ros2_nodes(&self) -> Vec<String> {
        self.all()
            .iter()
            .filter_map(|s| {
                let s = lock(s);
                (!s.is_deleted() && s.config().ros2.is_some())
                    .then(|| s.config().id.clone().unwrap_or_default())
            })
            .collect()
    }

    /// Every session, sorted by id.
    pub fn list(&self) -> Vec<SessionSummary> {
        let service = self.cluster().map(|c| c.me().to_string());
        let mut list: Vec<SessionSummary> = self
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

    /// Marks sessions silent past their watchdog time as stale; returns how many.
    pub fn sweep_watchdogs(&self, now: Instant) -> usize {
        self.all()
            .iter()
            .filter(|s| lock(s).check_watchdog(now))
            .count()
    }

    /// Queues for the store the record of every session whose estimates changed since the
    /// last flush (all of them with `everything`); returns how many.
    pub fn flush(&self, everything: bool) -> usize {
        let Some(store) = &self.store else {
            return 0;
        };
        let started = SystemTime::now();
        let mut queued = 0;
        for session in self.all() {
            let mut s = lock(&session);
            if !s.is_deleted() && (s.take_dirty() || everything) {
                store.send(Change::Save(Box::new(PersistedSession::of(&s))));
                queued += 1;
            }
        }
        store.mark(started);
        queued
    }

    /// Blocks until the store has committed everything queued so far (never on an async
    /// worker).
    pub fn sync_store(&self) {
        if let Some(store) = &self.store {
            store.sync();
        }
    }

    /// The Prometheus text of `/metrics`.
    pub fn render_metrics(&self) -> String {
        let mut text = self
            .metrics
            .render(self.len(), self.store.as_ref().map(|s| &*s.stats));
        if let Some(cluster) = self.cluster() {
            crate::metrics::metric(
                &mut text,
                "servo_replicas_held",
                "gauge",
                "Replicas this service keeps of sessions other services serve.",
                cluster.replicas_held(),
            );
            crate::metrics::metric(
                &mut text,
                "servo_services_live",
                "gauge",
                "Services on the zenoh network under this prefix, this one among them.",
                cluster.live().len(),
            );
        }
        text
    }
}
