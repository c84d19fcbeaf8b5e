//! The session engine: every session of the service, behind one API that both doors (HTTP
//! and zenoh) call, so the same measurement gives the same twist whichever way it came.
//!
//! Sessions live in a sharded map: a measurement takes a shard's read lock just long enough
//! to clone the session's `Arc`, then locks only its own session. There is no global lock on
//! the per-measurement path, and sessions never wait on one another.

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

use proto::{HistoryEntry, SessionConfig, SessionInfo, SessionSummary, StepResult};

use crate::error::ServiceError;
use crate::metrics::Metrics;
use crate::session::Session;
use crate::sharded_map::ShardedMap;
use crate::store::{PersistedSession, Store};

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
            max_points: crate::control::MAX_POINTS,
        }
    }
}

/// The door a measurement came through.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Door {
    Http,
    Zenoh,
}

/// Told of what happens to sessions whichever door caused it: the zenoh door publishes on the
/// session's twist key the result of every step that came through another door (so a watcher
/// sees every step; its own it sends itself, in the encoding the robot asked for) and
/// undeclares a deleted session's keys.
pub trait EngineObserver: Send + Sync {
    /// A measurement that came through `door` was stepped.
    fn stepped(&self, id: &str, result: &StepResult, door: Door);
    /// A session was deleted.
    fn deleted(&self, id: &str);
}

impl<T: EngineObserver> EngineObserver for Arc<T> {
    fn stepped(&self, id: &str, result: &StepResult, door: Door) {
        (**self).stepped(id, result, door)
    }
    fn deleted(&self, id: &str) {
        (**self).deleted(id)
    }
}

pub struct Engine {
    sessions: ShardedMap<Arc<Mutex<Session>>>,
    observer: std::sync::OnceLock<Box<dyn EngineObserver>>,
    count: AtomicUsize,
    next_id: AtomicU64,
    limits: EngineLimits,
    store: Option<Store>,
    pub metrics: Metrics,
}

