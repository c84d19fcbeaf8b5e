//! What the zenoh door hears: measurements on `<prefix>/sessions/*/features`, camera frames
//! on `<prefix>/sessions/*/image`, set-points on `<prefix>/sessions/*/setpoint`, and robots'
//! liveliness tokens on `<prefix>/robots/*`.
//!
//! A measurement is JSON or, when the sample's encoding says so, the compact binary form
//! (`proto::compact`), and is stepped in the subscriber callback itself: a step is
//! microseconds, and a hop through a task would cost more than the work. Its outcome leaves
//! through the engine's outbox at once, its result in the encoding the robot asked for. A
//! frame is handed to the threads that read frames (`crate::frames`), and its step leaves
//! the same way. Whatever cannot be read or is refused gets a `rejected` result with a zero
//! twist on the twist key: a robot never waits on silence. What is for a session another
//! service serves is left to it, without a word ([`super::speaks_for`]).

use std::sync::Arc;

use proto::compact::{self, Reply};
use proto::frame::FrameHeader;
use proto::{ErrorDetail, StepResult, keys};
use zenoh::bytes::Encoding;
use zenoh::sample::{Sample, SampleKind};

use super::session_keys::SessionKeys;
use super::twists::Twists;
use crate::engine::{Engine, Handle};
use crate::error::ServiceError;
use crate::frames::{Frame, Frames, MAX_FRAME_BYTES};
use crate::goal_image;
use crate::payload;

/// What the subscribers share.
pub(super) struct Doors {
    pub(super) engine: Arc<Engine>,
    pub(super) frames: Arc<Frames>,
    pub(super) twists: Arc<Twists>,
    pub(super) keys: Arc<SessionKeys>,
    pub(super) prefix: String,
    /// Where set-points are read, off zenoh's threads.
    pub(super) runtime: tokio::runtime::Handle,
}

