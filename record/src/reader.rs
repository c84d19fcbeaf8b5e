//! Reading a recording back, record by record, so that a damaged file says where it broke
//! and still gives what came before.

use std::collections::HashMap;

use mcap::records::Record;
use proto::frame::{FrameHeader, ImageEncoding};
use proto::ros2::cdr::TwistStamped;
use proto::{Measurement, SessionConfig, Setpoint, StepResult};
use serde::de::DeserializeOwned;

use crate::layout::{self, CompressedImage, Dropped, Estimates, Interruption, RawImage, Truth};

/// What a recording holds, in the order it was written.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// The session's configuration as the recording began.
    pub config: SessionConfig,
    /// When the recording began, ns since the Unix epoch.
    pub start_ns: u64,
    /// Everything after the configuration.
    pub entries: Vec<Logged>,
    /// The topics of the file's channels, with their schema names.
    pub channels: Vec<(String, String)>,
}

impl Recording {
    /// The measurements, in order.
    pub fn measurements(&self) -> impl Iterator<Item = &Measurement> {
        self.entries.iter().filter_map(|l| match &l.entry {
            Entry::Measurement(m) => Some(m),
            _ => None,
        })
    }

    /// The twists as ROS 2 messages, in order.
    pub fn twists(&self) -> impl Iterator<Item = &TwistStamped> {
        self.entries.iter().filter_map(|l| match &l.entry {
            Entry::Twist(t) => Some(t),
            _ => None,
        })
    }

    /// The step results, in order.
    pub fn results(&self) -> impl Iterator<Item = &StepResult> {
        self.entries.iter().filter_map(|l| match &l.entry {
            Entry::Result(r) => Some(r),
            _ => None,
        })
    }
}

/// One message and its log time.
#[derive(Debug, Clone, PartialEq)]
pub struct Logged {
    /// ns since the Unix epoch.
    pub log_time: u64,
    pub entry: Entry,
}

/// One message of a recording (see [`crate::layout`]).
#[derive(Debug, Clone, PartialEq)]
pub enum Entry {
    /// The law's inverse depths (1/m) at the start, and the steps made before.
    Estimates {
        inverse_depths: Vec<f64>,
        steps: u64,
    },
    Interruption(u64),
    Measurement(Measurement),
    Result(StepResult),
    Twist(TwistStamped),
    Setpoint(Vec<[f64; 2]>),
    Reset,
    Dropped(u64),
    Truth(Truth),
    /// A camera frame: its header (`seq` 0: the measurement that follows it is its step's)
    /// and its bytes.
    Frame(Box<(FrameHeader, Vec<u8>)>),
    /// A message on a channel this version does not know.
    Other(String),
}

/// Where and why a file could not be read further.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("byte {offset} (record {record}): {reason}")]
pub struct ReadError {
    /// Where the record that could not be read starts.
    pub offset: u64,
    /// Its number, counting the header as record 0.
    pub record: u64,
    pub reason: String,
}

/// A file that could not be read to its end: why, and what came before.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{error}")]
pub struct Damaged {
    pub error: ReadError,
    /// Everything read before the damage, when the configuration was among it.
    pub before: Option<Box<Recording>>,
}

const RECORD_HEADER: usize = 1 + 8;

/// Reads a whole recording.
pub fn read(bytes: &[u8]) -> Result<Recording, Box<Damaged>> {
    let mut reader = Reader::default();
    let outcome = reader.run(bytes);
    let read = reader.finish();
    let error = match (outcome, read) {
        (Ok(()), Some(recording)) => return Ok(recording),
        (Ok(()), None) => ReadError {
            offset: 0,
            record: 0,
            reason: format!(
                "no message on {}: not a session's recording",
                layout::CONFIG
            ),
        },
        (Err(error), read) => {
            return Err(Box::new(Damaged {
                error,
                before: read.map(Box::new),
            }));
        }
    };
    Err(Box::new(Damaged {
        error,
        before: None,
    }))
}

#[derive(Default)]
struct Reader {
    topics: HashMap<u16, String>,
    schemas: HashMap<u16, String>,
    channels: Vec<(String, String)>,
    config: Option<(SessionConfig, u64)>,
    entries: Vec<Logged>,
    record: u64,
}

impl Reader {
    fn finish(self) -> Option<Recording> {
        let (config, start_ns) = self.config?;
        Some(Recording {
            config,
            start_ns,
            entries: self.entries,
            channels: self.channels,
        })
    }

