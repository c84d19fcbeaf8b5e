//! The channels of a recording: one topic for each kind of thing that happens to a session,
//! JSON on every channel but the ROS 2 twist. Log times are the service's receive times, ns
//! since the Unix epoch.
//!
//! | topic | message | when |
//! |---|---|---|
//! | `/servo/config` | `SessionConfig` | first, once |
//! | `/servo/estimates` | [`Estimates`] | the estimates at the start, when they may not be the initial ones |
//! | `/servo/interruption` | [`Interruption`] | before a measurement that came after an interruption |
//! | `/servo/measurement` | `Measurement` | every measurement, as received |
//! | `/servo/result` | `StepResult` | every step, refused ones too |
//! | `/servo/twist` | `geometry_msgs/msg/TwistStamped` (CDR) | every step |
//! | `/servo/setpoint` | `Setpoint` | every new set-point |
//! | `/servo/reset` | `{}` | every reset of the estimates |
//! | `/servo/dropped` | [`Dropped`] | where the recording lost events (a slow writer) |
//! | `/servo/image` | `foxglove.CompressedImage` ([`CompressedImage`]) or, for raw pixels, `/servo/image_raw`, `foxglove.RawImage` ([`RawImage`]) | the frame of each step made from a camera frame, just before its measurement |
//! | `/servo/annotations` | `foxglove.ImageAnnotations` ([`ImageAnnotations`]) | with each frame: the points found (green) and the set-point (red) |
//! | `/sim/truth` | [`Truth`] | every step of `sim-robot` |

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

pub const CONFIG: &str = "/servo/config";
pub const ESTIMATES: &str = "/servo/estimates";
pub const INTERRUPTION: &str = "/servo/interruption";
pub const MEASUREMENT: &str = "/servo/measurement";
pub const RESULT: &str = "/servo/result";
pub const TWIST: &str = "/servo/twist";
pub const SETPOINT: &str = "/servo/setpoint";
pub const RESET: &str = "/servo/reset";
pub const DROPPED: &str = "/servo/dropped";
pub const TRUTH: &str = "/sim/truth";
pub const IMAGE: &str = "/servo/image";
pub const IMAGE_RAW: &str = "/servo/image_raw";
pub const ANNOTATIONS: &str = "/servo/annotations";

/// The file's MCAP profile: none of the well-known ones, since most channels are JSON.
pub const PROFILE: &str = "";

/// The twist's frame when the session names none (its ROS 2 `frame_id` otherwise).
pub const DEFAULT_FRAME: &str = "camera";

/// The depth estimates a recording starts from, when they may not be the law's initial
/// ones (a session restored after a restart, or one that had stepped already).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Estimates {
    /// The law's inverse depth of each point, 1/m, exactly as it holds them.
    pub inverse_depths: Vec<f64>,
    /// Steps the session had made before the recording began.
    pub steps: u64,
}

/// The measurement that follows came after an interruption: the law did not carry its
/// previous sample over.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct Interruption {
    /// The measurement's `seq`.
    pub seq: u64,
}

/// The recording lost this many events here: its writer fell behind the session.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct Dropped {
    pub events: u64,
}

/// What a simulated robot knows and a real one does not.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Truth {
    /// The measurement's `seq`.
    pub seq: u64,
    /// The arm's joint angles, rad.
    pub joints: Vec<f64>,
    /// The true depth of each point, m; `null` where behind the camera.
    pub depths: Vec<Option<f64>>,
}

/// An empty JSON object, the body of a reset.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
pub struct Reset {}

/// `geometry_msgs/msg/TwistStamped` in the `ros2msg` schema encoding: the message's
/// definition, then each type it uses.
pub const TWIST_STAMPED_MSG: &str = "\
std_msgs/Header header
Twist twist
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Twist
Vector3  linear
Vector3  angular
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
";

/// Foxglove's time: seconds and nanoseconds since the Unix epoch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FoxgloveTime {
    pub sec: u32,
    pub nsec: u32,
}

impl FoxgloveTime {
    pub fn from_nanos(ns: u64) -> Self {
        Self {
            sec: (ns / 1_000_000_000).min(u32::MAX as u64) as u32,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

/// `foxglove.CompressedImage` in JSON: a JPEG or PNG file, base64.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CompressedImage {
    pub timestamp: FoxgloveTime,
    pub frame_id: String,
    /// The file, base64.
    pub data: String,
    /// `jpeg` or `png`.
    pub format: String,
}

/// `foxglove.RawImage` in JSON: raw pixels, base64.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RawImage {
    pub timestamp: FoxgloveTime,
    pub frame_id: String,
    pub width: u32,
    pub height: u32,
    /// `mono8`, `rgb8` or `bgr8`.
    pub encoding: String,
    /// Bytes a row takes.
    pub step: u32,
    /// The pixels, base64.
    pub data: String,
}

/// `foxglove.Color`, components 0 to 1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Color {
    pub r: f64,
    pub g: f64,
    pub b: f64,
    pub a: f64,
}

/// `foxglove.Point2`: image coordinates with the origin at the top-left corner of the
/// top-left pixel (half a pixel from ours, whose pixel centres are at integers).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Point2 {
    pub x: f64,
    pub y: f64,
}

/// `foxglove.PointsAnnotation` of type `POINTS` (1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointsAnnotation {
    pub timestamp: FoxgloveTime,
    #[serde(rename = "type")]
    pub kind: u8,
    pub points: Vec<Point2>,
    pub outline_color: Color,
    pub outline_colors: Vec<Color>,
    pub fill_color: Color,
    pub thickness: f64,
}

/// `foxglove.ImageAnnotations`, points only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageAnnotations {
    pub circles: Vec<serde_json::Value>,
    pub points: Vec<PointsAnnotation>,
    pub texts: Vec<serde_json::Value>,
}

/// The JSON Schema of each Foxglove message, as Foxglove names it; written for these
/// files (Foxglove picks its panels by the schema's name).
pub const FOXGLOVE_SCHEMAS: [(&str, &str); 3] = [
    (
        "foxglove.CompressedImage",
        r#"{"type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"frame_id":{"type":"string"},"data":{"type":"string","contentEncoding":"base64"},"format":{"type":"string"}}}"#,
    ),
    (
        "foxglove.RawImage",
        r#"{"type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"frame_id":{"type":"string"},"width":{"type":"integer"},"height":{"type":"integer"},"encoding":{"type":"string"},"step":{"type":"integer"},"data":{"type":"string","contentEncoding":"base64"}}}"#,
    ),
    (
        "foxglove.ImageAnnotations",
        r#"{"type":"object","properties":{"circles":{"type":"array"},"points":{"type":"array","items":{"type":"object","properties":{"timestamp":{"type":"object"},"type":{"type":"integer"},"points":{"type":"array","items":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"}}}},"outline_color":{"type":"object"},"outline_colors":{"type":"array"},"fill_color":{"type":"object"},"thickness":{"type":"number"}}}},"texts":{"type":"array"}}}"#,
    ),
];
