//! A session's configuration, with the documented defaults. Every field but `camera` and
//! `points` may be left out.

use crate::messages::{Pose, TwistFrame};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// The camera: pinhole intrinsics, pixels, and the lens's distortion. Pixel coordinates
/// put pixel centres at integers (OpenCV's and ROS `CameraInfo`'s convention: the top-left
/// pixel is centred at `(0, 0)`), and so do `cx` and `cy`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    /// Focal length along `u`, px (the paper's `f`).
    pub fx: f64,
    /// Focal length along `v`, px.
    pub fy: f64,
    /// Principal point, `u`, px.
    pub cx: f64,
    /// Principal point, `v`, px.
    pub cy: f64,
    /// The lens's distortion, when it has any worth undoing: every point, measured or
    /// set, is undistorted before the law sees it. None by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distortion: Option<Distortion>,
}

impl Camera {
    /// A camera without lens distortion.
    pub const fn pinhole(fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self {
            fx,
            fy,
            cx,
            cy,
            distortion: None,
        }
    }
}

/// Lens distortion in OpenCV's radial-tangential model (ROS's `plumb_bob`), its
/// coefficients in OpenCV's order `k1, k2, p1, p2, k3`, as a calibration gives them; each
/// 0 by default.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct Distortion {
    /// Radial, `r^2`.
    pub k1: f64,
    /// Radial, `r^4`.
    pub k2: f64,
    /// Tangential.
    pub p1: f64,
    /// Tangential.
    pub p2: f64,
    /// Radial, `r^6`.
    pub k3: f64,
}

/// Where a session's points come from, when the service finds them itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Features {
    /// AprilTags in camera frames sent to the session (`POST .../images`, the zenoh key
    /// `.../image`, a ROS 2 camera): each tag gives its four corners, top-left,
    /// top-right, bottom-right and bottom-left as printed, then its centre with `centres`,
    /// tag after tag in the order given.
    Apriltag(AprilTagFeatures),
}

/// The tags a session servoes on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AprilTagFeatures {
    /// The tag family. Default `36h11`, the only one read so far.
    #[serde(default = "default_family")]
    pub family: String,
    /// The tags, in the order their points take.
    pub tags: Vec<TagConfig>,
    /// A fifth point per tag: its centre. Default false.
    #[serde(default)]
    pub centres: bool,
    /// Refine each tag's corners by fitting the whole tag (`true`, the default: about a
    /// millisecond a tag), or by fitting its outer edges alone.
    #[serde(default = "default_fit_pattern")]
    pub fit_pattern: bool,
    /// Start each point's depth estimate from its tag's pose in the first frame that shows
    /// the tag after the session starts or is reset (its size, the camera and the corners
    /// give it), for the laws that estimate depths. Default true.
    #[serde(default = "default_seed_depths")]
    pub seed_depths: bool,
}

impl AprilTagFeatures {
    /// The points these tags give a session.
    pub fn points(&self) -> usize {
        self.tags.len() * if self.centres { 5 } else { 4 }
    }
}

/// One tag of a session.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TagConfig {
    /// Its id in the family.
    pub id: u32,
    /// The side of its black square, m (what its pose and its depths are measured by).
    pub size: f64,
}

fn default_family() -> String {
    "36h11".into()
}

fn default_fit_pattern() -> bool {
    true
}

fn default_seed_depths() -> bool {
    true
}

/// Where the fixed-depth law evaluates the interaction matrix.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum InteractionAt {
    /// At the current points (ViSP's CURRENT).
    #[default]
    Current,
    /// At the desired points (DESIRED).
    Desired,
    /// The mean of the two matrices (MEAN).
    Mean,
}

/// What the adaptive law uses for `p(k+1) - p(k)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum FlowDifference {
    /// Causal: the update for `theta(k+1)` runs when `p(k+1)` arrives.
    #[default]
    Forward,
    /// The paper's experiment: `p(k) - p(k-1)`.
    Lagged,
}

