//! Two ROS 2 messages in CDR, little endian, as rmw_zenoh carries them.
//!
//! A payload starts with the encapsulation header `00 01 00 00` (CDR, little endian); each
//! field is aligned to its own size, counted from after the header; a string is a u32 length
//! that counts its NUL, its UTF-8 bytes, then the NUL; a sequence is a u32 count then its
//! elements.
//!
//! - `geometry_msgs/msg/TwistStamped`: header (`stamp.sec` i32, `stamp.nanosec` u32,
//!   `frame_id` string), then `linear.{x,y,z}` and `angular.{x,y,z}`, six f64.
//! - `geometry_msgs/msg/PolygonStamped`: header, then a sequence of `Point32`, three f32 each.

use crate::messages::Twist;

/// The encapsulation header of little-endian CDR.
pub const ENCAPSULATION: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Longest `frame_id` read or written, bytes.
pub const MAX_FRAME_ID: usize = 1024;

/// Padding a writer may leave after the last field (some align a payload's end to 4).
const MAX_TRAILING: usize = 3;

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, below 1e9.
    pub nanosec: u32,
}

impl Time {
    /// The time `ns` nanoseconds after the epoch of its clock (saturating at i32 seconds).
    pub fn from_nanos(ns: i64) -> Self {
        let sec = ns.div_euclid(1_000_000_000);
        Self {
            sec: sec.clamp(i32::MIN as i64, i32::MAX as i64) as i32,
            nanosec: ns.rem_euclid(1_000_000_000) as u32,
        }
    }

    /// Nanoseconds since the epoch of its clock.
    pub fn as_nanos(&self) -> i64 {
        self.sec as i64 * 1_000_000_000 + self.nanosec as i64
    }
}

/// Why bytes are not the message they should be.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// The payload ends inside a field.
    #[error(
        "the CDR payload ends at byte {len}, inside `{field}` (which needs {needed} bytes from byte {at})"
    )]
    Truncated {
        /// The field being read.
        field: &'static str,
        /// Where it starts, counted from the payload's first byte.
        at: usize,
        /// Its size.
        needed: usize,
        /// The payload's length.
        len: usize,
    },
    /// Not little-endian CDR.
    #[error("the CDR encapsulation header is {0:02x?}; only little-endian CDR (00 01) is read")]
    Encapsulation([u8; 2]),
    /// A string without its NUL, or not UTF-8, or too long.
    #[error("`{0}` is not a valid CDR string (NUL-terminated UTF-8, and not too long)")]
    BadString(&'static str),
    /// A field outside its range.
    #[error("`{field}` is {value}, out of its range")]
    OutOfRange {
        /// The field.
        field: &'static str,
        /// What it was.
        value: u64,
    },
    /// Bytes after the message.
    #[error("{0} bytes follow the message")]
    Trailing(usize),
}

/// A `geometry_msgs/msg/PolygonStamped`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PolygonStamped {
    /// `header.stamp`.
    pub stamp: Time,
    /// `header.frame_id`.
    pub frame_id: String,
    /// `polygon.points`, `[x, y, z]` each.
    pub points: Vec<[f32; 3]>,
}

/// A `geometry_msgs/msg/TwistStamped`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TwistStamped {
    /// `header.stamp`.
    pub stamp: Time,
    /// `header.frame_id`.
    pub frame_id: String,
    /// `twist`.
    pub twist: Twist,
}

/// Appends CDR to a buffer that starts with the encapsulation header.
pub(super) struct Writer<'a>(&'a mut Vec<u8>, usize);

impl<'a> Writer<'a> {
    pub(super) fn new(out: &'a mut Vec<u8>) -> Self {
        out.extend_from_slice(&ENCAPSULATION);
        let origin = out.len();
        Writer(out, origin)
    }

    fn align(&mut self, n: usize) {
        while !(self.0.len() - self.1).is_multiple_of(n) {
            self.0.push(0);
        }
    }

    pub(super) fn bytes(&mut self, align: usize, b: &[u8]) {
        self.align(align);
        self.0.extend_from_slice(b);
    }

    pub(super) fn string(&mut self, s: &str) {
        self.bytes(4, &(s.len() as u32 + 1).to_le_bytes());
        self.0.extend_from_slice(s.as_bytes());
        self.0.push(0);
    }

    /// A `sequence<uint8>`: its length, then its bytes.
    pub(super) fn octets(&mut self, b: &[u8]) {
        self.bytes(4, &(b.len() as u32).to_le_bytes());
        self.0.extend_from_slice(b);
    }

    pub(super) fn header(&mut self, stamp: Time, frame_id: &str) {
        self.bytes(4, &stamp.sec.to_le_bytes());
        self.bytes(4, &stamp.nanosec.to_le_bytes());
        self.string(frame_id);
    }
}

