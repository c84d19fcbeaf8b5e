//! Writing a recording. The file is written unchunked and uncompressed: each message is a
//! record of its own as soon as it is written, so a file cut short (a crash, a full disk)
//! keeps everything before the cut, and no compression library has to be built.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use proto::ros2::cdr;
use proto::{Measurement, SessionConfig, Setpoint, StepEvent, StepResult};
use serde::Serialize;

use base64::Engine as _;
use proto::frame::{FrameHeader, ImageEncoding};

use crate::layout::{
    self, Color, CompressedImage, Dropped, Estimates, FoxgloveTime, ImageAnnotations, Interruption,
    Point2, PointsAnnotation, RawImage, Reset, Truth,
};
use crate::schema::json_schema;

/// Why a recording could not be written.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// The file could not be written (a full disk, say).
    #[error("writing the file: {0}")]
    Io(std::io::Error),
    #[error("writing the MCAP file: {0}")]
    Mcap(mcap::McapError),
    #[error("encoding a message: {0}")]
    Json(#[from] serde_json::Error),
}

impl From<mcap::McapError> for WriteError {
    fn from(e: mcap::McapError) -> Self {
        // mcap's own message for an I/O error hides which one it was.
        match e {
            mcap::McapError::Io(io) => WriteError::Io(io),
            other => WriteError::Mcap(other),
        }
    }
}

/// The channel ids of one file.
#[derive(Debug, Clone, Copy)]
struct Channels {
    config: u16,
    estimates: u16,
    interruption: u16,
    measurement: u16,
    result: u16,
    twist: u16,
    setpoint: u16,
    reset: u16,
    dropped: u16,
    truth: Option<u16>,
    /// Made with the first frame of each kind.
    image: Option<u16>,
    image_raw: Option<u16>,
    annotations: Option<u16>,
}

/// A recording being written: the configuration first, then what happens, in order.
pub struct Writer<W: Write + Seek> {
    mcap: mcap::Writer<W>,
    channels: Channels,
    sequence: u32,
    frame_id: String,
    /// The set-point now, for the frames' annotations.
    desired: Vec<[f64; 2]>,
    /// Reused for every message, so that a step costs no allocation once warm.
    buf: Vec<u8>,
}

impl<W: Write + Seek> std::fmt::Debug for Writer<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Writer")
            .field("messages", &self.sequence)
            .finish_non_exhaustive()
    }
}

fn json_channel<T: utoipa::ToSchema, W: Write + Seek>(
    mcap: &mut mcap::Writer<W>,
    topic: &str,
) -> Result<u16, WriteError> {
    let schema = mcap.add_schema(&T::name(), "jsonschema", &json_schema::<T>())?;
    Ok(mcap.add_channel(schema, topic, "json", &BTreeMap::new())?)
}

impl<W: Write + Seek> Writer<W> {
    /// Starts a file with the session's configuration, logged at `log_time` (ns since the
    /// Unix epoch).
    pub fn new(out: W, config: &SessionConfig, log_time: u64) -> Result<Self, WriteError> {
        let mut mcap = mcap::WriteOptions::new()
            .profile(layout::PROFILE)
            .library(concat!("servo-record ", env!("CARGO_PKG_VERSION")))
            .compression(None)
            .use_chunks(false)
            .create(out)?;
        let twist_schema = mcap.add_schema(
            "geometry_msgs/msg/TwistStamped",
            "ros2msg",
            layout::TWIST_STAMPED_MSG.as_bytes(),
        )?;
        let channels = Channels {
            config: json_channel::<SessionConfig, W>(&mut mcap, layout::CONFIG)?,
            estimates: json_channel::<Estimates, W>(&mut mcap, layout::ESTIMATES)?,
            interruption: json_channel::<Interruption, W>(&mut mcap, layout::INTERRUPTION)?,
            measurement: json_channel::<Measurement, W>(&mut mcap, layout::MEASUREMENT)?,
            result: json_channel::<StepResult, W>(&mut mcap, layout::RESULT)?,
            twist: mcap.add_channel(twist_schema, layout::TWIST, "cdr", &BTreeMap::new())?,
            setpoint: json_channel::<Setpoint, W>(&mut mcap, layout::SETPOINT)?,
            reset: json_channel::<Reset, W>(&mut mcap, layout::RESET)?,
            dropped: json_channel::<Dropped, W>(&mut mcap, layout::DROPPED)?,
            truth: None,
            image: None,
            image_raw: None,
            annotations: None,
        };
        let frame_id = config
            .ros2
            .as_ref()
            .map_or(layout::DEFAULT_FRAME, |r| r.frame_id.as_str())
            .to_string();
        let mut writer = Self {
            mcap,
            channels,
            sequence: 0,
            frame_id,
            desired: config.setpoint.clone().unwrap_or_default(),
            buf: Vec::with_capacity(1024),
        };
        writer.json(channels.config, log_time, config)?;
        Ok(writer)
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.sequence as u64
    }