/// The control law of a session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum LawConfig {
    /// Eq. (5): every measurement carries the depth of each visible point.
    KnownDepth,
    /// Eq. (9)-(10): depths estimated on line.
    Adaptive(AdaptiveConfig),
    /// Eq. (5) with depths from a Kalman observer per point (ours, not the paper's).
    Observer(ObserverLawConfig),
    /// Classical IBVS with one constant depth guess (metres).
    FixedDepth {
        /// The depth assumed for every point, m.
        depth: f64,
        /// Where `G` is evaluated. Default `current`.
        #[serde(default)]
        at: InteractionAt,
    },
}

impl Default for LawConfig {
    /// The depth observer: over `sim-robot eval`'s starts it converges as often as the
    /// known-depth law and about as fast, where the paper's law and the fixed-depth laws
    /// fail on some (docs/control-law.md, "Every law on the same starts").
    fn default() -> Self {
        LawConfig::Observer(ObserverLawConfig::default())
    }
}

impl LawConfig {
    /// The law's `kind` as written in the configuration, e.g. `"adaptive"`.
    pub fn kind(&self) -> &'static str {
        match self {
            LawConfig::KnownDepth => "known_depth",
            LawConfig::Adaptive(_) => "adaptive",
            LawConfig::Observer(_) => "observer",
            LawConfig::FixedDepth { .. } => "fixed_depth",
        }
    }
}

/// Gains and bounds of the depth adaptation (eq. 9-10). Units: pixels, metres, seconds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct AdaptiveConfig {
    /// `gamma1`, 1/(m px^2). Default 1e-5.
    pub gamma1: f64,
    /// `gamma2`, 1/s. Default 2e5. The prediction term is stable while
    /// `gamma1 gamma2 T |C_i u_T|^2 < 2`; the step scales it back to 1 where it would pass.
    pub gamma2: f64,
    /// Initial depth of every point, m. Default 0.5.
    pub initial_depth: f64,
    /// Initial depth per point (overrides `initial_depth`), m.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub initial_depths: Option<Vec<f64>>,
    /// Nearest depth an estimate may take, m. Default 0.05.
    pub z_min: f64,
    /// Farthest depth an estimate may take, m. Default 10.
    pub z_max: f64,
    /// Freeze every estimate while `|u_T|` is below this, m/s. Default 5e-4.
    pub freeze_below: f64,
    /// Leave out a point whose `|C_i u_T|` is below this, px per sample. Default 1e-3.
    pub min_flow: f64,
    /// Default `forward` (causal).
    pub difference: FlowDifference,
}

impl Default for AdaptiveConfig {
    fn default() -> Self {
        Self {
            gamma1: 1e-5,
            gamma2: 2e5,
            initial_depth: 0.5,
            initial_depths: None,
            z_min: 0.05,
            z_max: 10.0,
            freeze_below: 5e-4,
            min_flow: 1e-3,
            difference: FlowDifference::Forward,
        }
    }
}

/// The depth observer's noise model, prior and bounds. Units: pixels, metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct ObserverLawConfig {
    /// Standard deviation of each measured pixel coordinate, px; the convergence test
    /// allows for it. Default 0.5.
    pub pixel_noise: f64,
    /// Relative error of the twist that moved the camera (the measured one when the
    /// measurements carry it, the commanded one otherwise), a fraction. Default 0.1.
    pub velocity_noise: f64,
    /// Initial depth of every point, m. Default 0.5.
    pub initial_depth: f64,
    /// Initial depth per point (overrides `initial_depth`), m.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub initial_depths: Option<Vec<f64>>,
    /// Standard deviation of every initial depth, m. Default: each initial depth itself.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub initial_depth_std: Option<f64>,
    /// Nearest depth an estimate may take, m. Default 0.05.
    pub z_min: f64,
    /// Farthest depth an estimate may take, m. Default 10.
    pub z_max: f64,
    /// Report the estimates frozen while `|u_T|` is below this, m/s. Default 5e-4.
    pub freeze_below: f64,
}

