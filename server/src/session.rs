//! One session: its configuration, the control law and its state, and a bounded history.
//! The conversion between the wire types and the control library is [`crate::wire`].
//!
//! A `Session` knows nothing of transports or of other sessions; the engine owns the map of
//! them and the locking.

use std::sync::Arc;
use std::time::Instant;

use proto::{
    HistoryEntry, Liveness, SessionConfig, SessionInfo, SessionSummary, StepResult, StepStatus,
};

use crate::error::ServiceError;
use crate::recorder::{self, Recording};
use crate::viewers::{Receiver, SessionEvent, Viewers};
use servo_law::proto_conversion::{self as wire, Estimator};
use servo_law::{DepthEstimator, EstimatorOutcome, ServoLaw, ServoState, StepOutput};

/// One step, as the history keeps it (depths are kept beside, in one flat ring).
#[derive(Debug, Clone, Copy)]
struct Record {
    seq: u64,
    status: StepStatus,
    rms_px: f64,
    lyapunov: f64,
    twist: proto::Twist,
}

/// A fixed-capacity ring of the last steps; never allocates once full.
#[derive(Debug)]
struct HistoryRing {
    records: Vec<Record>,
    depths: Vec<f64>,
    points: usize,
    next: usize,
}

impl HistoryRing {
    fn new(capacity: usize, points: usize) -> Self {
        Self {
            records: Vec::with_capacity(capacity),
            depths: vec![0.0; capacity * points],
            points,
            next: 0,
        }
    }

    fn capacity(&self) -> usize {
        self.depths.len() / self.points.max(1)
    }

    fn push(&mut self, record: Record, inverse_depths: &[f64]) {
        let slot = self.next;
        if self.records.len() < self.capacity() {
            self.records.push(record);
        } else {
            self.records[slot] = record;
        }
        self.depths[slot * self.points..(slot + 1) * self.points].copy_from_slice(inverse_depths);
        self.next = (slot + 1) % self.capacity();
    }

    /// The last `n` steps, oldest first.
    fn last(&self, n: usize) -> Vec<HistoryEntry> {
        let len = self.records.len();
        let n = n.min(len);
        let start = if len < self.capacity() { 0 } else { self.next };
        (len - n..len)
            .map(|k| {
                let slot = (start + k) % len;
                let r = self.records[slot];
                HistoryEntry {
                    seq: r.seq,
                    status: r.status,
                    rms_px: r.rms_px,
                    lyapunov: r.lyapunov,
                    twist: r.twist,
                    depths: depths_of(&self.depths[slot * self.points..(slot + 1) * self.points]),
                }
            })
            .collect()
    }
}

/// Now, ns since the Unix epoch: the time stamp of what viewers and recordings are told.
pub(crate) fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

fn depths_of(inverse_depths: &[f64]) -> Vec<Option<f64>> {
    inverse_depths
        .iter()
        .map(|t| (*t > 0.0).then(|| 1.0 / t))
        .collect()
}

/// A servo session.
#[derive(Debug)]
pub struct Session {
    id: String,
    config: SessionConfig,
    law: ServoLaw,
    state: ServoState<Estimator>,
    history: HistoryRing,
    steps: u64,
    rejected: u64,
    /// The last step's output and the inverse depths it left, kept without allocating; the
    /// wire result is built from them only when it is asked for.
    last: Option<StepOutput>,
    last_inverse_depths: Vec<f64>,
    /// Their variances, NaN for a law that has none.
    last_variances: Vec<f64>,
    last_seen: Option<Instant>,
    stale: bool,
    /// Estimates changed since they were last written to the store.
    dirty: bool,
    /// Anything a replica carries changed since the last replica was taken.
    unreplicated: bool,
    /// The configuration (or set-point) changed since the last replica was taken.
    config_unreplicated: bool,
    /// How many times the session has changed service ([`proto::Replica::epoch`]).
    epoch: u64,
    /// Deleted: nothing may be written to the store for it any more.
    deleted: bool,
    /// Seconds between steps lately (exponential average), 0 before the second step.
    interval_s: f64,
    /// Who watches the session live.
    viewers: Viewers,
    /// Its recording, when its configuration asks for one.
    recording: Option<Arc<Recording>>,
    /// Its estimates came from the store, not from the law's initial values.
    restored: bool,
}

impl Session {
    /// A new session; `config.id` must already be set and valid.
    pub fn new(id: String, mut config: SessionConfig) -> Result<Self, ServiceError> {
        check_service_fields(&config)?;
        let (law, state) = wire::law_and_state(&config)?;
        config.id = Some(id.clone());
        let n = config.points;
        Ok(Self {
            history: HistoryRing::new(config.history, config.points),
            id,
            config,
            law,
            state,
            steps: 0,
            rejected: 0,
            last: None,
            last_inverse_depths: vec![0.0; n],
            last_variances: vec![f64::NAN; n],
            last_seen: None,
            stale: false,
            dirty: false,
            unreplicated: true,
            config_unreplicated: true,
            epoch: 0,
            deleted: false,
            interval_s: 0.0,
            viewers: Viewers::default(),
            recording: None,
            restored: false,
        })
    }

