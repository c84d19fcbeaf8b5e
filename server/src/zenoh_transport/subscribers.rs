//! What the zenoh door hears: measurements on `<prefix>/sessions/*/features`, set-points on
//! `<prefix>/sessions/*/setpoint`, and robots' liveliness tokens on `<prefix>/robots/*`.
//!
//! A measurement is JSON or, when the sample's encoding says so, the compact binary form
//! (`proto::compact`), and is stepped in the subscriber callback itself: a step is
//! microseconds, and a hop through a task would cost more than the work. Its result goes out
//! at once, in the encoding the robot asked for. A measurement that cannot be read or is
//! refused gets a `rejected` result with a zero twist on the twist key: a robot never waits
//! on silence. A measurement for a session another service serves is left to it, without a
//! word ([`super::speaks_for`]).

use std::sync::Arc;

use proto::compact::{self, Reply};
use proto::ros2::Time;
use proto::{StepResult, keys};
use zenoh::bytes::Encoding;
use zenoh::sample::{Sample, SampleKind};

use super::publisher::Twists;
use crate::engine::Engine;
use crate::error::ServiceError;
use crate::payload;

/// The `seq` of a payload that is JSON but not a valid measurement, so the refusal can say
/// which sample it refuses.
fn seq_of(bytes: &[u8]) -> Option<u64> {
    serde_json::from_slice::<serde_json::Value>(bytes)
        .ok()?
        .get("seq")?
        .as_u64()
}

/// Steps the measurement in `sample` and publishes its result.
pub(super) fn on_measurement(
    engine: &Engine,
    twists: &Twists,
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
            twists.hear(id);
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
            .map_err(|e| (seq_of(&bytes), e))
    };
    match measurement {
        Ok((m, reply)) => {
            let stamp = m.stamp_ns.map(Time::from_nanos);
            let outcome = match &session {
                Some(session) => engine.step_on(session, &m),
                None => {
                    engine.metrics.count_error();
                    Err(ServiceError::UnknownSession(id.to_string()))
                }
            };
            match outcome {
                Ok(result) => twists.send_stamped(id, &result, reply, true, stamp),
                Err(e) => {
                    let refusal = StepResult::rejected(id, Some(m.seq), e.detail());
                    twists.send_stamped(id, &refusal, reply, false, stamp)
                }
            }
        }
        Err((seq, e)) => {
            engine.metrics.count_error();
            let refusal = StepResult::rejected(id, seq, e.detail());
            twists.send(id, &refusal, Reply::Json, false);
        }
    }
}

/// Sets the set-point in `sample`; a refusal goes out on the twist key, as for a measurement.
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
        twists.send(
            id,
            &StepResult::rejected(id, None, e.detail()),
            Reply::Json,
            false,
        );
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
    prefix: &str,
) -> zenoh::Result<Vec<Box<dyn Send + Sync>>> {
    let (eng, tw, pre) = (engine.clone(), twists.clone(), prefix.to_string());
    let compact_encoding = Encoding::from(compact::MEASUREMENT_ENCODING);
    let features = session
        .declare_subscriber(keys::any_session(prefix, "features"))
        .callback(move |sample| on_measurement(&eng, &tw, &pre, &compact_encoding, &sample))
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