impl Default for ObserverLawConfig {
    fn default() -> Self {
        Self {
            pixel_noise: 0.5,
            velocity_noise: 0.1,
            initial_depth: 0.5,
            initial_depths: None,
            initial_depth_std: None,
            z_min: 0.05,
            z_max: 10.0,
            freeze_below: 5e-4,
        }
    }
}

/// Maximum camera speeds, scaled as a whole to respect both; and, when given, how fast the
/// twist may change (docs/control-law.md, "Motion shaping").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct Limits {
    /// m/s. Default 0.1.
    pub max_linear: f64,
    /// rad/s. Default 0.5.
    pub max_angular: f64,
    /// The most the twist may change per second: `linear` m/s^2, `angular` rad/s^2. None by
    /// default (each twist is commanded as computed).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub acceleration: Option<RateLimits>,
    /// The most the acceleration may change per second: `linear` m/s^3, `angular` rad/s^3;
    /// only with `acceleration`. None by default.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub jerk: Option<RateLimits>,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_linear: 0.1,
            max_angular: 0.5,
            acceleration: None,
            jerk: None,
        }
    }
}

/// A bound on a rate of the twist, for its linear and its angular part; both finite and
/// positive.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RateLimits {
    /// Of the linear part: m/s^2 for an acceleration, m/s^3 for a jerk.
    pub linear: f64,
    /// Of the angular part: rad/s^2 for an acceleration, rad/s^3 for a jerk.
    pub angular: f64,
}

/// One of the six components of a camera twist (camera frame, z along the optical axis).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Axis {
    /// Translation along x (right in the image).
    LinearX,
    /// Translation along y (down in the image).
    LinearY,
    /// Translation along the optical axis.
    LinearZ,
    /// Rotation about x (tilt).
    AngularX,
    /// Rotation about y (pan).
    AngularY,
    /// Rotation about the optical axis.
    AngularZ,
}

impl Axis {
    /// The six, in the order of a twist's components.
    pub const ALL: [Axis; 6] = [
        Axis::LinearX,
        Axis::LinearY,
        Axis::LinearZ,
        Axis::AngularX,
        Axis::AngularY,
        Axis::AngularZ,
    ];

    /// Its index in `[v_x, v_y, v_z, w_x, w_y, w_z]`.
    pub fn index(self) -> usize {
        self as usize
    }
}

fn all_axes() -> Vec<Axis> {
    Axis::ALL.to_vec()
}

fn is_all_axes(axes: &[Axis]) -> bool {
    axes == Axis::ALL
}

/// Condition-number thresholds of `G_d`: full speed below `slow`, linearly slower up to
/// `halt`, zero twist at or above it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct Singularity {
    /// Default 1e4.
    pub slow: f64,
    /// Default 1e5.
    pub halt: f64,
}

impl Default for Singularity {
    fn default() -> Self {
        Self {
            slow: 1e4,
            halt: 1e5,
        }
    }
}

/// The adaptive gain `lambda(e)` on the RMS image error `e` (px):
/// `(at_zero - at_infinity) exp(-(slope_at_zero / (at_zero - at_infinity)) e) + at_infinity`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AdaptiveGainConfig {
    /// `lambda(0)`, the gain at the goal: below 2.
    pub at_zero: f64,
    /// `lambda(inf)`, the gain far from it: above 0, at most `at_zero`.
    pub at_infinity: f64,
    /// How fast the gain falls from `at_zero`, per px of RMS error (`lambda'(0) =
    /// -slope_at_zero`): at least 0.
    pub slope_at_zero: f64,
}

