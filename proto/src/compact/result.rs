//! The compact step result (`servo.result.v1`): every field of a [`StepResult`], and the
//! robot's [`StepReply`] read from the same bytes without the diagnostics.
//!
//! Layout (`n` depths, `L` bytes of session id; integers and floats little-endian):
//!
//! | offset | size | field |
//! | --- | --- | --- |
//! | 0 | 8 | `seq`, u64 (zero without flag bit 0) |
//! | 8 | 1 | `status`: 0 tracking, 1 converged, 2 frozen, 3 holding, 4 singular, 5 too_few_points, 6 rejected, 7 stalled |
//! | 9 | 1 | bits 0-3 `estimator`: 0 updated, 1 tracking_only, 2 frozen, 3 not_run; bits 4-7 `frame`: 0 camera, 1 tool, 2 base |
//! | 10 | 1 | flags: bit 0 `seq` present, bit 1 `lyapunov_decreased` known, bit 2 its value, bit 3 `condition_number` present, bit 4 `saturated`, bit 5 `error` follows, bit 6 `depth_std` follows, bit 7 `shaped` |
//! | 11 | 1 | `L`, u8 |
//! | 12 | 2 | `n`, u16 |
//! | 14 | 2 | `visible_points`, u16 |
//! | 16 | 96 | f64s: `twist.linear` (3), `twist.angular` (3), `image_error.norm_px`, `image_error.rms_px` (both NaN when `image_error` is absent), `lyapunov` (NaN when absent), `condition_number` (zero when absent), `min_singular_value`, `slowdown` |
//! | 112 | 8 n | `depths` (m) as f64, NaN where unknown |
//! | 112 + 8 n | 8 n | with flag bit 6 only: `depth_std` (m) as f64, NaN where unknown |
//! | then | L | `session`, UTF-8 |
//! | then, with flag bit 5 | 2 + c + 4 + m | `error.code`: u16 length `c` and UTF-8; `error.message`: u32 length `m` and UTF-8 |
//!
//! Nothing may follow the last field.

use super::{CompactError, Reader, count};
use crate::messages::{
    ErrorCode, ErrorDetail, EstimatorStatus, ImageError, StepReply, StepResult, StepStatus, Twist,
    TwistFrame,
};

const FIXED: usize = 16 + 8 * 12;

const SEQ: u8 = 1;
const DECREASED_KNOWN: u8 = 2;
const DECREASED: u8 = 4;
const CONDITION: u8 = 8;
const SATURATED: u8 = 16;
const ERROR: u8 = 32;
const DEPTH_STD: u8 = 64;
const SHAPED: u8 = 128;

fn code_of<T: PartialEq>(all: &[T], value: &T) -> u8 {
    all.iter().position(|v| v == value).unwrap_or_default() as u8
}

fn value_of<T: Copy>(all: &[T], field: &'static str, code: u8) -> Result<T, CompactError> {
    all.get(code as usize)
        .copied()
        .ok_or(CompactError::Unknown { field, value: code })
}

/// The fields before the floats.
struct Header {
    seq: Option<u64>,
    status: StepStatus,
    estimator: EstimatorStatus,
    frame: TwistFrame,
    flags: u8,
    id_len: usize,
    depths: usize,
    visible_points: usize,
}

impl Header {
    /// How many f64s follow the twist and the diagnostics: the depths, and their
    /// standard deviations when flagged.
    fn per_point_floats(&self) -> usize {
        self.depths * if self.flags & DEPTH_STD != 0 { 2 } else { 1 }
    }
}

impl Header {
    fn read(r: &mut Reader) -> Result<Self, CompactError> {
        let seq = r.u64()?;
        let status = value_of(&StepStatus::ALL, "status", r.u8()?)?;
        let byte = r.u8()?;
        let estimator = value_of(&EstimatorStatus::ALL, "estimator", byte & 0x0f)?;
        let frame = value_of(&TwistFrame::ALL, "frame", byte >> 4)?;
        // Every bit of the flags has its meaning.
        let flags = r.u8()?;
        let header = Self {
            seq: (flags & SEQ != 0).then_some(seq),
            status,
            estimator,
            frame,
            flags,
            id_len: r.u8()? as usize,
            depths: r.u16()? as usize,
            visible_points: r.u16()? as usize,
        };
        // Everything up to the error at once, so that a short result is refused with what
        // its header says it needs, whichever reader reads it.
        r.ensure(FIXED - 16 + 8 * header.per_point_floats() + header.id_len)?;
        Ok(header)
    }
}