    fn run(&mut self, bytes: &[u8]) -> Result<(), ReadError> {
        let fail = |offset: usize, record: u64, reason: String| ReadError {
            offset: offset as u64,
            record,
            reason,
        };
        if !bytes.starts_with(mcap::MAGIC) {
            return Err(fail(0, 0, "not an MCAP file (no magic)".into()));
        }
        let mut at = mcap::MAGIC.len();
        loop {
            if at == bytes.len() {
                return Err(fail(
                    at,
                    self.record,
                    "the file ends here, without its footer: it was cut short".into(),
                ));
            }
            if bytes.len() - at < RECORD_HEADER {
                return Err(fail(
                    at,
                    self.record,
                    format!(
                        "the file ends inside a record's header ({} of {RECORD_HEADER} bytes)",
                        bytes.len() - at
                    ),
                ));
            }
            let op = bytes[at];
            let mut len = [0u8; 8];
            len.copy_from_slice(&bytes[at + 1..at + RECORD_HEADER]);
            let len = u64::from_le_bytes(len);
            let left = (bytes.len() - at - RECORD_HEADER) as u64;
            if len > left {
                return Err(fail(
                    at,
                    self.record,
                    format!("a record of {len} bytes, but only {left} are left: cut short"),
                ));
            }
            let body = &bytes[at + RECORD_HEADER..at + RECORD_HEADER + len as usize];
            let record = mcap::read::parse_record(op, body)
                .map_err(|e| fail(at, self.record, format!("a malformed record: {e}")))?;
            let footer = matches!(record, Record::Footer(_));
            self.take(record)
                .map_err(|reason| fail(at, self.record, reason))?;
            self.record += 1;
            at += RECORD_HEADER + len as usize;
            if footer {
                return match &bytes[at..] {
                    tail if tail == mcap::MAGIC => Ok(()),
                    _ => Err(fail(at, self.record, "no magic after the footer".into())),
                };
            }
        }
    }

    fn take(&mut self, record: Record<'_>) -> Result<(), String> {
        match record {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name);
            }
            // The summary repeats the channels: the first of each counts.
            Record::Channel(c) if !self.topics.contains_key(&c.id) => {
                let schema = self.schemas.get(&c.schema_id).cloned().unwrap_or_default();
                self.channels.push((c.topic.clone(), schema));
                self.topics.insert(c.id, c.topic);
            }
            Record::Message { header, data } => {
                let topic = self
                    .topics
                    .get(&header.channel_id)
                    .ok_or_else(|| format!("a message on unknown channel {}", header.channel_id))?;
                let entry = decode(topic, &data).map_err(|e| format!("{topic}: {e}"))?;
                match entry {
                    Decoded::Config(config) if self.config.is_none() => {
                        self.config = Some((*config, header.log_time))
                    }
                    Decoded::Config(_) => return Err(format!("a second {}", layout::CONFIG)),
                    Decoded::Entry(_) if self.config.is_none() => {
                        return Err(format!("{topic} before {}", layout::CONFIG));
                    }
                    Decoded::Entry(entry) => self.entries.push(Logged {
                        log_time: header.log_time,
                        entry: *entry,
                    }),
                }
            }
            Record::Chunk { header, data } => {
                for inner in mcap::read::ChunkReader::new(header, &data)
                    .map_err(|e| format!("a chunk that cannot be opened: {e}"))?
                {
                    self.take(inner.map_err(|e| format!("inside a chunk: {e}"))?)?;
                }
            }
            _ => {}
        }
        Ok(())
    }
}

/// A message read: boxed, so that the two are the size of a pointer whatever each holds.
enum Decoded {
    Config(Box<SessionConfig>),
    Entry(Box<Entry>),
}

fn json<T: DeserializeOwned>(data: &[u8]) -> Result<T, String> {
    serde_json::from_slice(data).map_err(|e| e.to_string())
}