/// Everything that defines a session. `camera` and `points` are required.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SessionConfig {
    /// The session id (1-64 of `A-Z a-z 0-9 - _ .`); generated when left out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<String>,
    /// The camera's intrinsics.
    pub camera: Camera,
    /// Number of image points, 4 to 256. May be left out when `features` gives them (it
    /// is then filled in); given with `features`, it must be theirs.
    #[serde(default)]
    pub points: usize,
    /// Sample period `T`, s. Default 0.08 (12.5 Hz).
    #[serde(default = "default_period")]
    pub period: f64,
    /// Control gain `sigma`, in (0, 2). Default 0.1.
    #[serde(default = "default_sigma")]
    pub sigma: f64,
    /// A gain that adapts to the image error, in place of `sigma`: large near the goal,
    /// small far from it (docs/control-law.md, "The gain"). None by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adaptive_gain: Option<AdaptiveGainConfig>,
    /// Default: the observer with its defaults.
    #[serde(default)]
    pub law: LawConfig,
    /// Velocity limits of the twist, and its acceleration and jerk limits.
    #[serde(default)]
    pub limits: Limits,
    /// The camera axes the robot can move, each once; the law is solved on these alone and
    /// the others stay zero. Default all six.
    #[serde(default = "all_axes", skip_serializing_if = "is_all_axes")]
    pub axes: Vec<Axis>,
    /// The camera's optical frame in the tool's frame (flange or tool centre point): the
    /// hand-eye calibration, for twists in the `tool` or `base` frame. Identity when left
    /// out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hand_eye: Option<Pose>,
    /// The frame of the twists the session sends: `camera`, `tool` or `base`
    /// (docs/protocol.md, "Frames"); `base` needs the tool's pose in every measurement.
    /// The velocity limits bound the speed of that frame's origin. Default `camera`.
    #[serde(default, skip_serializing_if = "TwistFrame::is_camera")]
    pub twist_frame: TwistFrame,
    /// The frame of the measured `velocity` in measurements; default `twist_frame`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity_frame: Option<TwistFrame>,
    /// Where the twist slows down and halts near singularity.
    #[serde(default)]
    pub singularity: Singularity,
    /// Hold each twist for this many samples (actuation delay `d` -> `d + 1`). Default 1.
    #[serde(default = "default_hold")]
    pub hold_samples: u32,
    /// Time from a measurement to the moment the robot applies its twist, s; shorter than
    /// `period * hold_samples`. The adaptation then credits each displacement to the twists
    /// that really acted over it. Default 0.
    #[serde(default)]
    pub actuation_delay: f64,
    /// Low-pass filter on the points, `p_f = a p_f + (1 - a) p`, `a` in [0, 1). Default 0 (off).
    #[serde(default)]
    pub filter_alpha: f64,
    /// A session that gets no measurement for this long is stale, s. Default 0.5.
    #[serde(default = "default_watchdog")]
    pub watchdog: f64,
    /// RMS image error below which the status is `converged`, px; for the observer, judged
    /// allowing for its `pixel_noise` (docs/control-law.md, "Convergence under noise").
    /// Default 0.5.
    #[serde(default = "default_tolerance")]
    pub convergence_tolerance: f64,
    /// How many steps the history keeps. Default 256, at most 10000.
    #[serde(default = "default_history")]
    pub history: usize,
    /// The desired image points, px; may also be set later.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub setpoint: Option<Vec<[f64; 2]>>,
    /// Also speak ROS 2 on rmw_zenoh's keys (docs/ros2.md); off when left out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ros2: Option<Ros2Config>,
    /// Record the session to an MCAP file in the service's recording folder
    /// (docs/recording.md). Default false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub record: bool,
    /// Points found by the service in camera frames (AprilTags); without it, robots send
    /// the points themselves.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub features: Option<Features>,
}

/// Which rmw_zenoh a ROS 2 peer runs: Humble's has no type hashes in its keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Ros2Distro {
    /// Humble (rmw_zenoh_cpp 0.1.x).
    Humble,
    /// Jazzy, Kilted and Rolling: keys carry the type's RIHS01 hash.
    #[default]
    Jazzy,
}