impl Doors {
    /// The session of the sample on `key`, looked up before anything is read, if this
    /// service speaks for it: on a prefix several services share, most of what a service
    /// hears is another's, and is dropped unread. `Some((id, None))` for a session nobody
    /// serves that placement gives here.
    fn whose<'k>(&self, key: &'k str) -> Option<(&'k str, Option<Handle>)> {
        let id = keys::session_of(&self.prefix, key)?;
        let session = self.engine.handle(id);
        if session.is_none()
            && let Some(cluster) = self.engine.cluster()
        {
            if cluster.served_elsewhere(id) {
                self.keys.hear(id);
                return None;
            }
            // On a consensus store, a session replicated here is someone's, perhaps between
            // an owner that went and its heir: not this service's to refuse.
            if self.engine.fence().is_some() && cluster.holds_replica(id) {
                return None;
            }
            if !cluster.places_here(id) {
                return None;
            }
        }
        Some((id, session))
    }

    /// A refusal of what came for session `id` before its session could read it: through
    /// the outbox when the session is here, else the door's own answer on the twist key.
    fn refuse(&self, id: &str, seq: Option<u64>, error: ErrorDetail) {
        if !self
            .engine
            .refuse_unread(id, seq, error.clone(), Reply::Json)
            && !self.engine.fenced()
        {
            self.twists
                .answer(id, &StepResult::rejected(id, seq, error), Reply::Json);
        }
    }

    /// Steps the measurement in `sample`: its outcome leaves through the engine's outbox.
    fn on_measurement(&self, compact_encoding: &Encoding, sample: &Sample) {
        let Some((id, session)) = self.whose(sample.key_expr().as_str()) else {
            return;
        };
        let bytes = sample.payload().to_bytes();
        let measurement = if let Err(e) = payload::bounded(&bytes) {
            Err((None, e))
        } else if sample.encoding() == compact_encoding {
            proto::Measurement::from_compact(&bytes)
                .map_err(|e| (compact::seq_of(&bytes), ServiceError::from(e)))
        } else {
            payload::decode::<proto::Measurement>(&bytes)
                .map(|m| (m, Reply::Json))
                .map_err(|e| (payload::seq_of(&bytes), e))
        };
        match (measurement, session) {
            (Ok((m, reply)), Some(session)) => {
                // Stepped or refused, the outcome is out already.
                let _ = self.engine.step_on(id, &session, &m, reply);
            }
            (Ok(_), None) if self.engine.fenced() => self.engine.metrics().count_fenced(),
            (Ok((m, reply)), None) => {
                self.engine.metrics().count_error();
                let unknown = ServiceError::UnknownSession(id.to_string());
                let refusal = StepResult::rejected(id, Some(m.seq), unknown.detail());
                self.twists.answer(id, &refusal, reply);
            }
            (Err((seq, e)), _) => self.refuse(id, seq, e.detail()),
        }
    }

    /// Hands the camera frame in `sample` to the threads that read frames.
    fn on_image(&self, sample: &Sample) {
        let Some((id, _)) = self.whose(sample.key_expr().as_str()) else {
            return;
        };
        let payload = sample.payload();
        if payload.len() > MAX_FRAME_BYTES {
            let e = ServiceError::TooLarge {
                size: payload.len(),
                max: MAX_FRAME_BYTES,
            };
            return self.refuse(id, None, e.detail());
        }
        // One copy, out of zenoh's buffers (a frame comes in fragments); the image stays
        // in it, handed to the frame threads as it is.
        let bytes = bytes::Bytes::from(payload.to_bytes().into_owned());
        let (header, image_len) = match FrameHeader::decode(&bytes) {
            Ok((header, image)) => (header, image.len()),
            Err(e) => {
                let seq = (bytes.len() >= 16)
                    .then(|| u64::from_le_bytes(bytes[8..16].try_into().unwrap_or([0; 8])));
                let e = ServiceError::BadImage(e.to_string());
                return self.refuse(id, seq.filter(|_| bytes.starts_with(b"SVFR")), e.detail());
            }
        };
        let seq = header.seq;
        let frame = Frame {
            header,
            image: bytes.slice(bytes.len() - image_len..),
        };
        if let Err(e) = self.frames.submit(id, frame, None) {
            self.refuse(id, Some(seq), e.detail());
        }
    }

    /// Sets the set-point in `sample`; a refusal is the door's answer, on the twist key, as
    /// for a measurement.
    fn on_setpoint(&self, sample: &Sample) {
        let Some(id) = keys::session_of(&self.prefix, sample.key_expr().as_str()) else {
            return;
        };
        let payload = sample.payload();
        let bytes = payload.to_bytes();
        if !goal_image::is_goal_image(&bytes) {
            // JSON is set here, in order with the measurements that follow it.
            if let Err(e) = goal_image::set_json(&self.engine, id, &bytes) {
                refused_setpoint(&self.engine, &self.twists, id, &e);
            }
            return;
        }
        if payload.len() > MAX_FRAME_BYTES {
            let e = ServiceError::TooLarge {
                size: payload.len(),
                max: MAX_FRAME_BYTES,
            };
            return refused_setpoint(&self.engine, &self.twists, id, &e);
        }
        let bytes = bytes::Bytes::from(bytes.into_owned());
        let (engine, twists, id) = (self.engine.clone(), self.twists.clone(), id.to_string());
        // A goal image is read and searched off zenoh's thread.
        self.runtime.spawn(async move {
            if let Err(e) = goal_image::teach_payload(&engine, &id, bytes).await {
                refused_setpoint(&engine, &twists, &id, &e);
            }
        });
    }

    /// A robot's liveliness token went away: its session is stale at once.
    fn on_robot(&self, sample: &Sample) {
        if sample.kind() == SampleKind::Delete
            && let Some(id) = keys::robot_of(&self.prefix, sample.key_expr().as_str())
            && self.engine.mark_stale(id).is_ok()
        {
            tracing::info!(session = %id, "robot left: session stale");
        }
    }
}

/// A refused set-point is answered on the twist key, as a refused measurement is.
fn refused_setpoint(engine: &Arc<Engine>, twists: &Twists, id: &str, e: &ServiceError) {
    if super::speaks_for(engine, id) && !engine.fenced() {
        tracing::info!(session = %id, error = %e, "set-point refused");
        twists.answer(id, &StepResult::rejected(id, None, e.detail()), Reply::Json);
    }
}

/// Declares the subscribers; dropping what it returns undeclares them.
pub(super) async fn declare(
    session: &zenoh::Session,
    doors: Arc<Doors>,
) -> zenoh::Result<Vec<Box<dyn Send + Sync>>> {
    let prefix = doors.prefix.clone();
    let compact_encoding = Encoding::from(compact::MEASUREMENT_ENCODING);
    let d = doors.clone();
    let features = session
        .declare_subscriber(keys::any_session(&prefix, "features"))
        .callback(move |sample| d.on_measurement(&compact_encoding, &sample))
        .await?;
    let d = doors.clone();
    let images = session
        .declare_subscriber(keys::any_session(&prefix, "image"))
        .callback(move |sample| d.on_image(&sample))
        .await?;
    let d = doors.clone();
    let setpoints = session
        .declare_subscriber(keys::any_session(&prefix, "setpoint"))
        .callback(move |sample| d.on_setpoint(&sample))
        .await?;
    let robots = session
        .liveliness()
        .declare_subscriber(keys::any_robot(&prefix))
        .callback(move |sample| doors.on_robot(&sample))
        .await?;
    Ok(vec![
        Box::new(features),
        Box::new(images),
        Box::new(setpoints),
        Box::new(robots),
    ])
}
