//! A camera frame as a door received it: its header, and the image's bytes, shared with the
//! door's buffer rather than copied out of it (and with a recording, which writes it).

use proto::frame::FrameHeader;

#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub header: FrameHeader,
    pub image: bytes::Bytes,
}