/// A session as a ROS 2 node on rmw_zenoh: its twists published as
/// `geometry_msgs/msg/TwistStamped` on `twist_topic`, and, with `features_topic`, its
/// measurements taken from `geometry_msgs/msg/PolygonStamped`, with `image_topic` its camera
/// frames from `sensor_msgs/msg/Image` or `CompressedImage`. Names follow ROS 2's rules;
/// topics are absolute.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Ros2Config {
    /// `ROS_DOMAIN_ID`, 0 to 232. Default 0.
    #[serde(default)]
    pub domain_id: u32,
    /// Default `jazzy` (also right for Kilted and Rolling).
    #[serde(default)]
    pub distro: Ros2Distro,
    /// The node's name, e.g. `visual_servo`.
    pub node: String,
    /// The node's namespace. Default `/`.
    #[serde(default = "root_namespace")]
    pub namespace: String,
    /// Where the twists go, e.g. `/servo_node/delta_twist_cmds` (MoveIt Servo's input).
    pub twist_topic: String,
    /// The camera's optical frame in the robot's TF tree: the twist's `frame_id` when the
    /// session's `twist_frame` is `camera`.
    pub frame_id: String,
    /// The tool's frame in the TF tree (e.g. `tool0`): the twist's `frame_id` when
    /// `twist_frame` is `tool`, and then required.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tool_frame_id: Option<String>,
    /// The robot's base frame in the TF tree (e.g. `base_link`): the twist's `frame_id`
    /// when `twist_frame` is `base`, and then required.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base_frame_id: Option<String>,
    /// Where image points come from, if anywhere.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub features_topic: Option<String>,
    /// Where camera frames come from, if anywhere (the session finds its points in them,
    /// so it needs `features`): `sensor_msgs/msg/Image` (mono8, rgb8, bgr8), or with
    /// `compressed`, `sensor_msgs/msg/CompressedImage` (JPEG, PNG).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_topic: Option<String>,
    /// `image_topic` carries `sensor_msgs/msg/CompressedImage`. Default false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub compressed: bool,
    /// Where the camera's calibration comes from, if anywhere: each
    /// `sensor_msgs/msg/CameraInfo` that differs from the session's `camera` replaces it
    /// (intrinsics and plumb_bob distortion), the set-point and the estimates kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_info_topic: Option<String>,
}

impl Ros2Config {
    /// The `frame_id` of twists in `frame`: `frame_id`, `tool_frame_id` or `base_frame_id`
    /// (`None` when that one is not given).
    pub fn frame_id_for(&self, frame: TwistFrame) -> Option<&str> {
        match frame {
            TwistFrame::Camera => Some(&self.frame_id),
            TwistFrame::Tool => self.tool_frame_id.as_deref(),
            TwistFrame::Base => self.base_frame_id.as_deref(),
        }
    }
}

fn root_namespace() -> String {
    "/".to_string()
}

/// Largest history a session may keep.
pub const MAX_HISTORY: usize = 10_000;

fn default_period() -> f64 {
    0.08
}
fn default_sigma() -> f64 {
    0.1
}
fn default_hold() -> u32 {
    1
}
fn default_watchdog() -> f64 {
    0.5
}
fn default_tolerance() -> f64 {
    0.5
}
fn default_history() -> usize {
    256
}

impl SessionConfig {
    /// A configuration with every default, for `points` points seen through `camera`.
    pub fn new(camera: Camera, points: usize) -> Self {
        Self {
            id: None,
            camera,
            points,
            period: default_period(),
            sigma: default_sigma(),
            adaptive_gain: None,
            law: LawConfig::default(),
            limits: Limits::default(),
            axes: all_axes(),
            hand_eye: None,
            twist_frame: TwistFrame::Camera,
            velocity_frame: None,
            singularity: Singularity::default(),
            hold_samples: default_hold(),
            actuation_delay: 0.0,
            filter_alpha: 0.0,
            watchdog: default_watchdog(),
            convergence_tolerance: default_tolerance(),
            history: default_history(),
            setpoint: None,
            ros2: None,
            record: false,
            features: None,
        }
    }

