//! A camera frame on the zenoh key `<prefix>/sessions/<id>/image`: a header of 28 bytes or
//! more, then the image's bytes. All numbers little-endian.
//!
//! | offset | bytes | field |
//! | --- | --- | --- |
//! | 0 | 4 | `SVFR` |
//! | 4 | 1 | version, 1 |
//! | 5 | 1 | encoding: 0 `mono8`, 1 `rgb8`, 2 `bgr8`, 3 `jpeg`, 4 `png` |
//! | 6 | 2 | flags: bit 0 `stamp_ns` follows, bit 1 `velocity` follows, bit 2 `depths` follow, bit 3 `tool_pose` follows; the others 0 |
//! | 8 | 8 | `seq`, u64: as a measurement's |
//! | 16 | 4 | width, u32, px (raw pixels; 0 for JPEG and PNG, whose files say it) |
//! | 20 | 4 | height, u32, px (likewise) |
//! | 24 | 4 | stride, u32: bytes a row of raw pixels takes (0: no padding) |
//! | 28 | 8 | with flag bit 0: `stamp_ns`, i64 |
//! | then | 48 | with flag bit 1: `velocity`, six f64 (`linear` then `angular`) |
//! | then | 2 + 8 n | with flag bit 2: `depths`: u16 `n`, then `n` f64, m (NaN: unknown), one per point of the session, for the known-depth law |
//! | then | 56 | with flag bit 3: `tool_pose`, seven f64 (`position`, then `orientation` `[x, y, z, w]`) |
//! | then | the rest | the pixels, row after row (raw), or the JPEG or PNG file |
//!
//! Over HTTP a frame is the body of `POST /v1/sessions/{id}/images`, its header the query
//! ([`ImageQuery`]) and the body's `Content-Type`.

use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use crate::{Pose, Twist};

const MAGIC: &[u8; 4] = b"SVFR";
const VERSION: u8 = 1;
const STAMP: u16 = 1;
const VELOCITY: u16 = 2;
const DEPTHS: u16 = 4;
const TOOL_POSE: u16 = 8;
/// The header's fixed part.
pub const HEADER_BYTES: usize = 28;

/// How a frame's bytes are encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ImageEncoding {
    /// One byte a pixel, grey.
    Mono8,
    /// Three bytes a pixel: red, green, blue.
    Rgb8,
    /// Three bytes a pixel: blue, green, red.
    Bgr8,
    /// A JPEG file.
    Jpeg,
    /// A PNG file.
    Png,
}

impl ImageEncoding {
    const ALL: [ImageEncoding; 5] = [
        ImageEncoding::Mono8,
        ImageEncoding::Rgb8,
        ImageEncoding::Bgr8,
        ImageEncoding::Jpeg,
        ImageEncoding::Png,
    ];

    /// Its name, as ROS's `sensor_msgs/Image` (and this wire) spell it.
    pub fn name(self) -> &'static str {
        match self {
            ImageEncoding::Mono8 => "mono8",
            ImageEncoding::Rgb8 => "rgb8",
            ImageEncoding::Bgr8 => "bgr8",
            ImageEncoding::Jpeg => "jpeg",
            ImageEncoding::Png => "png",
        }
    }

    /// The encoding named `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|e| e.name() == name)
    }

    /// Whether the bytes are raw pixels (the header must give the image's size).
    pub fn is_raw(self) -> bool {
        matches!(
            self,
            ImageEncoding::Mono8 | ImageEncoding::Rgb8 | ImageEncoding::Bgr8
        )
    }
}

/// What a frame's header says.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameHeader {
    /// The measurement's `seq`.
    pub seq: u64,
    /// How the image's bytes are encoded.
    pub encoding: ImageEncoding,
    /// Raw pixels' width, px; 0 for JPEG and PNG.
    pub width: u32,
    /// Raw pixels' height, px; 0 for JPEG and PNG.
    pub height: u32,
    /// Bytes a row of raw pixels takes; 0 for rows without padding.
    pub stride: u32,
    /// When the image was taken, ns by the robot's clock.
    pub stamp_ns: Option<i64>,
    /// The twist the robot measured over the period that ended with this frame, in the
    /// session's `velocity_frame`.
    pub velocity: Option<Twist>,
    /// Each point's depth, m (`None` where unknown), for the known-depth law: what a depth
    /// camera beside the image would say.
    pub depths: Option<Vec<Option<f64>>>,
    /// The tool's pose in the base frame when the frame was taken, for a session that
    /// speaks in the base frame.
    pub tool_pose: Option<Pose>,
}