fn decode(topic: &str, data: &[u8]) -> Result<Decoded, String> {
    let entry = match topic {
        layout::CONFIG => return Ok(Decoded::Config(Box::new(json(data)?))),
        layout::ESTIMATES => {
            let e: Estimates = json(data)?;
            Entry::Estimates {
                inverse_depths: e.inverse_depths,
                steps: e.steps,
            }
        }
        layout::INTERRUPTION => Entry::Interruption(json::<Interruption>(data)?.seq),
        layout::MEASUREMENT => Entry::Measurement(json(data)?),
        layout::RESULT => Entry::Result(json(data)?),
        layout::TWIST => Entry::Twist(TwistStamped::decode(data).map_err(|e| e.to_string())?),
        layout::SETPOINT => Entry::Setpoint(json::<Setpoint>(data)?.points),
        layout::RESET => Entry::Reset,
        layout::DROPPED => Entry::Dropped(json::<Dropped>(data)?.events),
        layout::TRUTH => Entry::Truth(json(data)?),
        layout::IMAGE => {
            let m: CompressedImage = json(data)?;
            let encoding = ImageEncoding::from_name(&m.format)
                .filter(|e| !e.is_raw())
                .ok_or_else(|| format!("an image in format {:?}", m.format))?;
            Entry::Frame(Box::new((
                FrameHeader::file(0, encoding),
                base64_of(&m.data)?,
            )))
        }
        layout::IMAGE_RAW => {
            let m: RawImage = json(data)?;
            let encoding = ImageEncoding::from_name(&m.encoding)
                .filter(|e| e.is_raw())
                .ok_or_else(|| format!("raw pixels in encoding {:?}", m.encoding))?;
            let header = FrameHeader {
                stride: m.step,
                ..FrameHeader::raw(0, encoding, m.width, m.height)
            };
            Entry::Frame(Box::new((header, base64_of(&m.data)?)))
        }
        other => Entry::Other(other.to_string()),
    };
    Ok(Decoded::Entry(Box::new(entry)))
}

