//! The compact measurement and result encodings: what decodes re-encodes to bytes that
//! decode to the same encoding, and the robot's short read agrees with the full one.
#![no_main]

use libfuzzer_sys::fuzz_target;
use proto::{Measurement, StepReply, StepResult};

fuzz_target!(|bytes: &[u8]| {
    if let Ok((m, reply)) = Measurement::from_compact(bytes) {
        let once = m.to_compact(reply).expect("a decoded measurement encodes");
        let (again, r2) = Measurement::from_compact(&once).expect("and decodes");
        assert_eq!(again.to_compact(r2).unwrap(), once);
    }
    let full = StepResult::from_compact(bytes);
    let short = StepReply::from_compact(bytes);
    assert_eq!(full.is_ok(), short.is_ok(), "both reads refuse the same bytes");
    if let Ok(r) = full {
        let once = r.to_compact().expect("a decoded result encodes");
        let again = StepResult::from_compact(&once).expect("and decodes");
        assert_eq!(again.to_compact().unwrap(), once);
    }
});