/// A frame's header that cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// Fewer bytes than the header (the count).
    #[error("a frame's header is at least {HEADER_BYTES} bytes; got {0}")]
    TooShort(usize),
    /// Not a frame's first four bytes.
    #[error("not a frame: it starts {0:02x?}, not \"SVFR\"")]
    Magic([u8; 4]),
    /// A version this one does not read.
    #[error("frame version {0}; this service reads version {VERSION}")]
    Version(u8),
    /// An encoding number this version does not know.
    #[error("unknown image encoding {0}: 0 mono8, 1 rgb8, 2 bgr8, 3 jpeg, 4 png")]
    Encoding(u8),
    /// Flag bits this version does not know.
    #[error("unknown flags {0:#06x} in a frame's header")]
    Flags(u16),
    /// Raw pixels without a width or a height.
    #[error("a frame of raw pixels needs its width and height")]
    NoSize,
    /// A measured velocity that is not a twist of finite numbers.
    #[error("the velocity in a frame's header is not finite")]
    Velocity,
    /// A tool pose with a number that is not finite.
    #[error("the tool pose in a frame's header is not finite")]
    ToolPose,
}

impl FrameHeader {
    /// The header of a JPEG or PNG file (which says its own size) as frame `seq`, with no
    /// stamp, velocity or depths.
    pub fn file(seq: u64, encoding: ImageEncoding) -> Self {
        Self::raw(seq, encoding, 0, 0)
    }

    /// The header of `width` x `height` raw pixels, rows unpadded, as frame `seq`, with no
    /// stamp, velocity or depths.
    pub fn raw(seq: u64, encoding: ImageEncoding, width: u32, height: u32) -> Self {
        Self {
            seq,
            encoding,
            width,
            height,
            stride: 0,
            stamp_ns: None,
            velocity: None,
            depths: None,
            tool_pose: None,
        }
    }

    /// The frame as zenoh carries it: this header, then `image`.
    pub fn encode(&self, image: &[u8]) -> Vec<u8> {
        let mut out = Vec::with_capacity(HEADER_BYTES + 112 + image.len());
        out.extend_from_slice(MAGIC);
        out.push(VERSION);
        let encoding = ImageEncoding::ALL
            .iter()
            .position(|e| *e == self.encoding)
            .unwrap_or(0) as u8;
        out.push(encoding);
        let flags = if self.stamp_ns.is_some() { STAMP } else { 0 }
            | if self.velocity.is_some() { VELOCITY } else { 0 }
            | if self.depths.is_some() { DEPTHS } else { 0 }
            | if self.tool_pose.is_some() {
                TOOL_POSE
            } else {
                0
            };
        out.extend_from_slice(&flags.to_le_bytes());
        out.extend_from_slice(&self.seq.to_le_bytes());
        out.extend_from_slice(&self.width.to_le_bytes());
        out.extend_from_slice(&self.height.to_le_bytes());
        out.extend_from_slice(&self.stride.to_le_bytes());
        if let Some(stamp) = self.stamp_ns {
            out.extend_from_slice(&stamp.to_le_bytes());
        }
        if let Some(v) = self.velocity {
            for c in v.linear.iter().chain(&v.angular) {
                out.extend_from_slice(&c.to_le_bytes());
            }
        }
        if let Some(depths) = &self.depths {
            let n = depths.len().min(usize::from(u16::MAX));
            out.extend_from_slice(&(n as u16).to_le_bytes());
            for z in &depths[..n] {
                out.extend_from_slice(&z.unwrap_or(f64::NAN).to_le_bytes());
            }
        }
        if let Some(p) = self.tool_pose {
            for c in p.position.iter().chain(&p.orientation) {
                out.extend_from_slice(&c.to_le_bytes());
            }
        }
        out.extend_from_slice(image);
        out
    }

