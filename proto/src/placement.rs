//! Where a session goes when several services share one zenoh network: rendezvous
//! (highest-random-weight) hashing of the session id over the live services' ids.
//!
//! Every service computes the same answer from the same set of live services, with nothing
//! to agree on but this function: the service with the highest [`score`] for a session is
//! the one that creates it (a `config` query nobody owns), refuses for it (a measurement
//! for a session nobody owns), and takes it over when its owner goes. Removing a service
//! moves only the sessions it had; adding one takes about `1/n` of new sessions.
//!
//! The hash is FNV-1a (64 bits) finished with splitmix64's mixer: fixed here, because
//! services of different builds must agree on it (std's `DefaultHasher` may change).

/// The weight of `service` for `session`; the highest weight wins.
///
/// ```
/// use servo_proto::placement::score;
/// assert_ne!(score("pc-1", "arm"), score("pc-2", "arm"));
/// assert_eq!(score("pc-1", "arm"), score("pc-1", "arm"));
/// ```
pub fn score(service: &str, session: &str) -> u64 {
    const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
    const PRIME: u64 = 0x0000_0100_0000_01b3;
    let mut h = OFFSET;
    // The separator is not an id character, so ("ab", "c") and ("a", "bc") differ.
    for b in service.bytes().chain([b'/']).chain(session.bytes()) {
        h = (h ^ u64::from(b)).wrapping_mul(PRIME);
    }
    h ^= h >> 30;
    h = h.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    h ^= h >> 27;
    h = h.wrapping_mul(0x94d0_49bb_1331_11eb);
    h ^ (h >> 31)
}

/// The service among `services` that `session` goes to; `None` when there is none. Ties
/// (as good as impossible) go to the smaller id, so the answer never depends on the order.
pub fn place<'a>(session: &str, services: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    services.into_iter().max_by(|a, b| {
        score(a, session)
            .cmp(&score(b, session))
            .then_with(|| b.cmp(a))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ids(n: usize) -> Vec<String> {
        (0..n).map(|i| format!("robot-{i}")).collect()
    }

    #[test]
    fn the_hash_is_fixed_across_builds() {
        // Pinned so that a change to the function, which would split a cluster of mixed
        // versions, cannot pass unnoticed. The values come from a separate implementation
        // of FNV-1a and splitmix64 (a few lines of Python), not from this one.
        assert_eq!(score("", ""), 0x7fac_e396_ae05_4c7d);
        assert_eq!(score("pc-1", "arm"), 0x50a0_a8b0_1ebc_785e);
        assert_ne!(score("ab", "c"), score("a", "bc"));
    }

    #[test]
    fn sessions_spread_evenly_and_the_order_does_not_matter() {
        let services = ["pc-1", "pc-2", "pc-3"];
        let reversed = ["pc-3", "pc-2", "pc-1"];
        let mut counts = [0usize; 3];
        for id in ids(3000) {
            let here = place(&id, services).unwrap();
            assert_eq!(Some(here), place(&id, reversed));
            counts[services.iter().position(|s| *s == here).unwrap()] += 1;
        }
        // 1000 each expected; 3 standard deviations of a binomial(3000, 1/3) are about 77.
        for c in counts {
            assert!((900..=1100).contains(&c), "{counts:?}");
        }
    }

    #[test]
    fn removing_a_service_moves_only_its_sessions() {
        let all = ["pc-1", "pc-2", "pc-3"];
        let left = ["pc-1", "pc-3"];
        let mut moved = 0;
        for id in ids(2000) {
            let before = place(&id, all).unwrap();
            let after = place(&id, left).unwrap();
            if before == "pc-2" {
                moved += 1;
            } else {
                assert_eq!(before, after, "{id} moved though its service stayed");
            }
        }
        assert!(moved > 500, "pc-2 had {moved} of 2000");
        assert_eq!(place("x", std::iter::empty()), None);
    }
}