    /// The frame the measured velocity comes in: `velocity_frame`, else `twist_frame`.
    pub fn velocity_frame(&self) -> TwistFrame {
        self.velocity_frame.unwrap_or(self.twist_frame)
    }

    /// Whether measurements must carry the tool's pose: something is in the base frame.
    pub fn needs_tool_pose(&self) -> bool {
        self.twist_frame == TwistFrame::Base || self.velocity_frame() == TwistFrame::Base
    }

    /// The point count: `points`, or what `features` give when it is left out (0). `Err`
    /// with why when the two disagree.
    pub fn derived_points(&self) -> Result<usize, String> {
        match &self.features {
            None => Ok(self.points),
            Some(Features::Apriltag(tags)) => {
                let n = tags.points();
                if self.points != 0 && self.points != n {
                    return Err(format!(
                        "points is {} but the features give {n} ({} tags, {} points each)",
                        self.points,
                        tags.tags.len(),
                        if tags.centres { 5 } else { 4 }
                    ));
                }
                Ok(n)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimal_config_takes_every_default() {
        let c: SessionConfig = serde_json::from_str(
            r#"{"camera": {"fx": 800, "fy": 800, "cx": 320, "cy": 240}, "points": 12}"#,
        )
        .unwrap();
        let camera = Camera::pinhole(800.0, 800.0, 320.0, 240.0);
        assert_eq!(c, SessionConfig::new(camera, 12));
        let round: SessionConfig =
            serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(round, c);
    }

    #[test]
    fn tags_give_the_point_count_and_a_given_count_must_be_theirs() {
        let c: SessionConfig = serde_json::from_str(
            r#"{"camera": {"fx": 600, "fy": 600, "cx": 319.5, "cy": 239.5,
                           "distortion": {"k1": -0.2, "p2": 1e-3}},
                "features": {"kind": "apriltag", "tags": [{"id": 7, "size": 0.05}, {"id": 3, "size": 0.05}]}}"#,
        )
        .unwrap();
        assert_eq!(c.points, 0);
        assert_eq!(c.derived_points(), Ok(8));
        let d = c.camera.distortion.unwrap();
        assert_eq!((d.k1, d.k2, d.p2), (-0.2, 0.0, 1e-3));
        let Some(Features::Apriltag(t)) = &c.features else {
            panic!("{:?}", c.features);
        };
        assert_eq!(
            (t.family.as_str(), t.centres, t.fit_pattern),
            ("36h11", false, true)
        );
        let with_centres: SessionConfig = serde_json::from_str(
            r#"{"camera": {"fx": 600, "fy": 600, "cx": 319.5, "cy": 239.5}, "points": 8,
                "features": {"kind": "apriltag", "centres": true, "tags": [{"id": 7, "size": 0.05}]}}"#,
        )
        .unwrap();
        let refused = with_centres.derived_points().unwrap_err();
        assert!(
            refused.contains("points is 8") && refused.contains("give 5"),
            "{refused}"
        );
        assert!(
            serde_json::from_str::<Features>(r#"{"kind": "apriltag", "tags": [], "size": 1}"#)
                .is_err()
        );
    }

    #[test]
    fn laws_are_tagged_and_unknown_fields_refused() {
        let law: LawConfig =
            serde_json::from_str(r#"{"kind": "fixed_depth", "depth": 0.4}"#).unwrap();
        assert_eq!(
            law,
            LawConfig::FixedDepth {
                depth: 0.4,
                at: InteractionAt::Current
            }
        );
        let law: LawConfig =
            serde_json::from_str(r#"{"kind": "adaptive", "gamma2": 1e6}"#).unwrap();
        match law {
            LawConfig::Adaptive(a) => assert_eq!((a.gamma1, a.gamma2), (1e-5, 1e6)),
            other => panic!("{other:?}"),
        }
        assert!(serde_json::from_str::<LawConfig>(r#"{"kind": "adaptive", "gamma": 1}"#).is_err());
        assert!(serde_json::from_str::<LawConfig>(r#"{"kind": "magic"}"#).is_err());
    }
}