    /// The header of `payload`, and the image's bytes after it.
    pub fn decode(payload: &[u8]) -> Result<(Self, &[u8]), FrameError> {
        if payload.len() < HEADER_BYTES {
            return Err(FrameError::TooShort(payload.len()));
        }
        let u32_at = |i: usize| {
            u32::from_le_bytes([payload[i], payload[i + 1], payload[i + 2], payload[i + 3]])
        };
        let u64_at = |i: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&payload[i..i + 8]);
            u64::from_le_bytes(b)
        };
        if &payload[..4] != MAGIC {
            return Err(FrameError::Magic([
                payload[0], payload[1], payload[2], payload[3],
            ]));
        }
        if payload[4] != VERSION {
            return Err(FrameError::Version(payload[4]));
        }
        let encoding = *ImageEncoding::ALL
            .get(usize::from(payload[5]))
            .ok_or(FrameError::Encoding(payload[5]))?;
        let flags = u16::from_le_bytes([payload[6], payload[7]]);
        if flags & !(STAMP | VELOCITY | DEPTHS | TOOL_POSE) != 0 {
            return Err(FrameError::Flags(flags));
        }
        let mut at = HEADER_BYTES;
        let need = at
            + if flags & STAMP != 0 { 8 } else { 0 }
            + if flags & VELOCITY != 0 { 48 } else { 0 };
        if payload.len() < need {
            return Err(FrameError::TooShort(payload.len()));
        }
        let stamp_ns = (flags & STAMP != 0).then(|| {
            let v = u64_at(at) as i64;
            at += 8;
            v
        });
        let velocity = if flags & VELOCITY != 0 {
            let c: Vec<f64> = (0..6).map(|k| f64::from_bits(u64_at(at + 8 * k))).collect();
            at += 48;
            if !c.iter().all(|v| v.is_finite()) {
                return Err(FrameError::Velocity);
            }
            Some(Twist {
                linear: [c[0], c[1], c[2]],
                angular: [c[3], c[4], c[5]],
            })
        } else {
            None
        };
        let depths = if flags & DEPTHS != 0 {
            if payload.len() < at + 2 {
                return Err(FrameError::TooShort(payload.len()));
            }
            let n = usize::from(u16::from_le_bytes([payload[at], payload[at + 1]]));
            at += 2;
            if payload.len() < at + 8 * n {
                return Err(FrameError::TooShort(payload.len()));
            }
            let depths = (0..n)
                .map(|k| Some(f64::from_bits(u64_at(at + 8 * k))).filter(|z| !z.is_nan()))
                .collect();
            at += 8 * n;
            Some(depths)
        } else {
            None
        };
        // Finite, as the velocity; whether it is a rotation is the session's to judge.
        let tool_pose = if flags & TOOL_POSE != 0 {
            if payload.len() < at + 56 {
                return Err(FrameError::TooShort(payload.len()));
            }
            let c = |k: usize| f64::from_bits(u64_at(at + 8 * k));
            if !(0..7).all(|k| c(k).is_finite()) {
                return Err(FrameError::ToolPose);
            }
            let pose = Pose {
                position: [c(0), c(1), c(2)],
                orientation: [c(3), c(4), c(5), c(6)],
            };
            at += 56;
            Some(pose)
        } else {
            None
        };
        let header = FrameHeader {
            seq: u64_at(8),
            encoding,
            width: u32_at(16),
            height: u32_at(20),
            stride: u32_at(24),
            stamp_ns,
            velocity,
            depths,
            tool_pose,
        };
        if encoding.is_raw() && (header.width == 0 || header.height == 0) {
            return Err(FrameError::NoSize);
        }
        Ok((header, &payload[at..]))
    }
}

/// `POST /v1/sessions/{id}/images`: what goes with the body. JPEG and PNG bodies say
/// themselves what they are (`Content-Type: image/jpeg`, `image/png`); raw pixels come as
/// `application/octet-stream` with their `encoding`, `width` and `height`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, IntoParams, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ImageQuery {
    /// The measurement's `seq`.
    pub seq: u64,
    /// Raw pixels' encoding: `mono8`, `rgb8` or `bgr8`.
    pub encoding: Option<String>,
    /// Raw pixels' width, px.
    pub width: Option<u32>,
    /// Raw pixels' height, px.
    pub height: Option<u32>,
    /// Bytes a row of raw pixels takes, when rows are padded.
    pub stride: Option<u32>,
    /// When the image was taken, ns by the robot's clock.
    pub stamp_ns: Option<i64>,
    /// The twist the robot measured, `vx,vy,vz,wx,wy,wz` (m/s, rad/s), in the session's
    /// `velocity_frame`.
    pub velocity: Option<String>,
    /// Each point's depth, m, comma separated, `nan` where unknown (the known-depth law).
    pub depths: Option<String>,
    /// The tool's pose in the base frame, `x,y,z,qx,qy,qz,qw` (m; a unit quaternion), for
    /// a session that speaks in the base frame.
    pub tool_pose: Option<String>,
}

