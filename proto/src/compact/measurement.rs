//! The compact measurement (`servo.measurement.v1`).
//!
//! Layout (`n` points, all integers and floats little-endian):
//!
//! | offset | size | field |
//! | --- | --- | --- |
//! | 0 | 8 | `seq`, u64 |
//! | 8 | 2 | `n`, u16 |
//! | 10 | 1 | flags: bit 0 set when depths follow; bit 1 set to have results in the compact form ([`Reply::Compact`]); bit 2 set when the measured velocity follows; bit 3 set when the stamp follows; bit 4 set when the tool pose follows; other bits zero |
//! | 11 | 1 | zero |
//! | 12 | 16 n | each point's `u`, `v` as f64; both NaN for a point out of view |
//! | 12 + 16 n | 8 n | with flag bit 0 only: each point's depth (m) as f64, NaN where unknown |
//! | then | 48 | with flag bit 2 only: the measured velocity, `linear` then `angular`, six f64 |
//! | then | 8 | with flag bit 3 only: `stamp_ns`, i64 |
//! | then | 56 | with flag bit 4 only: `tool_pose`, `position` (3) then `orientation` `[x, y, z, w]` (4), seven f64 |
//!
//! The length must be exactly what the header says.

use super::{CompactError, Reply, count};
use crate::messages::{Measurement, Pose, Twist};

const HEADER: usize = 12;
const DEPTHS: u8 = 1;
const REPLY_COMPACT: u8 = 2;
const VELOCITY: u8 = 4;
const STAMP: u8 = 8;
const TOOL_POSE: u8 = 16;

/// The `seq` in a compact measurement's header, if it has one (to say which sample a
/// refusal refuses).
pub fn seq_of(bytes: &[u8]) -> Option<u64> {
    Some(u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?))
}

fn eight_at(bytes: &[u8], at: usize) -> [u8; 8] {
    let mut b = [0; 8];
    b.copy_from_slice(&bytes[at..at + 8]);
    b
}

fn f64_at(bytes: &[u8], at: usize) -> f64 {
    f64::from_le_bytes(eight_at(bytes, at))
}

impl Measurement {
    /// This measurement in the compact encoding, appended to `out`, asking for its result
    /// as `reply` says.
    pub fn encode_compact(&self, reply: Reply, out: &mut Vec<u8>) -> Result<(), CompactError> {
        let n = self.points.len();
        let points: u16 = count("points", n)?;
        if self.depth_priors.is_some() {
            return Err(CompactError::NoCompactForm("depth priors"));
        }
        if let Some(depths) = &self.depths
            && depths.len() != n
        {
            return Err(CompactError::DepthCount {
                points: n,
                depths: depths.len(),
            });
        }
        let flags = if self.depths.is_some() { DEPTHS } else { 0 }
            | if reply == Reply::Compact {
                REPLY_COMPACT
            } else {
                0
            }
            | if self.velocity.is_some() { VELOCITY } else { 0 }
            | if self.stamp_ns.is_some() { STAMP } else { 0 }
            | if self.tool_pose.is_some() {
                TOOL_POSE
            } else {
                0
            };
        out.reserve(
            HEADER
                + 16 * n
                + if self.depths.is_some() { 8 * n } else { 0 }
                + if self.velocity.is_some() { 48 } else { 0 }
                + if self.stamp_ns.is_some() { 8 } else { 0 }
                + if self.tool_pose.is_some() { 56 } else { 0 },
        );
        out.extend_from_slice(&self.seq.to_le_bytes());
        out.extend_from_slice(&points.to_le_bytes());
        out.extend_from_slice(&[flags, 0]);
        for point in &self.points {
            let [u, v] = point.unwrap_or([f64::NAN; 2]);
            out.extend_from_slice(&u.to_le_bytes());
            out.extend_from_slice(&v.to_le_bytes());
        }
        for depth in self.depths.iter().flatten() {
            out.extend_from_slice(&depth.unwrap_or(f64::NAN).to_le_bytes());
        }
        for x in self
            .velocity
            .iter()
            .flat_map(|v| v.linear.iter().chain(&v.angular))
        {
            out.extend_from_slice(&x.to_le_bytes());
        }
        if let Some(stamp) = self.stamp_ns {
            out.extend_from_slice(&stamp.to_le_bytes());
        }
        for x in self
            .tool_pose
            .iter()
            .flat_map(|p| p.position.iter().chain(&p.orientation))
        {
            out.extend_from_slice(&x.to_le_bytes());
        }
        Ok(())
    }

