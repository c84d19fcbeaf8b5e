//! A recording run again through a law, in process (`servo replay`): the recorded
//! measurements, interruptions, set-points and resets, in their order, through the same
//! steps a session takes ([`proto_conversion::step`]). With the recorded configuration the replayed
//! twists are the recorded ones, bit for bit; with another law or other gains they are what
//! that law would have answered to the same images.
//!
//! Pure: no I/O, no clock. Reading the file is `servo_record`'s.

use proto::frame::FrameHeader;
use proto::{Measurement, SessionConfig, StepResult};
use servo_record::{Entry, Recording};

use crate::error::{ConfigError, LawError};
use crate::proto_conversion;

/// One measurement of the recording, as recorded and as replayed.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayedStep {
    /// When the service received it, ns since the Unix epoch.
    pub log_time: u64,
    pub seq: u64,
    /// The result the robot got, when the recording holds it.
    pub recorded: Option<StepResult>,
    pub replayed: StepResult,
    /// The depths the measurement carried or the simulator knew (m).
    pub true_depths: Option<Vec<Option<f64>>>,
}

impl ReplayedStep {
    /// The replayed twist is the recorded one, to the bit.
    pub fn same_twist(&self) -> bool {
        let bits = |r: &StepResult| {
            let t = r.twist;
            t.linear.into_iter().chain(t.angular).map(f64::to_bits)
        };
        self.recorded
            .as_ref()
            .is_some_and(|r| bits(r).eq(bits(&self.replayed)))
    }
}

/// A whole replay.
#[derive(Debug, Clone, PartialEq)]
pub struct Replay {
    /// The configuration replayed with.
    pub config: SessionConfig,
    pub steps: Vec<ReplayedStep>,
    /// Steps the session had made before the recording began: the law's state then was
    /// more than its estimates, so the first replayed steps may differ from the recorded.
    pub joined_after: u64,
    /// Events the recording lost (its writer fell behind).
    pub dropped: u64,
}

/// Finds a recorded frame's points again: from the frame's header (its `seq`, stamp,
/// velocity and depths those of the measurement that was made of it) and bytes, the
/// measurement to step instead of the recorded one, or why there is none.
pub type Redetect<'a> = dyn FnMut(&FrameHeader, &[u8]) -> Result<Measurement, String> + 'a;

/// Runs `recording` through the law of `config` (the recorded one, or one with overrides).
pub fn replay(recording: &Recording, config: &SessionConfig) -> Result<Replay, LawError> {
    replay_with(recording, config, None)
}

/// [`replay`], each measurement that was made of a recorded frame made again by
/// `redetect` (a detector, perhaps configured otherwise); a frame it cannot read is a
/// refused step, as it was for the service.
pub fn replay_with(
    recording: &Recording,
    config: &SessionConfig,
    mut redetect: Option<&mut Redetect<'_>>,
) -> Result<Replay, LawError> {
    let (law, mut state) = proto_conversion::law_and_state(config)?;
    if let Some(points) = &config.setpoint {
        law.set_desired(&mut state, points)?;
    }
    let id = config.id.clone().unwrap_or_default();
    let mut steps: Vec<ReplayedStep> = Vec::new();
    let (mut interrupted, mut joined_after, mut dropped) = (false, 0, 0);
    let mut frame: Option<&(FrameHeader, Vec<u8>)> = None;
    for logged in &recording.entries {
        match &logged.entry {
            Entry::Frame(f) => frame = Some(&**f),
            Entry::Estimates {
                inverse_depths,
                steps: before,
            } => {
                if let Some(e) = state.estimator_mut() {
                    e.restore(inverse_depths)?;
                }
                joined_after = *before;
            }
            Entry::Interruption(_) => interrupted = true,
            Entry::Measurement(m) => {
                let made = match (frame.take(), redetect.as_mut()) {
                    (Some((header, image)), Some(redetect)) => {
                        let header = FrameHeader {
                            seq: m.seq,
                            stamp_ns: m.stamp_ns,
                            velocity: m.velocity,
                            depths: m.depths.clone(),
                            ..header.clone()
                        };
                        Some(redetect(&header, image))
                    }
                    _ => None,
                };
                let stepped = match &made {
                    None => proto_conversion::step(&law, &mut state, m, interrupted)
                        .map_err(|e| e.detail()),
                    Some(Ok(again)) => proto_conversion::step(&law, &mut state, again, interrupted)
                        .map_err(|e| e.detail()),
                    Some(Err(why)) => Err(proto::ErrorDetail::new(
                        proto::ErrorCode::BadImage,
                        why.clone(),
                    )),
                };
                let replayed = match stepped {
                    Ok((out, sent)) => proto_conversion::result_of(&id, &out, &sent, &state),
                    Err(detail) => StepResult::rejected(id.clone(), Some(m.seq), detail),
                };
                interrupted = false;
                steps.push(ReplayedStep {
                    log_time: logged.log_time,
                    seq: m.seq,
                    recorded: None,
                    replayed,
                    true_depths: m.depths.clone(),
                });
            }
            Entry::Result(r) => {
                if let Some(last) = steps.last_mut()
                    && last.recorded.is_none()
                {
                    last.recorded = Some(r.clone());
                }
            }
            Entry::Truth(t) => {
                if let Some(last) = steps.last_mut().filter(|s| s.seq == t.seq) {
                    last.true_depths = Some(t.depths.clone());
                }
            }
            Entry::Setpoint(points) => law.set_desired(&mut state, points)?,
            Entry::Reset => state.reset(),
            Entry::Dropped(n) => dropped += n,
            Entry::Twist(_) | Entry::Other(_) => {}
        }
    }
    Ok(Replay {
        config: config.clone(),
        steps,
        joined_after,
        dropped,
    })
}