/// The query of a goal image (`PUT /v1/sessions/{id}/setpoint` with an image body): what a
/// raw image needs to be read.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, IntoParams, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct GoalImageQuery {
    /// Raw pixels' encoding: `mono8`, `rgb8` or `bgr8`.
    pub encoding: Option<String>,
    /// Raw pixels' width, px.
    pub width: Option<u32>,
    /// Raw pixels' height, px.
    pub height: Option<u32>,
    /// Bytes a row of raw pixels takes, when rows are padded.
    pub stride: Option<u32>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_header_reads_back_as_written_with_or_without_its_optional_fields() {
        let h = FrameHeader {
            seq: u64::MAX - 3,
            encoding: ImageEncoding::Bgr8,
            width: 640,
            height: 480,
            stride: 1920,
            stamp_ns: Some(-42),
            velocity: Some(Twist {
                linear: [0.1, -0.0, 3e-300],
                angular: [f64::MIN_POSITIVE, 2.5, -1.0],
            }),
            depths: Some(vec![Some(0.25), None, Some(1e-3)]),
            tool_pose: Some(Pose {
                position: [0.4, 0.0, -0.2],
                orientation: [0.0, 0.0, 0.6, 0.8],
            }),
        };
        let bytes = h.encode(&[1, 2, 3]);
        assert_eq!(bytes.len(), HEADER_BYTES + 8 + 48 + 2 + 24 + 56 + 3);
        assert_eq!(
            FrameHeader::decode(&bytes),
            Ok((h.clone(), &[1u8, 2, 3][..]))
        );
        // Cut inside the pose: refused, not read short.
        let cut = bytes.len() - 4;
        assert_eq!(
            FrameHeader::decode(&bytes[..cut]),
            Err(FrameError::TooShort(cut))
        );
        let plain = FrameHeader::file(h.seq, ImageEncoding::Jpeg);
        let bytes = plain.encode(b"jpeg");
        assert_eq!(FrameHeader::decode(&bytes), Ok((plain, &b"jpeg"[..])));
    }

    #[test]
    fn every_bad_header_is_refused_with_what_is_wrong() {
        let good = FrameHeader {
            stamp_ns: Some(5),
            ..FrameHeader::raw(1, ImageEncoding::Mono8, 2, 2)
        }
        .encode(&[0; 4]);
        let with = |i: usize, v: u8| {
            let mut b = good.clone();
            b[i] = v;
            b
        };
        assert_eq!(
            FrameHeader::decode(&good[..10]),
            Err(FrameError::TooShort(10))
        );
        assert!(matches!(
            FrameHeader::decode(&with(0, b'X')),
            Err(FrameError::Magic(_))
        ));
        assert_eq!(
            FrameHeader::decode(&with(4, 2)),
            Err(FrameError::Version(2))
        );
        assert_eq!(
            FrameHeader::decode(&with(5, 9)),
            Err(FrameError::Encoding(9))
        );
        assert_eq!(
            FrameHeader::decode(&with(6, 0x81)),
            Err(FrameError::Flags(0x81))
        );
        assert_eq!(
            FrameHeader::decode(&good[..HEADER_BYTES + 4]),
            Err(FrameError::TooShort(32))
        );
        let nan_pose = FrameHeader {
            tool_pose: Some(Pose {
                position: [0.0, f64::NAN, 0.0],
                orientation: [0.0, 0.0, 0.0, 1.0],
            }),
            ..FrameHeader::raw(1, ImageEncoding::Mono8, 2, 2)
        }
        .encode(&[0; 4]);
        assert_eq!(FrameHeader::decode(&nan_pose), Err(FrameError::ToolPose));
        let mut no_size = good.clone();
        no_size[16..20].copy_from_slice(&0u32.to_le_bytes());
        assert_eq!(FrameHeader::decode(&no_size), Err(FrameError::NoSize));
        assert_eq!(ImageEncoding::from_name("rgb8"), Some(ImageEncoding::Rgb8));
        assert_eq!(ImageEncoding::from_name("rgb16"), None);
    }
}
