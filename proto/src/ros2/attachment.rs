//! The attachment of every rmw_zenoh sample: 33 bytes, little endian.
//!
//! | offset | size | field |
//! | --- | --- | --- |
//! | 0 | 8 | sequence number, i64: +1 per sample of the publisher, from 1 |
//! | 8 | 8 | source timestamp, i64, ns since the Unix epoch |
//! | 16 | 1 | 16, the GID's length |
//! | 17 | 16 | the publisher's GID ([`super::graph::gid`]) |
//!
//! A subscriber of rmw_zenoh may drop a sample without it.

/// Length of an attachment.
pub const LEN: usize = 33;

/// What rmw_zenoh attaches to a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attachment {
    /// +1 per sample of the publisher.
    pub sequence_number: i64,
    /// When the sample was published, ns since the Unix epoch.
    pub source_timestamp: i64,
    /// The publisher's GID.
    pub source_gid: [u8; 16],
}

/// Why bytes are not an rmw_zenoh attachment.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AttachmentError {
    /// Not 33 bytes.
    #[error("an rmw_zenoh attachment is 33 bytes; got {0}")]
    Length(usize),
    /// The GID's length byte is not 16.
    #[error("an rmw_zenoh attachment gives its GID's length as 16; got {0}")]
    GidLength(u8),
}

impl Attachment {
    /// The 33 bytes.
    pub fn encode(&self) -> [u8; LEN] {
        let mut out = [0; LEN];
        out[..8].copy_from_slice(&self.sequence_number.to_le_bytes());
        out[8..16].copy_from_slice(&self.source_timestamp.to_le_bytes());
        out[16] = 16;
        out[17..].copy_from_slice(&self.source_gid);
        out
    }

    /// Reads an attachment.
    pub fn decode(bytes: &[u8]) -> Result<Self, AttachmentError> {
        let bytes: &[u8; LEN] = bytes
            .try_into()
            .map_err(|_| AttachmentError::Length(bytes.len()))?;
        if bytes[16] != 16 {
            return Err(AttachmentError::GidLength(bytes[16]));
        }
        let i64_at = |at: usize| {
            let mut b = [0; 8];
            b.copy_from_slice(&bytes[at..at + 8]);
            i64::from_le_bytes(b)
        };
        let mut source_gid = [0; 16];
        source_gid.copy_from_slice(&bytes[17..]);
        Ok(Self {
            sequence_number: i64_at(0),
            source_timestamp: i64_at(8),
            source_gid,
        })
    }
}
