//! Every JSON payload either door reads from the network: bodies, zenoh payloads, query
//! payloads, replicas. Whatever decodes must encode and decode again.
#![no_main]

use libfuzzer_sys::fuzz_target;
use proto::{
    HistoryQuery, Measurement, Replication, SessionConfig, SessionInfo, SessionList, Setpoint,
    StepResult,
};
use serde::Serialize;
use serde::de::DeserializeOwned;

fn round_trip<T: DeserializeOwned + Serialize>(bytes: &[u8]) {
    if let Ok(value) = serde_json::from_slice::<T>(bytes) {
        let again = serde_json::to_vec(&value).expect("what was read can be written");
        serde_json::from_slice::<T>(&again).expect("and read back");
    }
}

fuzz_target!(|bytes: &[u8]| {
    round_trip::<SessionConfig>(bytes);
    round_trip::<Measurement>(bytes);
    round_trip::<Setpoint>(bytes);
    round_trip::<HistoryQuery>(bytes);
    round_trip::<Replication>(bytes);
    round_trip::<StepResult>(bytes);
    round_trip::<SessionInfo>(bytes);
    round_trip::<SessionList>(bytes);
});