    fn put(&mut self, channel: u16, log_time: u64) -> Result<(), WriteError> {
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time,
            publish_time: log_time,
        };
        self.mcap.write_to_known_channel(&header, &self.buf)?;
        self.sequence = self.sequence.wrapping_add(1);
        Ok(())
    }

    fn json<T: Serialize>(
        &mut self,
        channel: u16,
        log_time: u64,
        message: &T,
    ) -> Result<(), WriteError> {
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, message)?;
        self.put(channel, log_time)
    }

    /// The estimates the session starts from (inverse depths, 1/m), and the steps it had
    /// made before.
    pub fn estimates(
        &mut self,
        log_time: u64,
        inverse_depths: &[f64],
        steps: u64,
    ) -> Result<(), WriteError> {
        let message = Estimates {
            inverse_depths: inverse_depths.to_vec(),
            steps,
        };
        self.json(self.channels.estimates, log_time, &message)
    }

    /// A step: its interruption if any, the measurement, the result and the twist, all at
    /// the time the service received the measurement.
    pub fn step(&mut self, event: &StepEvent) -> Result<(), WriteError> {
        let t = event.received_ns;
        self.measurement(t, &event.measurement, event.interrupted)?;
        self.result(t, &event.result, event.measurement.stamp_ns)
    }

    /// A measurement, and before it its interruption if it came after one.
    pub fn measurement(
        &mut self,
        log_time: u64,
        m: &Measurement,
        interrupted: bool,
    ) -> Result<(), WriteError> {
        if interrupted {
            let message = Interruption { seq: m.seq };
            self.json(self.channels.interruption, log_time, &message)?;
        }
        self.json(self.channels.measurement, log_time, m)
    }

    /// A step's result, and its twist as a `TwistStamped` stamped with the robot's
    /// `stamp_ns` when it sent one (what a ROS 2 session publishes), else the log time.
    pub fn result(
        &mut self,
        log_time: u64,
        result: &StepResult,
        stamp_ns: Option<i64>,
    ) -> Result<(), WriteError> {
        self.json(self.channels.result, log_time, result)?;
        let stamp = stamp_ns.unwrap_or(log_time as i64);
        self.buf.clear();
        cdr::encode_twist(
            cdr::Time::from_nanos(stamp),
            &self.frame_id,
            &result.twist,
            &mut self.buf,
        );
        self.put(self.channels.twist, log_time)
    }

    pub fn setpoint(&mut self, log_time: u64, points: &[[f64; 2]]) -> Result<(), WriteError> {
        self.desired = points.to_vec();
        let message = Setpoint::points(points.to_vec());
        self.json(self.channels.setpoint, log_time, &message)
    }

    pub fn reset(&mut self, log_time: u64) -> Result<(), WriteError> {
        self.json(self.channels.reset, log_time, &Reset {})
    }

    /// The recording lost `events` events here.
    pub fn dropped(&mut self, log_time: u64, events: u64) -> Result<(), WriteError> {
        self.json(self.channels.dropped, log_time, &Dropped { events })
    }

    /// The camera frame a step was made from, before the step: a `foxglove.CompressedImage`
    /// (JPEG, PNG) or `foxglove.RawImage`, and the points found in it (`points`, the
    /// measurement's) and the set-point as `foxglove.ImageAnnotations`, so that Foxglove
    /// draws them on the frame.
    pub fn frame(
        &mut self,
        log_time: u64,
        header: &FrameHeader,
        image: &[u8],
        points: &[Option<[f64; 2]>],
    ) -> Result<(), WriteError> {
        let timestamp =
            FoxgloveTime::from_nanos(header.stamp_ns.map_or(log_time, |s| s.max(0) as u64));
        let data = base64::engine::general_purpose::STANDARD.encode(image);
        let frame_id = self.frame_id.clone();
        if header.encoding.is_raw() {
            let channel = self.foxglove_channel(1, layout::IMAGE_RAW)?;
            let bytes_per_pixel = if header.encoding == ImageEncoding::Mono8 {
                1
            } else {
                3
            };
            let message = RawImage {
                timestamp,
                frame_id,
                width: header.width,
                height: header.height,
                encoding: header.encoding.name().into(),
                step: if header.stride == 0 {
                    header.width * bytes_per_pixel
                } else {
                    header.stride
                },
                data,
            };
            self.json(channel, log_time, &message)?;
        } else {
            let channel = self.foxglove_channel(0, layout::IMAGE)?;
            let message = CompressedImage {
                timestamp,
                frame_id,
                data,
                format: header.encoding.name().into(),
            };
            self.json(channel, log_time, &message)?;
        }
        // Foxglove's image coordinates start at the corner of the first pixel, ours at its
        // centre.
        let corner = |p: &[f64; 2]| Point2 {
            x: p[0] + 0.5,
            y: p[1] + 0.5,
        };
        let points_of = |points: Vec<Point2>, color: Color| PointsAnnotation {
            timestamp,
            kind: 1,
            points,
            outline_color: color,
            outline_colors: Vec::new(),
            fill_color: color,
            thickness: 6.0,
        };
        let found = points.iter().flatten().map(corner).collect();
        let desired = self.desired.iter().map(corner).collect();
        let message = ImageAnnotations {
            circles: Vec::new(),
            points: vec![
                points_of(
                    found,
                    Color {
                        r: 0.1,
                        g: 0.8,
                        b: 0.2,
                        a: 1.0,
                    },
                ),
                points_of(
                    desired,
                    Color {
                        r: 0.9,
                        g: 0.1,
                        b: 0.1,
                        a: 1.0,
                    },
                ),
            ],
            texts: Vec::new(),
        };
        let channel = self.foxglove_channel(2, layout::ANNOTATIONS)?;
        self.json(channel, log_time, &message)
    }

    /// The channel of Foxglove schema `k` ([`layout::FOXGLOVE_SCHEMAS`]) on `topic`, made
    /// the first time.
    fn foxglove_channel(&mut self, k: usize, topic: &str) -> Result<u16, WriteError> {
        let slot = match k {
            0 => &mut self.channels.image,
            1 => &mut self.channels.image_raw,
            _ => &mut self.channels.annotations,
        };
        if let Some(c) = *slot {
            return Ok(c);
        }
        let (name, schema) = layout::FOXGLOVE_SCHEMAS[k];
        let schema = self
            .mcap
            .add_schema(name, "jsonschema", schema.as_bytes())?;
        let channel = self
            .mcap
            .add_channel(schema, topic, "json", &BTreeMap::new())?;
        *slot = Some(channel);
        Ok(channel)
    }

    /// What a simulated robot knew at a step.
    pub fn truth(&mut self, log_time: u64, truth: &Truth) -> Result<(), WriteError> {
        let channel = match self.channels.truth {
            Some(c) => c,
            None => {
                let c = json_channel::<Truth, W>(&mut self.mcap, layout::TRUTH)?;
                self.channels.truth = Some(c);
                c
            }
        };
        self.json(channel, log_time, truth)
    }

    /// Buffered bytes out to the underlying writer.
    pub fn flush(&mut self) -> Result<(), WriteError> {
        Ok(self.mcap.flush()?)
    }

    /// Writes the summary and the footer, and gives the underlying writer back.
    pub fn finish(mut self) -> Result<W, WriteError> {
        self.mcap.finish()?;
        Ok(self.mcap.into_inner())
    }
}
