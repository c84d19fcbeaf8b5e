//! One session: its configuration, and beside it, one part per job:
//!
//! - [`law_state`]: the law, its state, what its steps left, the history ([`history`]);
//! - [`activity`]: when its robot was last heard (liveness, rate, the watchdog);
//! - [`copies`]: what the store and the other services have not seen of it yet;
//! - [`vision`]: for a session whose points come from camera frames, its detector;
//! - its watchers: the viewers' ring ([`crate::viewers`]) and its recording.
//!
//! A `Session` knows nothing of transports or of other sessions; the engine owns the map of
//! them and the locking. What a step comes to leaves through the engine's
//! [`Outbox`], once.

mod activity;
mod copies;
mod history;
mod law_state;
pub mod vision;

use std::sync::Arc;
use std::time::Instant;

use proto::compact::Reply;
use proto::{HistoryEntry, SessionConfig, SessionInfo, SessionSummary, StepResult};

use crate::camera_frame::Frame;
use crate::clock::unix_ns;
use crate::error::ServiceError;
use crate::outbox::{Outbox, Outcome};
use crate::recorder::{Prepared, Recording};
use crate::store::PersistedSession;
use crate::viewers::{Receiver, SessionEvent, Viewers};
use activity::Activity;
use copies::Copies;
use law_state::LawState;
use vision::TagVision;

/// Depths (m) from inverse depths, `None` where unknown.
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
    law: LawState,
    activity: Activity,
    copies: Copies,
    viewers: Viewers,
    recording: Option<Arc<Recording>>,
    vision: Option<Arc<TagVision>>,
    /// Deleted: nothing may be written to the store for it any more.
    deleted: bool,
}

impl Session {
    /// A new session; `config.id` is set to `id`, which must be valid, and its point count
    /// to what its features give.
    pub fn new(id: String, mut config: SessionConfig) -> Result<Self, ServiceError> {
        config.points = config
            .derived_points()
            .map_err(ServiceError::InvalidConfig)?;
        check_service_fields(&config)?;
        let vision = match &config.features {
            Some(proto::Features::Apriltag(tags)) => Some(Arc::new(TagVision::new(tags, &config)?)),
            None => None,
        };
        let law = LawState::new(&config)?;
        config.id = Some(id.clone());
        Ok(Self {
            id,
            config,
            law,
            activity: Activity::default(),
            copies: Copies::default(),
            viewers: Viewers::default(),
            recording: None,
            vision,
            deleted: false,
        })
    }

    pub fn id(&self) -> &str {
        &self.id
    }

    pub fn config(&self) -> &SessionConfig {
        &self.config
    }

    /// One measurement, whose outcome (its result, or its refusal) goes to `outbox`, with
    /// the `detections` it was made from when it came from a camera frame. `now` drives the
    /// watchdog: after a silence longer than the watchdog time the step does not trust the
    /// displacement since the last one.
    pub fn step(
        &mut self,
        m: &proto::Measurement,
        now: Instant,
        reply: Reply,
        outbox: &Outbox,
        seen: Option<(Vec<proto::TagDetection>, &Frame)>,
    ) -> Result<StepResult, ServiceError> {
        let (detections, frame) = match seen {
            Some((d, f)) => (Some(d), Some(f)),
            None => (None, None),
        };
        let interrupted = self.activity.interrupted(now, self.config.watchdog);
        let was_stalled = self.law.last().map(|o| o.status) == Some(servo_law::Status::Stalled);
        let (mut result, refused) = match self.law.step(&self.id, m, interrupted) {
            Ok((result, estimates)) => {
                self.activity.heard(now);
                self.copies.stepped(estimates);
                if result.status == proto::StepStatus::Stalled && !was_stalled {
                    tracing::warn!(
                        session = %self.id,
                        law = self.config.law.kind(),
                        rms_px = result.image_error.map(|e| e.rms_px),
                        "stalled: the {} law acts on almost none of the image error and will \
                         not reach the goal; a new set-point, a reset or another law may",
                        self.config.law.kind()
                    );
                }
                (result, None)
            }
            Err(e) => {
                let e = ServiceError::from(e);
                let refusal = StepResult {
                    frame: self.config.twist_frame,
                    ..StepResult::rejected(self.id.clone(), Some(m.seq), e.detail())
                };
                (refusal, Some(e))
            }
        };
        if let (Some(vision), Some(_)) = (&self.vision, &detections) {
            vision.count(match refused {
                None => vision::Fate::Stepped,
                Some(_) => vision::Fate::Refused,
            });
        }
        result.detections = detections;
        outbox.post(
            &mut self.viewers,
            || proto::StepEvent {
                received_ns: unix_ns(),
                interrupted,
                measurement: m.clone(),
                result: result.clone(),
            },
            frame,
            &Outcome {
                session: &self.id,
                result: &result,
                reply,
                stamp_ns: m.stamp_ns,
                epoch: self.copies.epoch,
            },
        );
        match refused {
            None => Ok(result),
            Some(e) => Err(e),
        }
    }

    /// Sets the desired points; the configuration remembers them (and is persisted).
    pub fn set_setpoint(&mut self, points: &[[f64; 2]]) -> Result<(), ServiceError> {
        self.law.set_desired(points)?;
        self.config.setpoint = Some(points.to_vec());
        self.copies.configured();
        self.viewers.send(SessionEvent::Setpoint(points.to_vec()));
        Ok(())
    }

