//! What the zenoh door hears: measurements on `<prefix>/sessions/*/features`, set-points on
//! `<prefix>/sessions/*/setpoint`, and robots' liveliness tokens on `<prefix>/robots/*`.
//!
//! A measurement is JSON or, when the sample's encoding says so, the compact binary form
//! (`proto::compact`), and is stepped in the subscriber callback itself: a step is
//! microseconds, and a hop through a task would cost more than the work. Its outcome leaves
//! through the engine's outbox at once, its result in the encoding the robot asked for. A
//! measurement that cannot be read or is refused gets a `rejected` result with a zero twist
//! on the twist key: a robot never waits on silence. A measurement for a session another
//! service serves is left to it, without a word ([`super::speaks_for`]).

use std::sync::Arc;

use proto::compact::{self, Reply};
use proto::{StepResult, keys};
use zenoh::bytes::Encoding;
use zenoh::sample::{Sample, SampleKind};

use super::session_keys::SessionKeys;
use super::twists::Twists;
use crate::engine::Engine;
use crate::error::ServiceError;
use crate::payload;

/// Steps the measurement in `sample`: its outcome leaves through the engine's outbox. The
/// door itself answers only for a session that is not here (on its twist key).
pub(super) fn on_measurement(
    engine: &Engine,
    twists: &Twists,
    keys: &SessionKeys,
    prefix: &str,
    compact_encoding: &Encoding,
    sample: &Sample,
) {
    let Some(id) = keys::session_of(prefix, sample.key_expr().as_str()) else {
        return;
    };
    // Whose it is, before it is read: on a prefix several services share, most of what a
    // service hears is another's, and is dropped unread.
    let session = engine.handle(id);
    if session.is_none()
        && let Some(cluster) = engine.cluster()
    {
        if cluster.served_elsewhere(id) {
            keys.hear(id);
            return;
        }
        if !cluster.places_here(id) {
            return;
        }
    }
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
            let _ = engine.step_on(id, &session, &m, reply);
        }
        (Ok((m, reply)), None) => {
            engine.metrics().count_error();
            let unknown = ServiceError::UnknownSession(id.to_string());
            twists.answer(
                id,
                &StepResult::rejected(id, Some(m.seq), unknown.detail()),
                reply,
            );
        }
        (Err((seq, e)), _) => {
            if !engine.refuse_unread(id, seq, e.detail(), Reply::Json) {
                twists.answer(id, &StepResult::rejected(id, seq, e.detail()), Reply::Json);
            }
        }
    }
}

/// Sets the set-point in `sample`; a refusal is the door's answer, on the twist key, as for
/// a measurement.
pub(super) fn on_setpoint(engine: &Engine, twists: &Twists, prefix: &str, sample: &Sample) {
    let Some(id) = keys::session_of(prefix, sample.key_expr().as_str()) else {
        return;
    };
    let bytes = sample.payload().to_bytes();
    let outcome = payload::bounded(&bytes)
        .and_then(payload::decode::<proto::Setpoint>)
        .and_then(|s| engine.set_setpoint(id, &s.points));
    if let Err(e) = outcome
        && super::speaks_for(engine, id)
    {
        tracing::info!(session = %id, error = %e, "set-point refused");
        twists.answer(id, &StepResult::rejected(id, None, e.detail()), Reply::Json);
    }
}

/// A robot's liveliness token went away: its session is stale at once.
pub(super) fn on_robot(engine: &Engine, prefix: &str, sample: &Sample) {
    if sample.kind() == SampleKind::Delete
        && let Some(id) = keys::robot_of(prefix, sample.key_expr().as_str())
        && engine.mark_stale(id).is_ok()
    {
        tracing::info!(session = %id, "robot left: session stale");
    }
}

/// Declares the three subscribers; dropping what it returns undeclares them.
pub(super) async fn declare(
    session: &zenoh::Session,
    engine: &Arc<Engine>,
    twists: &Arc<Twists>,
    session_keys: &Arc<SessionKeys>,
    prefix: &str,
) -> zenoh::Result<Vec<Box<dyn Send + Sync>>> {
    let (eng, tw, ks, pre) = (
        engine.clone(),
        twists.clone(),
        session_keys.clone(),
        prefix.to_string(),
    );
    let compact_encoding = Encoding::from(compact::MEASUREMENT_ENCODING);
    let features = session
        .declare_subscriber(keys::any_session(prefix, "features"))
        .callback(move |sample| on_measurement(&eng, &tw, &ks, &pre, &compact_encoding, &sample))
        .await?;
    let (eng, tw, pre) = (engine.clone(), twists.clone(), prefix.to_string());
    let setpoints = session
        .declare_subscriber(keys::any_session(prefix, "setpoint"))
        .callback(move |sample| on_setpoint(&eng, &tw, &pre, &sample))
        .await?;
    let (eng, pre) = (engine.clone(), prefix.to_string());
    let robots = session
        .liveliness()
        .declare_subscriber(keys::any_robot(prefix))
        .callback(move |sample| on_robot(&eng, &pre, &sample))
        .await?;
    Ok(vec![
        Box::new(features),
        Box::new(setpoints),
        Box::new(robots),
    ])
}
