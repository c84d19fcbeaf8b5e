//! A servo session recorded to an [MCAP](https://mcap.dev) file: which channels the file
//! holds and what each carries ([`layout`]), writing one ([`Writer`]) and reading one back
//! ([`read`]), damaged or not.
//!
//! The service writes these files for a session configured with `record = true`, `servo
//! record` writes them from a running session's stream, and `sim-robot --out` beside its
//! JSONL; `servo replay` reads them. Foxglove and Lichtblick open them as they are: every
//! channel has a JSON schema, and the twist is also a ROS 2 `geometry_msgs/msg/TwistStamped`.
//!
//! ```
//! use servo_record::{read, Entry, Writer};
//! # let config: proto::SessionConfig = serde_json::from_str(
//! #     r#"{"camera": {"fx": 800, "fy": 800, "cx": 320, "cy": 240}, "points": 4}"#).unwrap();
//! let mut file = std::io::Cursor::new(Vec::new());
//! let mut writer = Writer::new(&mut file, &config, 1_000)?;
//! writer.reset(2_000)?;
//! writer.finish()?;
//! let recording = read(file.get_ref()).map_err(|d| d.error)?;
//! assert_eq!(recording.config, config);
//! assert!(matches!(recording.entries[0].entry, Entry::Reset));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod layout;
#[cfg(feature = "plot")]
pub mod plot;
mod reader;
mod schema;
mod writer;

pub use layout::{Dropped, Estimates, Interruption, Truth};
pub use reader::{Damaged, Entry, Logged, ReadError, Recording, read};
pub use writer::{WriteError, Writer};
