//! Camera frames as ROS 2 camera drivers publish them, in CDR, little endian (the rules of
//! [`super::cdr`]):
//!
//! - `sensor_msgs/msg/Image`: header, `height` u32, `width` u32, `encoding` string,
//!   `is_bigendian` u8, `step` u32 (the bytes of a row, padding included), `data`
//!   `sequence<uint8>`;
//! - `sensor_msgs/msg/CompressedImage`: header, `format` string (`jpeg`, `png`, or
//!   image_transport's `rgb8; jpeg compressed bgr8`), `data` `sequence<uint8>`.
//!
//! Both are read borrowed: the pixels stay in the sample they came in.

use super::cdr::{CdrError, Reader, Time, Writer};

/// Longest `encoding` or `format` read, bytes.
const MAX_ENCODING: usize = 256;

/// A `sensor_msgs/msg/Image`, its pixels borrowed.
#[derive(Debug, Clone, PartialEq)]
pub struct Image<'a> {
    /// `header.stamp`.
    pub stamp: Time,
    /// `header.frame_id`.
    pub frame_id: &'a str,
    /// Rows.
    pub height: u32,
    /// Pixels a row.
    pub width: u32,
    /// As `sensor_msgs/image_encodings.hpp` spells it: `mono8`, `rgb8`, `bgr8`, `mono16`...
    pub encoding: &'a str,
    /// Whether multi-byte pixels are big endian (1) or not (0).
    pub is_bigendian: u8,
    /// Bytes a row takes, padding included.
    pub step: u32,
    /// The pixels, row after row.
    pub data: &'a [u8],
}

/// A `sensor_msgs/msg/CompressedImage`, its bytes borrowed.
#[derive(Debug, Clone, PartialEq)]
pub struct CompressedImage<'a> {
    /// `header.stamp`.
    pub stamp: Time,
    /// `header.frame_id`.
    pub frame_id: &'a str,
    /// `jpeg`, `png`, or image_transport's `<encoding>; <format> compressed <encoding>`.
    pub format: &'a str,
    /// The compressed file.
    pub data: &'a [u8],
}

impl<'a> Image<'a> {
    /// Reads an `Image`; `data` is a slice of `bytes`.
    pub fn decode(bytes: &'a [u8]) -> Result<Self, CdrError> {
        let mut r = Reader::new(bytes)?;
        let (stamp, frame_id) = r.header()?;
        let height = r.u32("height")?;
        let width = r.u32("width")?;
        let encoding = r.string("encoding", MAX_ENCODING)?;
        let is_bigendian = r.u8("is_bigendian")?;
        let step = r.u32("step")?;
        let data = r.octets("data")?;
        r.finish()?;
        Ok(Self {
            stamp,
            frame_id,
            height,
            width,
            encoding,
            is_bigendian,
            step,
            data,
        })
    }

    /// Appends this message's CDR, encapsulation header first, to `out`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        let mut w = Writer::new(out);
        w.header(self.stamp, self.frame_id);
        w.bytes(4, &self.height.to_le_bytes());
        w.bytes(4, &self.width.to_le_bytes());
        w.string(self.encoding);
        w.bytes(1, &[self.is_bigendian]);
        w.bytes(4, &self.step.to_le_bytes());
        w.octets(self.data);
    }
}

impl<'a> CompressedImage<'a> {
    /// Reads a `CompressedImage`; `data` is a slice of `bytes`.
    pub fn decode(bytes: &'a [u8]) -> Result<Self, CdrError> {
        let mut r = Reader::new(bytes)?;
        let (stamp, frame_id) = r.header()?;
        let format = r.string("format", MAX_ENCODING)?;
        let data = r.octets("data")?;
        r.finish()?;
        Ok(Self {
            stamp,
            frame_id,
            format,
            data,
        })
    }

    /// Appends this message's CDR, encapsulation header first, to `out`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        let mut w = Writer::new(out);
        w.header(self.stamp, self.frame_id);
        w.string(self.format);
        w.octets(self.data);
    }
}