fn twist(r: &mut Reader) -> Result<Twist, CompactError> {
    Ok(Twist {
        linear: [r.f64()?, r.f64()?, r.f64()?],
        angular: [r.f64()?, r.f64()?, r.f64()?],
    })
}

fn error(r: &mut Reader, flags: u8) -> Result<Option<ErrorDetail>, CompactError> {
    if flags & ERROR == 0 {
        return Ok(None);
    }
    let code = r.u16()? as usize;
    let code = ErrorCode::parse(r.str(code, "error code")?);
    let message = r.u32()? as usize;
    let message = r.str(message, "error message")?.to_string();
    Ok(Some(ErrorDetail { code, message }))
}

fn bit(on: bool, flag: u8) -> u8 {
    if on { flag } else { 0 }
}

impl StepResult {
    /// This result in the compact encoding, appended to `out`.
    pub fn encode_compact(&self, out: &mut Vec<u8>) -> Result<(), CompactError> {
        if self.detections.is_some() {
            return Err(CompactError::NoCompactForm("detections"));
        }
        let id: u8 = count("session id bytes", self.session.len())?;
        let depths: u16 = count("depths", self.depths.len())?;
        let visible: u16 = count("visible points", self.visible_points)?;
        if let Some(std) = &self.depth_std
            && std.len() != self.depths.len()
        {
            return Err(CompactError::DepthCount {
                points: self.depths.len(),
                depths: std.len(),
            });
        }
        let error = match &self.error {
            Some(e) => Some((
                count::<u16>("error code bytes", e.code.as_str().len())?,
                count::<u32>("error message bytes", e.message.len())?,
                e,
            )),
            None => None,
        };
        let flags = bit(self.seq.is_some(), SEQ)
            | bit(self.lyapunov_decreased.is_some(), DECREASED_KNOWN)
            | bit(self.lyapunov_decreased == Some(true), DECREASED)
            | bit(self.condition_number.is_some(), CONDITION)
            | bit(self.saturated, SATURATED)
            | bit(error.is_some(), ERROR)
            | bit(self.depth_std.is_some(), DEPTH_STD)
            | bit(self.shaped, SHAPED);
        out.reserve(
            FIXED
                + 8 * self.depths.len() * if self.depth_std.is_some() { 2 } else { 1 }
                + self.session.len()
                + error.map_or(0, |(c, m, _)| 6 + c as usize + m as usize),
        );
        out.extend_from_slice(&self.seq.unwrap_or(0).to_le_bytes());
        out.extend_from_slice(&[
            code_of(&StepStatus::ALL, &self.status),
            code_of(&EstimatorStatus::ALL, &self.estimator)
                | code_of(&TwistFrame::ALL, &self.frame) << 4,
            flags,
            id,
        ]);
        out.extend_from_slice(&depths.to_le_bytes());
        out.extend_from_slice(&visible.to_le_bytes());
        let diagnostics = [
            self.image_error.map_or(f64::NAN, |e| e.norm_px),
            self.image_error.map_or(f64::NAN, |e| e.rms_px),
            self.lyapunov.unwrap_or(f64::NAN),
            self.condition_number.unwrap_or(0.0),
            self.min_singular_value,
            self.slowdown,
        ];
        for x in self
            .twist
            .linear
            .iter()
            .chain(&self.twist.angular)
            .chain(&diagnostics)
        {
            out.extend_from_slice(&x.to_le_bytes());
        }
        for depth in self.depths.iter().chain(self.depth_std.iter().flatten()) {
            out.extend_from_slice(&depth.unwrap_or(f64::NAN).to_le_bytes());
        }
        out.extend_from_slice(self.session.as_bytes());
        if let Some((code, message, e)) = error {
            out.extend_from_slice(&code.to_le_bytes());
            out.extend_from_slice(e.code.as_str().as_bytes());
            out.extend_from_slice(&message.to_le_bytes());
            out.extend_from_slice(e.message.as_bytes());
        }
        Ok(())
    }

    /// This result in the compact encoding.
    pub fn to_compact(&self) -> Result<Vec<u8>, CompactError> {
        let mut out = Vec::new();
        self.encode_compact(&mut out)?;
        Ok(out)
    }

