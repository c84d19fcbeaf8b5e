//! The attachment of every sample a service puts on a twist key: who sent the twist, and the
//! ownership epoch it sent it under, so that a robot can tell the controller of its session
//! from one that lost it (docs/deployment.md, "Whom a robot obeys").
//!
//! | offset | bytes | field |
//! | --- | --- | --- |
//! | 0 | 8 | `epoch`, u64 little-endian: the session's ownership epoch at the service (0 for a door's answer about a session it does not serve) |
//! | 8 | the rest | the service's id, UTF-8, a valid id (`keys::valid_session_id`) |
//!
//! The rule for a receiver: per session, keep the highest epoch seen; drop a twist whose
//! epoch is below it.

use crate::keys;

/// Bytes before the service id.
pub const EPOCH_BYTES: usize = 8;

/// The attachment of a twist `service` sends at `epoch`.
pub fn encode(service: &str, epoch: u64) -> Vec<u8> {
    let mut out = Vec::with_capacity(EPOCH_BYTES + service.len());
    out.extend_from_slice(&epoch.to_le_bytes());
    out.extend_from_slice(service.as_bytes());
    out
}

/// The epoch and the service id of an attachment; `None` when it is not one (too short, or
/// the rest not a service id).
pub fn decode(bytes: &[u8]) -> Option<(u64, &str)> {
    let (epoch, service) = bytes.split_at_checked(EPOCH_BYTES)?;
    let epoch = u64::from_le_bytes(epoch.try_into().ok()?);
    let service = std::str::from_utf8(service).ok()?;
    keys::valid_session_id(service).then_some((epoch, service))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_attachment_is_the_epoch_then_the_service() {
        let a = encode("pc-1", 0x0102_0304_0506_0708);
        assert_eq!(&a[..8], &[8, 7, 6, 5, 4, 3, 2, 1]);
        assert_eq!(&a[8..], b"pc-1");
        assert_eq!(decode(&a), Some((0x0102_0304_0506_0708, "pc-1")));
        assert_eq!(decode(&encode("s", 0)), Some((0, "s")));
    }

    #[test]
    fn what_is_not_an_attachment_is_refused() {
        // The service id alone, as services before the epoch sent it.
        assert_eq!(decode(b"pc-1"), None);
        assert_eq!(decode(b"12345678"), None, "no service id");
        assert_eq!(decode(&encode("pc 1", 3)), None, "not an id");
        let mut bad = encode("pc-1", 3);
        bad.push(0xff);
        assert_eq!(decode(&bad), None, "not UTF-8");
    }
}