/// The recorded configuration with another law (`kind`, with that law's defaults) and
/// fields set (`key=value`, a dotted path into the configuration's JSON; the value is JSON,
/// or else a string): `--law observer --set sigma=0.2 --set law.gamma=0.5`.
pub fn with_overrides(
    config: &SessionConfig,
    law: Option<&str>,
    sets: &[String],
) -> Result<SessionConfig, LawError> {
    let invalid = |message: String| LawError::Config(ConfigError::Override(message));
    let mut value = serde_json::to_value(config).map_err(|e| invalid(e.to_string()))?;
    if let Some(kind) = law {
        // Checked with the rest below, after `--set law.x=...` may have given what it needs.
        value["law"] = serde_json::json!({ "kind": kind });
    }
    for set in sets {
        let (path, raw) = set
            .split_once('=')
            .ok_or_else(|| invalid(format!("--set {set}: expected key=value")))?;
        let new: serde_json::Value = serde_json::from_str(raw).unwrap_or_else(|_| raw.into());
        let mut at = &mut value;
        for key in path.split('.') {
            at = at
                .as_object_mut()
                .ok_or_else(|| invalid(format!("--set {set}: {path} is not a field")))?
                .entry(key)
                .or_insert(serde_json::Value::Null);
        }
        *at = new;
    }
    let config: SessionConfig =
        serde_json::from_value(value).map_err(|e| invalid(format!("the overrides: {e}")))?;
    proto_conversion::law_and_state(&config)?;
    Ok(config)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> SessionConfig {
        serde_json::from_str(
            r#"{"id": "a", "camera": {"fx": 800, "fy": 800, "cx": 320, "cy": 240}, "points": 4,
                "law": {"kind": "adaptive"}}"#,
        )
        .unwrap()
    }

    #[test]
    fn overrides_change_what_they_name_and_nothing_else() {
        let base = config();
        let c = with_overrides(&base, Some("observer"), &["sigma=0.2".into()]).unwrap();
        assert_eq!(c.law.kind(), "observer");
        assert_eq!(c.sigma, 0.2);
        assert_eq!(c.camera, base.camera);
        let c = with_overrides(&base, None, &["limits.max_linear=0.05".into()]).unwrap();
        assert_eq!(c.limits.max_linear, 0.05);
        assert_eq!(c.law, base.law);
        for bad in ["sigma", "sigma=7", "nonsense=1", "camera.fx.deep=1"] {
            assert!(
                with_overrides(&base, None, &[bad.into()]).is_err(),
                "{bad} is refused"
            );
        }
        assert!(with_overrides(&base, Some("telepathy"), &[]).is_err());
    }
}