    /// Reads a compact result: the same value, every float bit for bit, as was encoded.
    pub fn from_compact(bytes: &[u8]) -> Result<Self, CompactError> {
        let mut r = Reader::new(bytes);
        let h = Header::read(&mut r)?;
        let twist = twist(&mut r)?;
        let (norm_px, rms_px) = (r.f64()?, r.f64()?);
        let image_error = (!rms_px.is_nan()).then_some(ImageError { norm_px, rms_px });
        let lyapunov = Some(r.f64()?).filter(|v| !v.is_nan());
        let condition_number = r.f64()?;
        let (min_singular_value, slowdown) = (r.f64()?, r.f64()?);
        let mut per_point = || -> Result<Vec<Option<f64>>, CompactError> {
            (0..h.depths)
                .map(|_| r.f64().map(|d| (!d.is_nan()).then_some(d)))
                .collect()
        };
        let depths = per_point()?;
        let depth_std = if h.flags & DEPTH_STD != 0 {
            Some(per_point()?)
        } else {
            None
        };
        let session = r.str(h.id_len, "session id")?.to_string();
        let error = error(&mut r, h.flags)?;
        r.finish()?;
        Ok(Self {
            session,
            seq: h.seq,
            status: h.status,
            twist,
            frame: h.frame,
            image_error,
            lyapunov,
            lyapunov_decreased: (h.flags & DECREASED_KNOWN != 0)
                .then_some(h.flags & DECREASED != 0),
            condition_number: (h.flags & CONDITION != 0).then_some(condition_number),
            min_singular_value,
            slowdown,
            saturated: h.flags & SATURATED != 0,
            shaped: h.flags & SHAPED != 0,
            visible_points: h.visible_points,
            estimator: h.estimator,
            depths,
            depth_std,
            error,
            detections: None,
        })
    }
}