    /// A new camera model (a ROS 2 `CameraInfo`): the intrinsics and lens replaced, the
    /// set-point (in pixels), the estimates, the counts and the history kept, the image
    /// points seen so far forgotten. `false` when it is the camera the session has.
    pub fn set_camera(&mut self, camera: proto::Camera) -> Result<bool, ServiceError> {
        if self.config.camera == camera {
            return Ok(false);
        }
        let mut config = self.config.clone();
        config.camera = camera;
        let vision = match (&config.features, &self.vision) {
            (Some(proto::Features::Apriltag(tags)), Some(v)) => {
                Some(Arc::new(v.with_camera(tags, &config)?))
            }
            _ => None,
        };
        self.law.set_camera(&config)?;
        self.vision = vision;
        self.config = config;
        self.copies.configured();
        Ok(true)
    }

    /// Back to the initial estimates; the set-point is kept.
    pub fn reset(&mut self) {
        self.law.reset();
        self.copies.reset();
        self.viewers.send(SessionEvent::Reset);
    }

    /// Marks the session stale (watchdog, or the robot's liveliness token went away).
    pub fn mark_stale(&mut self) {
        if self.activity.mark_stale() {
            self.law.interrupt();
        }
    }

    /// Marks the session stale if it has been silent past its watchdog time.
    pub fn check_watchdog(&mut self, now: Instant) -> bool {
        let silent = self.activity.silent_past(now, self.config.watchdog);
        if silent {
            self.mark_stale();
        }
        silent
    }

    /// Whether anyone may be watching it.
    pub fn is_watched(&self) -> bool {
        self.viewers.watched()
    }

    /// Its camera frames' detector and tags, when its points come from frames.
    pub fn vision(&self) -> Option<Arc<TagVision>> {
        self.vision.clone()
    }

    /// What the store keeps of it.
    pub fn persisted(&self) -> PersistedSession {
        PersistedSession {
            config: self.config.clone(),
            inverse_depths: self.estimates().map(<[f64]>::to_vec),
            epoch: self.copies.epoch,
        }
    }

    /// The current inverse depth estimates, for the store (`None` without an estimator).
    pub fn estimates(&self) -> Option<&[f64]> {
        self.law.estimates()
    }

    /// Restores saved estimates (a restart, a takeover).
    pub fn restore_estimates(&mut self, inverse_depths: &[f64]) -> Result<(), ServiceError> {
        if self.law.restore(inverse_depths)? {
            self.copies.restored = true;
        }
        Ok(())
    }

    /// Continues a session that another service served (a takeover) or that the store kept:
    /// its epoch, and the steps already made.
    pub fn continue_from(&mut self, epoch: u64, steps: u64) {
        self.copies.epoch = epoch;
        self.law.steps = steps;
    }

    pub fn epoch(&self) -> u64 {
        self.copies.epoch
    }

    /// Its ownership epoch is now `epoch` (claimed on the consensus store); its steps go on.
    pub fn set_epoch(&mut self, epoch: u64) {
        self.copies.epoch = epoch;
    }

    /// Whether its estimates changed since the last call (for the store's flush).
    pub fn take_unsaved(&mut self) -> bool {
        self.copies.take_unsaved()
    }

    /// The replica of what changed since the last one was taken, if anything did: with the
    /// configuration only when that changed too.
    pub fn take_replica(&mut self, service: &str, http: Option<&str>) -> Option<proto::Replica> {
        let with_config = self.copies.take_unreplicated()?;
        let mut replica = self.replica(service, http);
        if !with_config {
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
            steps: self.law.steps,
            epoch: self.copies.epoch,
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

    pub fn is_deleted(&self) -> bool {
        self.deleted
    }

    /// The session as it is now and a new viewer of what happens from here, taken together
    /// so that no event falls between them.
    pub fn watch(&mut self) -> (SessionInfo, Receiver) {
        (self.info(), self.viewers.subscribe())
    }

    /// Starts the recording `prepared` for this session, from its state now.
    pub fn start_recording(&mut self, prepared: Prepared) {
        let events = self.viewers.subscribe();
        let estimates = self.law.estimates_for_recording(self.copies.restored);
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

    pub fn info(&self) -> SessionInfo {
        SessionInfo {
            id: self.id.clone(),
            config: self.config.clone(),
            liveness: self.activity.liveness(),
            steps: self.law.steps,
            rejected: self.law.rejected,
            setpoint: self.config.setpoint.clone(),
            depths: self.law.depths(),
            last: self.law.last_result(&self.id),
            recording: self.recording.as_ref().map(|r| r.state()),
            service: None,
            epoch: self.copies.epoch,
            frames: self.vision.as_ref().map(|v| v.counts()),
        }
    }

    pub fn summary(&self) -> SessionSummary {
        let last = self.law.last();
        SessionSummary {
            id: self.id.clone(),
            law: self.config.law.kind().to_string(),
            points: self.config.points,
            liveness: self.activity.liveness(),
            steps: self.law.steps,
            last_status: last.map(|o| servo_law::proto_conversion::step_status(o.status)),
            last_rms_px: last.map(|o| o.error_rms).filter(|v| !v.is_nan()),
            rate_hz: self.activity.rate_hz(),
            last_seen_s: self.activity.last_seen_s(),
            service: None,
        }
    }

    pub fn history(&self, last: usize) -> Vec<HistoryEntry> {
        self.law.history(last)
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
        if ros2.frame_id_for(config.twist_frame).is_none() {
            let field = match config.twist_frame {
                proto::TwistFrame::Base => "base_frame_id",
                _ => "tool_frame_id",
            };
            return Err(ServiceError::InvalidConfig(format!(
                "ros2.{field} is required when twist_frame is {}: it is the twists' frame_id",
                config.twist_frame.as_str()
            )));
        }
        if ros2.image_topic.is_some() && config.features.is_none() {
            return Err(ServiceError::InvalidConfig(
                "ros2.image_topic needs `features`: the tags to find in the frames".into(),
            ));
        }
    }
    Ok(())
}
