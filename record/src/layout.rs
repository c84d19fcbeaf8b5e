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