/// Reads CDR after the encapsulation header.
pub(super) struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    pub(super) fn new(bytes: &'a [u8]) -> Result<Self, CdrError> {
        let mut r = Reader { bytes, at: 0 };
        let header = r.take("encapsulation header", 4)?;
        if header[..2] != ENCAPSULATION[..2] {
            return Err(CdrError::Encapsulation([header[0], header[1]]));
        }
        Ok(r)
    }

    fn take(&mut self, field: &'static str, needed: usize) -> Result<&'a [u8], CdrError> {
        let end = self
            .at
            .checked_add(needed)
            .filter(|&e| e <= self.bytes.len());
        let Some(end) = end else {
            return Err(CdrError::Truncated {
                field,
                at: self.at,
                needed,
                len: self.bytes.len(),
            });
        };
        let taken = &self.bytes[self.at..end];
        self.at = end;
        Ok(taken)
    }

    /// `N` bytes aligned to `N` (alignment counted from after the 4-byte header).
    fn aligned<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], CdrError> {
        let pad = (N - (self.at - 4) % N) % N;
        self.take(field, pad)?;
        let mut b = [0; N];
        b.copy_from_slice(self.take(field, N)?);
        Ok(b)
    }

    pub(super) fn u32(&mut self, field: &'static str) -> Result<u32, CdrError> {
        self.aligned::<4>(field).map(u32::from_le_bytes)
    }

    pub(super) fn f64(&mut self, field: &'static str) -> Result<f64, CdrError> {
        self.aligned::<8>(field).map(f64::from_le_bytes)
    }

    pub(super) fn u8(&mut self, field: &'static str) -> Result<u8, CdrError> {
        Ok(self.take(field, 1)?[0])
    }

    /// A string of at most `max` bytes (its NUL not counted).
    pub(super) fn string(&mut self, field: &'static str, max: usize) -> Result<&'a str, CdrError> {
        let len = self.u32(field)? as usize;
        if len == 0 || len > max + 1 {
            return Err(CdrError::BadString(field));
        }
        let raw = self.take(field, len)?;
        match raw.split_last() {
            Some((0, text)) => std::str::from_utf8(text).map_err(|_| CdrError::BadString(field)),
            _ => Err(CdrError::BadString(field)),
        }
    }

    /// A `sequence<uint8>`, borrowed: its length is checked against the bytes left before
    /// anything is taken.
    pub(super) fn octets(&mut self, field: &'static str) -> Result<&'a [u8], CdrError> {
        let n = self.u32(field)? as usize;
        self.take(field, n)
    }

    pub(super) fn header(&mut self) -> Result<(Time, &'a str), CdrError> {
        let sec = i32::from_le_bytes(self.aligned::<4>("header.stamp.sec")?);
        let nanosec = self.u32("header.stamp.nanosec")?;
        if nanosec >= 1_000_000_000 {
            return Err(CdrError::OutOfRange {
                field: "header.stamp.nanosec",
                value: nanosec as u64,
            });
        }
        let frame_id = self.string("header.frame_id", MAX_FRAME_ID)?;
        Ok((Time { sec, nanosec }, frame_id))
    }

    pub(super) fn finish(&self) -> Result<(), CdrError> {
        match self.bytes.len() - self.at {
            n if n > MAX_TRAILING => Err(CdrError::Trailing(n)),
            _ => Ok(()),
        }
    }
}

impl TwistStamped {
    /// Appends this message's CDR, encapsulation header first, to `out`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        encode_twist(self.stamp, &self.frame_id, &self.twist, out);
    }

    /// Reads a `TwistStamped`.
    pub fn decode(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = Reader::new(bytes)?;
        let (stamp, frame_id) = r.header()?;
        let frame_id = frame_id.to_string();
        let mut x = [0.0; 6];
        let fields = [
            "twist.linear.x",
            "twist.linear.y",
            "twist.linear.z",
            "twist.angular.x",
            "twist.angular.y",
            "twist.angular.z",
        ];
        for (v, field) in x.iter_mut().zip(fields) {
            *v = f64::from_le_bytes(r.aligned::<8>(field)?);
        }
        r.finish()?;
        Ok(Self {
            stamp,
            frame_id,
            twist: Twist {
                linear: [x[0], x[1], x[2]],
                angular: [x[3], x[4], x[5]],
            },
        })
    }
}

/// Appends a `TwistStamped`'s CDR to `out` without building the message.
pub fn encode_twist(stamp: Time, frame_id: &str, twist: &Twist, out: &mut Vec<u8>) {
    let mut w = Writer::new(out);
    w.header(stamp, frame_id);
    for x in twist.linear.iter().chain(&twist.angular) {
        w.bytes(8, &x.to_le_bytes());
    }
}

impl PolygonStamped {
    /// Appends this message's CDR, encapsulation header first, to `out`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        let mut w = Writer::new(out);
        w.header(self.stamp, &self.frame_id);
        w.bytes(4, &(self.points.len() as u32).to_le_bytes());
        for x in self.points.iter().flatten() {
            w.bytes(4, &x.to_le_bytes());
        }
    }

    /// Reads a `PolygonStamped`. The point count is checked against the bytes before
    /// anything is allocated for the points.
    pub fn decode(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = Reader::new(bytes)?;
        let (stamp, frame_id) = r.header()?;
        let frame_id = frame_id.to_string();
        let n = r.u32("polygon.points")? as usize;
        let room = (bytes.len() - r.at) / 12;
        if n > room {
            return Err(CdrError::Truncated {
                field: "polygon.points",
                at: r.at,
                needed: 12 * n,
                len: bytes.len(),
            });
        }
        let mut points = Vec::with_capacity(n);
        for _ in 0..n {
            let mut p = [0.0; 3];
            for (v, field) in p.iter_mut().zip(["point.x", "point.y", "point.z"]) {
                *v = f32::from_le_bytes(r.aligned::<4>(field)?);
            }
            points.push(p);
        }
        r.finish()?;
        Ok(Self {
            stamp,
            frame_id,
            points,
        })
    }
}