fn base64_of(text: &str) -> Result<Vec<u8>, String> {
    use base64::Engine as _;
    base64::engine::general_purpose::STANDARD
        .decode(text)
        .map_err(|e| format!("an image's data: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Writer;
    use proto::{StepEvent, StepStatus, Twist};

    fn config() -> SessionConfig {
        serde_json::from_str(
            r#"{"camera": {"fx": 800, "fy": 800, "cx": 320, "cy": 240}, "points": 4}"#,
        )
        .unwrap()
    }

    fn event(seq: u64, interrupted: bool) -> StepEvent {
        let x = seq as f64;
        let points = (0..4).map(|i| Some([x + i as f64, 0.5 * x])).collect();
        let mut result = StepResult::rejected(
            "s",
            Some(seq),
            proto::ErrorDetail {
                code: proto::ErrorCode::InvalidInput,
                message: "x".into(),
            },
        );
        result.status = StepStatus::Tracking;
        result.error = None;
        result.twist = Twist {
            linear: [x, -x, 0.1],
            angular: [0.0, 1e-3 * x, f64::MIN_POSITIVE],
        };
        StepEvent {
            received_ns: 1_000 + seq,
            interrupted,
            measurement: Measurement {
                seq,
                points,
                depths: None,
                velocity: None,
                stamp_ns: None,
                depth_priors: None,
                tool_pose: None,
            },
            result,
        }
    }

    fn file(steps: u64) -> Vec<u8> {
        let mut out = std::io::Cursor::new(Vec::new());
        let mut w = Writer::new(&mut out, &config(), 1_000).unwrap();
        w.estimates(1_000, &[1.0, 0.0, 0.5, 2.0], 0).unwrap();
        for seq in 0..steps {
            w.step(&event(seq, seq == 3)).unwrap();
        }
        w.setpoint(5_000, &[[1.0, 2.0]; 4]).unwrap();
        w.reset(5_001).unwrap();
        w.dropped(5_002, 7).unwrap();
        w.finish().unwrap();
        out.into_inner()
    }

    #[test]
    fn a_recording_reads_back_as_it_was_written() {
        let r = read(&file(5)).unwrap();
        assert_eq!(r.config, config());
        assert_eq!(r.start_ns, 1_000);
        let topics: Vec<&str> = r.channels.iter().map(|(t, _)| t.as_str()).collect();
        for t in [
            layout::CONFIG,
            layout::MEASUREMENT,
            layout::RESULT,
            layout::TWIST,
            layout::SETPOINT,
            layout::RESET,
        ] {
            assert!(topics.contains(&t), "{t} in {topics:?}");
        }
        let measurements: Vec<u64> = r.measurements().map(|m| m.seq).collect();
        assert_eq!(measurements, [0, 1, 2, 3, 4]);
        for (got, seq) in r.results().zip(0..) {
            assert_eq!(*got, event(seq, false).result, "bit for bit");
        }
        let twists: Vec<&TwistStamped> = r.twists().collect();
        assert_eq!(twists.len(), 5);
        assert_eq!(twists[2].twist, event(2, false).result.twist);
        assert_eq!(twists[2].stamp.as_nanos(), 1_002);
        assert_eq!(twists[2].frame_id, layout::DEFAULT_FRAME);
        let interruptions: Vec<&Logged> = r
            .entries
            .iter()
            .filter(|l| matches!(l.entry, Entry::Interruption(_)))
            .collect();
        assert_eq!(interruptions.len(), 1);
        assert_eq!(interruptions[0].entry, Entry::Interruption(3));
        assert_eq!(interruptions[0].log_time, 1_003);
        let tail: Vec<&Entry> = r.entries.iter().rev().take(3).map(|l| &l.entry).collect();
        assert_eq!(
            tail,
            [
                &Entry::Dropped(7),
                &Entry::Reset,
                &Entry::Setpoint(vec![[1.0, 2.0]; 4])
            ]
        );
    }

    #[test]
    fn the_mcap_crate_reads_our_files() {
        let bytes = file(5);
        let mut counts: HashMap<String, usize> = HashMap::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            *counts.entry(m.channel.topic.clone()).or_default() += 1;
            let schema = m
                .channel
                .schema
                .as_ref()
                .expect("every channel has a schema");
            match m.channel.message_encoding.as_str() {
                "json" => {
                    assert_eq!(schema.encoding, "jsonschema");
                    serde_json::from_slice::<serde_json::Value>(&schema.data).unwrap();
                }
                "cdr" => assert_eq!(schema.name, "geometry_msgs/msg/TwistStamped"),
                other => panic!("{other}"),
            }
        }
        assert_eq!(counts[layout::MEASUREMENT], 5);
        assert_eq!(counts[layout::TWIST], 5);
        let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
        let stats = summary.stats.expect("statistics");
        assert_eq!(stats.message_count, 1 + 1 + 5 * 3 + 1 + 3);
    }

    #[test]
    fn a_file_cut_anywhere_says_where_and_keeps_what_came_before() {
        let whole = file(6);
        let full = read(&whole).unwrap();
        let mut seen_partial = 0;
        // Every cut, from inside the magic to inside the footer.
        for cut in 0..whole.len() {
            let damaged = read(&whole[..cut]).expect_err("a cut file is damaged");
            assert!(
                damaged.error.offset as usize <= cut,
                "{cut}: {}",
                damaged.error
            );
            assert!(!damaged.error.reason.is_empty());
            if let Some(before) = damaged.before {
                seen_partial += 1;
                assert_eq!(before.config, full.config);
                assert_eq!(
                    before.entries[..],
                    full.entries[..before.entries.len()],
                    "a prefix of the whole"
                );
            }
        }
        assert!(seen_partial > whole.len() / 2);
        let at_footer = read(&whole[..whole.len() - 8]).unwrap_err();
        assert_eq!(at_footer.before.unwrap().entries, full.entries);
    }

    #[test]
    fn damaged_bytes_name_the_record() {
        let mut bytes = file(3);
        // The second measurement's JSON, broken.
        let needle = br#"{"seq":1,"#;
        let at = bytes
            .windows(needle.len())
            .position(|w| w == needle)
            .unwrap();
        bytes[at] = b'!';
        let damaged = read(&bytes).unwrap_err();
        assert!(
            damaged.error.reason.contains(layout::MEASUREMENT),
            "{}",
            damaged.error
        );
        assert!(damaged.error.offset < at as u64);
        assert!(damaged.error.to_string().starts_with("byte "));
        let before = damaged.before.unwrap();
        assert_eq!(before.measurements().count(), 1);

        assert!(
            read(b"not mcap")
                .unwrap_err()
                .error
                .reason
                .contains("magic")
        );
        let huge = [mcap::MAGIC, &[0x05], &u64::MAX.to_le_bytes()].concat();
        let e = read(&huge).unwrap_err().error;
        assert_eq!(e.offset, 8);
        assert!(e.reason.contains("cut short"), "{e}");
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(2000))]

        /// Any bytes: an answer, never a panic, and a damage that lies inside the file.
        #[test]
        fn arbitrary_bytes_are_read_or_refused(bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..512)) {
            if let Err(d) = read(&bytes) {
                proptest::prop_assert!(d.error.offset as usize <= bytes.len());
            }
        }

        /// A real file with bytes changed anywhere: read or refused, never a panic, and
        /// never more messages than the file holds.
        #[test]
        fn a_mutated_file_is_read_or_refused(
            changes in proptest::collection::vec((proptest::prelude::any::<proptest::sample::Index>(), proptest::prelude::any::<u8>()), 1..8)
        ) {
            let whole = file(4);
            let full = read(&whole).unwrap();
            let mut bytes = whole.clone();
            for (at, value) in &changes {
                let at = at.index(bytes.len());
                bytes[at] = *value;
            }
            match read(&bytes) {
                Ok(r) => proptest::prop_assert!(r.entries.len() <= full.entries.len()),
                Err(d) => {
                    proptest::prop_assert!(d.error.offset as usize <= bytes.len());
                    if let Some(before) = d.before {
                        proptest::prop_assert!(before.entries.len() <= full.entries.len());
                    }
                }
            }
        }
    }
}