    /// This measurement in the compact encoding.
    pub fn to_compact(&self, reply: Reply) -> Result<Vec<u8>, CompactError> {
        let mut out = Vec::new();
        self.encode_compact(reply, &mut out)?;
        Ok(out)
    }

    /// Reads a compact measurement. A point with both coordinates NaN is out of view (as
    /// `null` in JSON); any other value, NaN or infinite among them, is kept for the
    /// service's checks to refuse, as the same numbers in JSON would be. Also returns how
    /// the sender wants the result.
    pub fn from_compact(bytes: &[u8]) -> Result<(Self, Reply), CompactError> {
        if bytes.len() < HEADER {
            return Err(CompactError::TooShort(bytes.len()));
        }
        let seq = seq_of(bytes).ok_or(CompactError::TooShort(bytes.len()))?;
        let n = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        let (flags, zero) = (bytes[10], bytes[11]);
        if flags & !(DEPTHS | REPLY_COMPACT | VELOCITY | STAMP | TOOL_POSE) != 0 || zero != 0 {
            return Err(CompactError::Flags(flags | zero));
        }
        let with_depths = flags & DEPTHS != 0;
        let with_velocity = flags & VELOCITY != 0;
        let with_stamp = flags & STAMP != 0;
        let with_tool_pose = flags & TOOL_POSE != 0;
        let velocity_at = HEADER + 16 * n + if with_depths { 8 * n } else { 0 };
        let stamp_at = velocity_at + if with_velocity { 48 } else { 0 };
        let pose_at = stamp_at + if with_stamp { 8 } else { 0 };
        let expected = pose_at + if with_tool_pose { 56 } else { 0 };
        if bytes.len() != expected {
            return Err(CompactError::Length {
                points: n,
                expected,
                got: bytes.len(),
            });
        }
        let points = (0..n)
            .map(|i| {
                let at = HEADER + 16 * i;
                let (u, v) = (f64_at(bytes, at), f64_at(bytes, at + 8));
                (!(u.is_nan() && v.is_nan())).then_some([u, v])
            })
            .collect();
        let depths = with_depths.then(|| {
            (0..n)
                .map(|i| {
                    let d = f64_at(bytes, HEADER + 16 * n + 8 * i);
                    (!d.is_nan()).then_some(d)
                })
                .collect()
        });
        // Kept as sent, a NaN among them, for the service's checks to refuse.
        let velocity = with_velocity.then(|| {
            let x = |k: usize| f64_at(bytes, velocity_at + 8 * k);
            Twist {
                linear: [x(0), x(1), x(2)],
                angular: [x(3), x(4), x(5)],
            }
        });
        let stamp_ns = with_stamp.then(|| i64::from_le_bytes(eight_at(bytes, stamp_at)));
        let tool_pose = with_tool_pose.then(|| {
            let x = |k: usize| f64_at(bytes, pose_at + 8 * k);
            Pose {
                position: [x(0), x(1), x(2)],
                orientation: [x(3), x(4), x(5), x(6)],
            }
        });
        let reply = if flags & REPLY_COMPACT != 0 {
            Reply::Compact
        } else {
            Reply::Json
        };
        Ok((
            Self {
                seq,
                points,
                depths,
                velocity,
                stamp_ns,
                depth_priors: None,
                tool_pose,
            },
            reply,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bits(m: &Measurement) -> Vec<Option<[u64; 2]>> {
        m.points
            .iter()
            .map(|p| p.map(|[u, v]| [u.to_bits(), v.to_bits()]))
            .collect()
    }

    #[test]
    fn a_measurement_comes_back_bit_for_bit() {
        let m = Measurement {
            seq: u64::MAX - 3,
            points: vec![
                Some([455.384_615_384_615_4, -0.0]),
                None,
                Some([1e-300, 640.0]),
                Some([f64::NAN, 12.0]),
            ],
            depths: Some(vec![Some(0.4), None, Some(1.0 / 3.0), Some(-0.0)]),
            velocity: None,
            stamp_ns: None,
            depth_priors: None,
            tool_pose: None,
        };
        let bytes = m.to_compact(Reply::Compact).unwrap();
        assert_eq!(bytes.len(), 12 + 16 * 4 + 8 * 4);
        let (back, reply) = Measurement::from_compact(&bytes).unwrap();
        assert_eq!(reply, Reply::Compact);
        assert_eq!(back.seq, m.seq);
        assert_eq!(bits(&back), bits(&m));
        let depth_bits = |m: &Measurement| {
            m.depths
                .as_ref()
                .map(|d| d.iter().map(|d| d.map(f64::to_bits)).collect::<Vec<_>>())
        };
        assert_eq!(depth_bits(&back), depth_bits(&m));
        assert_eq!(seq_of(&bytes), Some(m.seq));

        let plain = Measurement {
            seq: 7,
            points: vec![Some([1.5, 2.5]); 12],
            depths: None,
            velocity: None,
            stamp_ns: None,
            depth_priors: None,
            tool_pose: None,
        };
        let bytes = plain.to_compact(Reply::Json).unwrap();
        assert_eq!(bytes.len(), 12 + 16 * 12);
        assert_eq!(
            Measurement::from_compact(&bytes).unwrap(),
            (plain.clone(), Reply::Json)
        );

        // The tool's pose goes last, after the velocity and the stamp.
        let posed = Measurement {
            velocity: Some(Twist {
                linear: [0.1, 0.2, 0.3],
                angular: [-0.1, -0.2, -0.3],
            }),
            stamp_ns: Some(-5),
            tool_pose: Some(Pose {
                position: [0.5, -0.25, 1.0],
                orientation: [0.0, 0.6, 0.0, 0.8],
            }),
            ..plain
        };
        let bytes = posed.to_compact(Reply::Compact).unwrap();
        assert_eq!(bytes.len(), 12 + 16 * 12 + 48 + 8 + 56);
        assert_eq!(bytes[10], REPLY_COMPACT | VELOCITY | STAMP | TOOL_POSE);
        assert_eq!(f64_at(&bytes, bytes.len() - 8), 0.8, "w last");
        assert_eq!(
            Measurement::from_compact(&bytes).unwrap(),
            (posed.clone(), Reply::Compact)
        );
        assert!(matches!(
            Measurement::from_compact(&bytes[..bytes.len() - 8]),
            Err(CompactError::Length { .. })
        ));
    }

    #[test]
    fn bytes_that_do_not_add_up_are_refused_with_the_reason() {
        let m = Measurement {
            seq: 9,
            points: vec![Some([1.0, 2.0]); 3],
            depths: None,
            velocity: None,
            stamp_ns: None,
            depth_priors: None,
            tool_pose: None,
        };
        let good = m.to_compact(Reply::Json).unwrap();
        assert_eq!(
            Measurement::from_compact(&good[..11]),
            Err(CompactError::TooShort(11))
        );
        assert_eq!(
            Measurement::from_compact(&good[..good.len() - 1]),
            Err(CompactError::Length {
                points: 3,
                expected: 60,
                got: 59
            })
        );
        let mut longer = good.clone();
        longer.push(0);
        assert!(matches!(
            Measurement::from_compact(&longer),
            Err(CompactError::Length { got: 61, .. })
        ));
        // Depths announced but not there.
        let mut flagged = good.clone();
        flagged[10] = 1;
        assert!(matches!(
            Measurement::from_compact(&flagged),
            Err(CompactError::Length { expected: 84, .. })
        ));
        for (at, value) in [(10, 32u8), (10, 0x80), (11, 1u8)] {
            let mut bad = good.clone();
            bad[at] = value;
            assert_eq!(
                Measurement::from_compact(&bad),
                Err(CompactError::Flags(value))
            );
        }
        // JSON is not a compact measurement.
        assert!(Measurement::from_compact(br#"{"seq": 1, "points": []}"#).is_err());
        assert_eq!(seq_of(b"short"), None);
    }

    #[test]
    fn what_cannot_be_encoded_is_refused() {
        let many = Measurement {
            seq: 0,
            points: vec![None; 65_536],
            depths: None,
            velocity: None,
            stamp_ns: None,
            depth_priors: None,
            tool_pose: None,
        };
        assert_eq!(
            many.to_compact(Reply::Json),
            Err(CompactError::TooMany {
                what: "points",
                max: 65_535,
                got: 65_536
            })
        );
        let uneven = Measurement {
            seq: 0,
            points: vec![None; 2],
            depths: Some(vec![None]),
            velocity: None,
            stamp_ns: None,
            depth_priors: None,
            tool_pose: None,
        };
        assert_eq!(
            uneven.to_compact(Reply::Json),
            Err(CompactError::DepthCount {
                points: 2,
                depths: 1
            })
        );
    }
}