fn lock(session: &Mutex<Session>) -> MutexGuard<'_, Session> {
    // A panic while a session was locked leaves it as the last complete step left it.
    session
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl Engine {
    /// An engine, with its sessions loaded from `store` if there is one.
    pub fn new(limits: EngineLimits, store: Option<Store>) -> Result<Self, ServiceError> {
        let engine = Self {
            sessions: ShardedMap::default(),
            observer: std::sync::OnceLock::new(),
            count: AtomicUsize::new(0),
            next_id: AtomicU64::new(1),
            limits,
            store,
            metrics: Metrics::default(),
        };
        if let Some(store) = &engine.store {
            for saved in store.load_all()? {
                let id = saved.config.id.clone().unwrap_or_default();
                match Session::new(id.clone(), saved.config) {
                    Ok(mut session) => {
                        if let Some(estimates) = &saved.inverse_depths {
                            session.restore_estimates(estimates)?;
                        }
                        engine.insert(id, session);
                    }
                    Err(e) => {
                        tracing::warn!(session = %id, error = %e, "stored session not restored")
                    }
                }
            }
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
        self.sessions
            .get(id)
            .ok_or_else(|| ServiceError::UnknownSession(id.to_string()))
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

    fn persist(&self, session: &Session) -> Result<(), ServiceError> {
        if let Some(store) = &self.store {
            store.save(&PersistedSession::of(session))?;
        }
        Ok(())
    }

    /// Creates a session; 409 if the id is taken.
    pub fn create(&self, config: SessionConfig) -> Result<SessionInfo, ServiceError> {
        let id = self.checked_id(&config)?;
        self.check_points(&config)?;
        let session = Session::new(id.clone(), config)?;
        let info = session.info();
        // Checked and inserted under the shard's lock, so that two creations of one id
        // cannot both succeed, nor the loser's configuration reach the store.
        self.sessions.with_shard(&id, |shard| {
            if shard.contains_key(&id) {
                return Err(ServiceError::DuplicateSession(id.clone()));
            }
            if self.len() >= self.limits.max_sessions {
                return Err(ServiceError::LimitReached(format!(
                    "this service holds at most {} sessions",
                    self.limits.max_sessions
                )));
            }
            self.persist(&session)?;
            shard.insert(id.clone(), Arc::new(Mutex::new(session)));
            self.count.fetch_add(1, Ordering::Relaxed);
            Ok(())
        })?;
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
        let Ok(existing) = self.get(id) else {
            return self.create(config);
        };
        self.check_points(&config)?;
        let mut session = lock(&existing);
        if config.setpoint.is_none() && config.points == session.config().points {
            config.setpoint = session.config().setpoint.clone();
        }
        let replacement = Session::new(id.to_string(), config)?;
        self.persist(&replacement)?;
        *session = replacement;
        tracing::info!(session = %id, "session reconfigured");
        Ok(session.info())
    }

    pub fn delete(&self, id: &str) -> Result<(), ServiceError> {
        if self.sessions.remove(id).is_none() {
            return Err(ServiceError::UnknownSession(id.to_string()));
        }
        self.count.fetch_sub(1, Ordering::Relaxed);
        if let Some(observer) = self.observer.get() {
            observer.deleted(id);
        }
        if let Some(store) = &self.store {
            store.remove(id)?;
        }
        tracing::info!(session = %id, "session deleted");
        Ok(())
    }

    /// Sets the observer; only the first call takes effect.
    pub fn observe(&self, observer: Box<dyn EngineObserver>) {
        let _ = self.observer.set(observer);
    }

    /// One measurement, come through `door`, through the session's law.
    pub fn step(
        &self,
        id: &str,
        m: &proto::Measurement,
        door: Door,
    ) -> Result<StepResult, ServiceError> {
        let started = Instant::now();
        let session = self.get(id).inspect_err(|_| self.metrics.count_error())?;
        let result = lock(&session).step(m, started);
        match &result {
            Ok(r) => {
                self.metrics.count_step(started.elapsed());
                if let Some(observer) = self.observer.get() {
                    observer.stepped(id, r, door);
                }
            }
            Err(_) => self.metrics.count_error(),
        }
        result
    }

    pub fn set_setpoint(&self, id: &str, points: &[[f64; 2]]) -> Result<(), ServiceError> {
        let session = self.get(id)?;
        let mut session = lock(&session);
        session.set_setpoint(points)?;
        self.persist(&session)
    }

    pub fn reset(&self, id: &str) -> Result<(), ServiceError> {
        let session = self.get(id)?;
        let mut session = lock(&session);
        session.reset();
        self.persist(&session)
    }

    pub fn mark_stale(&self, id: &str) -> Result<(), ServiceError> {
        lock(&*self.get(id)?).mark_stale();
        Ok(())
    }

    pub fn info(&self, id: &str) -> Result<SessionInfo, ServiceError> {
        Ok(lock(&*self.get(id)?).info())
    }

    pub fn history(&self, id: &str, last: usize) -> Result<Vec<HistoryEntry>, ServiceError> {
        Ok(lock(&*self.get(id)?).history(last))
    }

    fn all(&self) -> Vec<Arc<Mutex<Session>>> {
        self.sessions.values()
    }

    /// Every session, sorted by id.
    pub fn list(&self) -> Vec<SessionSummary> {
        let mut list: Vec<SessionSummary> = self.all().iter().map(|s| lock(s).summary()).collect();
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

    /// Writes the estimates of every session whose estimates changed since the last flush
    /// (all of them with `everything`).
    pub fn flush(&self, everything: bool) -> Result<usize, ServiceError> {
        let Some(store) = &self.store else {
            return Ok(0);
        };
        let batch: Vec<PersistedSession> = self
            .all()
            .iter()
            .filter_map(|s| {
                let mut s = lock(s);
                (s.take_dirty() || everything).then(|| PersistedSession::of(&s))
            })
            .collect();
        store.save_all(&batch)?;
        Ok(batch.len())
    }
}