impl StepReply {
    /// Reads the reply part of a compact result, passing over the diagnostics; it refuses
    /// exactly the bytes [`StepResult::from_compact`] refuses.
    pub fn from_compact(bytes: &[u8]) -> Result<Self, CompactError> {
        let mut r = Reader::new(bytes);
        let h = Header::read(&mut r)?;
        let twist = twist(&mut r)?;
        r.take(8 * 6 + 8 * h.per_point_floats())?;
        r.str(h.id_len, "session id")?;
        let error = error(&mut r, h.flags)?;
        r.finish()?;
        Ok(Self {
            seq: h.seq,
            status: h.status,
            twist,
            frame: h.frame,
            error,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tracking() -> StepResult {
        StepResult {
            session: "robot-7.a_b".into(),
            seq: Some(u64::MAX),
            status: StepStatus::Tracking,
            twist: Twist {
                linear: [0.012_345_678_901_234_5, -0.0, 1e-300],
                angular: [-2.5e-3, 7.0e-12, f64::MIN_POSITIVE],
            },
            frame: TwistFrame::Camera,
            image_error: Some(ImageError {
                norm_px: 10.882_796_185_405_3,
                rms_px: 3.276_438_914_520_147,
            }),
            lyapunov: Some(118.434_343_434_343_43),
            lyapunov_decreased: Some(false),
            condition_number: Some(12.345_678_901_234_56),
            min_singular_value: 0.123_456_789_012_345_6,
            slowdown: 0.75,
            saturated: true,
            shaped: false,
            visible_points: 11,
            estimator: EstimatorStatus::TrackingOnly,
            depths: vec![Some(0.4), None, Some(1.0 / 3.0), Some(-0.0)],
            depth_std: None,
            error: None,
            detections: None,
        }
    }

    fn refused() -> StepResult {
        StepResult::rejected(
            "s1",
            None,
            ErrorDetail {
                code: ErrorCode::InvalidInput,
                message: "point 3: u is not finite — ünïcode kept".into(),
            },
        )
    }

    /// Every float as its bits, so that -0.0 and 0.0 differ and NaN equals itself.
    fn bits(r: &StepResult) -> Vec<u64> {
        let mut all: Vec<f64> = r.twist.linear.to_vec();
        all.extend(r.twist.angular);
        all.extend([
            r.image_error.map_or(f64::NAN, |e| e.norm_px),
            r.image_error.map_or(f64::NAN, |e| e.rms_px),
            r.lyapunov.unwrap_or(f64::NAN),
            r.condition_number.unwrap_or(f64::NAN),
            r.min_singular_value,
            r.slowdown,
        ]);
        all.extend(r.depths.iter().map(|d| d.unwrap_or(f64::INFINITY)));
        all.into_iter().map(f64::to_bits).collect()
    }

    #[test]
    fn a_result_comes_back_bit_for_bit_and_as_a_reply() {
        let mut variants = vec![tracking(), refused()];
        for (i, status) in StepStatus::ALL.iter().enumerate() {
            let mut r = tracking();
            r.status = *status;
            r.estimator = EstimatorStatus::ALL[i % EstimatorStatus::ALL.len()];
            r.lyapunov_decreased = [None, Some(true), Some(false)][i % 3];
            r.condition_number = (i % 2 == 0).then_some(1e6);
            r.saturated = i % 2 == 1;
            r.shaped = i % 3 == 1;
            r.seq = (i % 2 == 0).then_some(i as u64);
            r.depths.truncate(i % 5);
            r.frame = TwistFrame::ALL[i % TwistFrame::ALL.len()];
            variants.push(r);
        }
        for r in variants {
            let bytes = r.to_compact().unwrap();
            let back = StepResult::from_compact(&bytes).unwrap();
            assert_eq!(bits(&back), bits(&r));
            // Everything else is compared as values; the floats were compared as bits.
            assert_eq!(
                serde_json::to_value(&back).unwrap(),
                serde_json::to_value(&r).unwrap()
            );
            let reply = StepReply::from_compact(&bytes).unwrap();
            assert_eq!(
                (reply.seq, reply.status, reply.frame),
                (r.seq, r.status, r.frame)
            );
            assert_eq!(reply.error, r.error);
            assert_eq!(
                reply.twist.linear.map(f64::to_bits),
                r.twist.linear.map(f64::to_bits)
            );
            assert_eq!(
                reply.twist.angular.map(f64::to_bits),
                r.twist.angular.map(f64::to_bits)
            );
        }
        let t = tracking();
        assert_eq!(
            t.to_compact().unwrap().len(),
            112 + 8 * t.depths.len() + t.session.len()
        );
        // The codes docs/protocol.md gives: status, estimator, flags.
        assert_eq!(
            t.to_compact().unwrap()[8..11],
            [0, 1, SEQ | DECREASED_KNOWN | CONDITION | SATURATED]
        );
        assert_eq!(refused().to_compact().unwrap()[8..11], [6, 3, ERROR]);
        let base = StepResult {
            frame: TwistFrame::Base,
            ..t
        };
        assert_eq!(
            base.to_compact().unwrap()[9],
            1 | 2 << 4,
            "the frame's code above the estimator's"
        );
    }

    #[test]
    fn bytes_that_do_not_add_up_are_refused_by_both_readers() {
        let good = refused().to_compact().unwrap();
        let both = |bytes: &[u8]| {
            let full = StepResult::from_compact(bytes).err();
            let reply = StepReply::from_compact(bytes).err();
            assert_eq!(full, reply, "the readers disagree");
            full
        };
        assert_eq!(both(&good), None);
        for cut in [0, 11, 16, 111, 112, good.len() - 1] {
            assert!(
                matches!(both(&good[..cut]), Some(CompactError::Truncated { got, .. }) if got == cut),
                "cut at {cut}"
            );
        }
        let mut longer = good.clone();
        longer.extend([0, 0]);
        assert_eq!(both(&longer), Some(CompactError::Trailing(2)));
        let with = |at: usize, value: u8| {
            let mut bad = good.clone();
            bad[at] = value;
            both(&bad)
        };
        assert_eq!(
            with(8, 8),
            Some(CompactError::Unknown {
                field: "status",
                value: 8
            })
        );
        assert_eq!(
            with(9, 4),
            Some(CompactError::Unknown {
                field: "estimator",
                value: 4
            })
        );
        assert_eq!(
            with(9, 3 << 4),
            Some(CompactError::Unknown {
                field: "frame",
                value: 3
            })
        );
        // The error announced is not there, and an error that was not announced is.
        assert!(matches!(with(10, 0), Some(CompactError::Trailing(_))));
        let id_at = 112;
        assert_eq!(with(id_at, 0xff), Some(CompactError::Utf8("session id")));
        // JSON is not a compact result.
        assert!(both(&serde_json::to_vec(&tracking()).unwrap()).is_some());
    }

    #[test]
    fn what_cannot_be_encoded_is_refused() {
        let mut long_id = tracking();
        long_id.session = "x".repeat(256);
        assert_eq!(
            long_id.to_compact(),
            Err(CompactError::TooMany {
                what: "session id bytes",
                max: 255,
                got: 256
            })
        );
        let mut many = tracking();
        many.depths = vec![None; 65_536];
        assert!(matches!(
            many.to_compact(),
            Err(CompactError::TooMany { what: "depths", .. })
        ));
    }
}
