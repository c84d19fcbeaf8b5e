//! The wall clock, as events, recordings and ROS 2 stamps are told it: ns since the Unix
//! epoch. The law has no clock; the service reads this one at its edges.

/// Now, ns since the Unix epoch (0 for a clock set before 1970).
pub fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos().min(u128::from(u64::MAX)) as u64)
}