    pub fn id(&self) -> &str {
        &self.id
    }

    pub fn config(&self) -> &SessionConfig {
        &self.config
    }

    /// One measurement. `now` drives the watchdog: after a silence longer than the watchdog
    /// time the step does not trust the displacement since the last one.
    pub fn step(
        &mut self,
        m: &proto::Measurement,
        now: Instant,
    ) -> Result<StepResult, ServiceError> {
        let gap = self
            .last_seen
            .is_some_and(|t| now.duration_since(t).as_secs_f64() > self.config.watchdog);
        let interrupted = gap || self.stale;
        let out = match wire::step(&self.law, &mut self.state, m, interrupted) {
            Ok(out) => out,
            Err(e) => return Err(self.refuse(m, interrupted, e.into())),
        };
        if let Some(t) = self.last_seen {
            let dt = now.duration_since(t).as_secs_f64();
            self.interval_s = if self.interval_s == 0.0 {
                dt
            } else {
                0.8 * self.interval_s + 0.2 * dt
            };
        }
        self.last_seen = Some(now);
        self.stale = false;
        self.steps += 1;
        self.unreplicated = true;
        if self.state.estimator().is_some() && out.estimator != EstimatorOutcome::NotRun {
            self.dirty = true;
        }
        let result = wire::result_of(&self.id, &out, &self.state);
        self.history.push(
            Record {
                seq: out.sequence,
                status: result.status,
                rms_px: out.error_rms,
                lyapunov: out.lyapunov,
                twist: result.twist,
            },
            self.state.inverse_depths(),
        );
        self.last = Some(out);
        self.last_inverse_depths
            .copy_from_slice(self.state.inverse_depths());
        for (i, v) in self.last_variances.iter_mut().enumerate() {
            *v = self
                .state
                .estimator()
                .and_then(|e| e.inverse_depth_variance(i))
                .unwrap_or(f64::NAN);
        }
        self.show(m, interrupted, || result.clone());
        Ok(result)
    }

    /// Tells the viewers (and the recording) of a step, when anyone watches: the event is
    /// built only then.
    fn show(
        &mut self,
        m: &proto::Measurement,
        interrupted: bool,
        result: impl FnOnce() -> StepResult,
    ) {
        if self.viewers.watched() {
            self.viewers
                .send(SessionEvent::Step(Box::new(proto::StepEvent {
                    received_ns: unix_ns(),
                    interrupted,
                    measurement: m.clone(),
                    result: result(),
                })));
        }
    }

    /// Counts a refused measurement, and shows it to the viewers as the robot gets it.
    fn refuse(
        &mut self,
        m: &proto::Measurement,
        interrupted: bool,
        e: ServiceError,
    ) -> ServiceError {
        self.rejected += 1;
        let id = self.id.clone();
        self.show(m, interrupted, || {
            StepResult::rejected(id, Some(m.seq), e.detail())
        });
        e
    }

    /// Sets the desired points; the configuration remembers them (and is persisted).
    pub fn set_setpoint(&mut self, points: &[[f64; 2]]) -> Result<(), ServiceError> {
        self.law.set_desired(&mut self.state, points)?;
        self.config.setpoint = Some(points.to_vec());
        self.unreplicated = true;
        self.config_unreplicated = true;
        self.viewers.send(SessionEvent::Setpoint(points.to_vec()));
        Ok(())
    }

    /// Back to the initial estimates; the set-point is kept.
    pub fn reset(&mut self) {
        self.state.reset();
        self.dirty = true;
        self.unreplicated = true;
        self.viewers.send(SessionEvent::Reset);
    }

    /// Marks the session stale (watchdog, or the robot's liveliness token went away).
    pub fn mark_stale(&mut self) {
        if !self.stale {
            self.stale = true;
            self.state.interrupt();
        }
    }

    /// Marks the session stale if it has been silent past its watchdog time.
    pub fn check_watchdog(&mut self, now: Instant) -> bool {
        if let Some(t) = self.last_seen
            && !self.stale
            && now.duration_since(t).as_secs_f64() > self.config.watchdog
        {
            self.mark_stale();
            return true;
        }
        false
    }

    pub fn liveness(&self) -> Liveness {
        match (self.last_seen, self.stale) {
            (None, _) => Liveness::Idle,
            (Some(_), true) => Liveness::Stale,
            (Some(_), false) => Liveness::Active,
        }
    }

    /// The current inverse depth estimates, for the store (`None` without an estimator).
    pub fn estimates(&self) -> Option<&[f64]> {
        self.state.estimator().map(|e| e.inverse_depths())
    }

    /// Restores saved estimates (a restart).
    pub fn restore_estimates(&mut self, inverse_depths: &[f64]) -> Result<(), ServiceError> {
        if let Some(e) = self.state.estimator_mut() {
            e.restore(inverse_depths)?;
            self.restored = true;
        }
        Ok(())
    }

    /// Continues a session that another service served (a takeover) or that the store kept:
    /// its epoch, and the steps already made.
    pub fn continue_from(&mut self, epoch: u64, steps: u64) {
        self.epoch = epoch;
        self.steps = steps;
    }

    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    /// The replica of what changed since the last one was taken, if anything did: with the
    /// configuration only when that changed too.
    pub fn take_replica(&mut self, service: &str, http: Option<&str>) -> Option<proto::Replica> {
        if !std::mem::take(&mut self.unreplicated) {
            return None;
        }
        let mut replica = self.replica(service, http);
        if !std::mem::take(&mut self.config_unreplicated) {
            replica.config = None;
        }
        Some(replica)
    }

    /// What the other services keep of this session, served by `service`, configuration
    /// included.
    pub fn replica(&self, service: &str, http: Option<&str>) -> proto::Replica {
        proto::Replica {
            id: self.id.clone(),
            config: Some(self.config.clone()),
            inverse_depths: self.estimates().map(<[f64]>::to_vec),
            steps: self.steps,
            epoch: self.epoch,
            service: service.to_string(),
            http: http.map(str::to_string),
        }
    }

    /// Marks the session deleted (the engine has removed it).
    pub fn mark_deleted(&mut self) {
        self.deleted = true;
        self.viewers.send(SessionEvent::Deleted);
        self.viewers = Viewers::default();
    }

    /// The session as it is now and a new viewer of what happens from here, taken together
    /// so that no event falls between them.
    pub fn watch(&mut self) -> (SessionInfo, Receiver) {
        (self.info(), self.viewers.subscribe())
    }

    /// Starts the recording `prepared` for this session, from its state now.
    pub fn start_recording(&mut self, prepared: recorder::Prepared) {
        let events = self.viewers.subscribe();
        let estimates = self
            .state
            .estimator()
            .filter(|_| self.steps > 0 || self.restored)
            .map(|e| (e.inverse_depths(), self.steps));
        self.recording = Some(prepared.start(estimates, events));
    }

    /// The session's recording, if it is recorded.
    pub fn recording(&self) -> Option<Arc<Recording>> {
        self.recording.clone()
    }

    /// Takes over the viewers of the session this one replaces, and tells them.
    pub fn replace_viewers_of(&mut self, old: &mut Session) {
        self.viewers = std::mem::take(&mut old.viewers);
        self.viewers.send(SessionEvent::Configured);
    }

    pub fn is_deleted(&self) -> bool {
        self.deleted
    }

    /// Takes the dirty flag: true if the estimates changed since the last call.
    pub fn take_dirty(&mut self) -> bool {
        std::mem::take(&mut self.dirty)
    }

    pub fn info(&self) -> SessionInfo {
        SessionInfo {
            id: self.id.clone(),
            config: self.config.clone(),
            liveness: self.liveness(),
            steps: self.steps,
            rejected: self.rejected,
            setpoint: self.config.setpoint.clone(),
            depths: depths_of(self.state.inverse_depths()),
            last: self.last.map(|o| {
                let variance = |i: usize| Some(self.last_variances[i]).filter(|v| !v.is_nan());
                let depths = wire::depths_and_std(&self.last_inverse_depths, variance);
                wire::step_result(&self.id, &o, depths)
            }),
            recording: self.recording.as_ref().map(|r| r.state()),
            service: None,
            epoch: self.epoch,
        }
    }

    pub fn summary(&self) -> SessionSummary {
        SessionSummary {
            id: self.id.clone(),
            law: self.config.law.kind().to_string(),
            points: self.config.points,
            liveness: self.liveness(),
            steps: self.steps,
            last_status: self.last.map(|o| wire::step_status(o.status)),
            last_rms_px: self.last.map(|o| o.error_rms),
            rate_hz: match self.liveness() {
                _ if self.interval_s <= 0.0 => None,
                Liveness::Active => Some(1.0 / self.interval_s),
                Liveness::Idle | Liveness::Stale => Some(0.0),
            },
            last_seen_s: self.last_seen.map(|t| t.elapsed().as_secs_f64()),
            service: None,
        }
    }

    pub fn history(&self, last: usize) -> Vec<HistoryEntry> {
        self.history.last(last)
    }
}

/// What only a service reads of a configuration (the law checks the rest).
fn check_service_fields(config: &SessionConfig) -> Result<(), ServiceError> {
    if !(config.watchdog.is_finite() && config.watchdog > 0.0) {
        return Err(ServiceError::InvalidConfig(
            "watchdog must be finite and positive".into(),
        ));
    }
    if !(1..=proto::MAX_HISTORY).contains(&config.history) {
        return Err(ServiceError::InvalidConfig(format!(
            "history must be from 1 to {}",
            proto::MAX_HISTORY
        )));
    }
    if let Some(ros2) = &config.ros2 {
        proto::ros2::graph::check(ros2).map_err(|e| ServiceError::InvalidConfig(e.to_string()))?;
    }
    Ok(())
}
