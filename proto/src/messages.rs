//! Measurements in, step results out, and what the service reports about its sessions.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::config::SessionConfig;

/// What the camera saw at one sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Measurement {
    /// Sample number: +1 per sample. A jump is a gap; a repeat is refused.
    pub seq: u64,
    /// One entry per session point, pixels `[u, v]`; `null` for a point out of view.
    #[schema(value_type = Vec<Option<Vec<f64>>>)]
    pub points: Vec<Option<[f64; 2]>>,
    /// Depth of each point (m), for the `known_depth` law; `null` for a point out of view.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depths: Option<Vec<Option<f64>>>,
    /// The twist the robot measured over the period that ended with this sample, in the
    /// session's `velocity_frame` (by default the frame of the twists it is sent). When
    /// given, the depth estimators use it instead of the twist the service commanded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity: Option<Twist>,
    /// When the image was taken, ns since the epoch of the robot's clock (ROS time for a ROS
    /// 2 robot). The service does not read it; a session that is a ROS 2 node stamps its
    /// twist with it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stamp_ns: Option<i64>,
    /// A depth for each point measured another way, to start its estimate from: the first
    /// prior a point gets after the session starts or is reset seeds its depth estimator
    /// (the observer takes the deviation too), which learns on from there; later priors are
    /// not read. `null` for a point without one. The service fills it from the tags' poses
    /// in a session's frames; a robot with a depth sensor may send it. JSON only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_priors: Option<Vec<Option<DepthPrior>>>,
    /// The tool's pose in the robot's base frame at this sample (forward kinematics), for a
    /// session that speaks in the `base` frame (`twist_frame` or `velocity_frame`), which
    /// refuses a measurement without it. Read by no other session.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tool_pose: Option<Pose>,
}

/// A point's depth measured another way, and how sure it is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct DepthPrior {
    /// m.
    pub depth: f64,
    /// Its standard deviation, m.
    pub std: f64,
}

/// The desired image points: given in pixels, every point present, or as the poses the
/// session's tags should have, from which the service works the pixels out. (A goal image,
/// the third way, is not JSON: see `PUT /v1/sessions/{id}/setpoint`.)
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Setpoint {
    /// The desired points, px (the camera's, through its lens, as measured ones are).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    #[schema(value_type = Vec<Vec<f64>>)]
    pub points: Vec<[f64; 2]>,
    /// Instead of `points`: where each of the session's tags should be, one goal per tag.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub tags: Vec<TagGoal>,
}

impl Setpoint {
    /// A set-point of desired points, px.
    pub fn points(points: Vec<[f64; 2]>) -> Self {
        Self {
            points,
            tags: Vec::new(),
        }
    }
}

/// Where one tag should be seen: square on to the camera at a distance (`distance`, with
/// `offset` and `roll_deg`), or at any pose (`pose`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TagGoal {
    /// The tag, one of the session's.
    pub id: u32,
    /// Its centre's distance along the optical axis, m, the tag facing the camera.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distance: Option<f64>,
    /// With `distance`: its centre's offset across the axis, m, x right and y down. Default 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub offset: Option<[f64; 2]>,
    /// With `distance`: its turn about the optical axis, degrees, from the camera's x toward
    /// its y (clockwise on the image). Default 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub roll_deg: Option<f64>,
    /// Instead of `distance`: the tag's frame in the camera frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<Pose>,
}

/// A frame in another, as ROS's `geometry_msgs/Pose`: for a tag, the tag's frame (origin at
/// its centre, x right and y down as printed, z into it) in the camera's optical frame; for
/// a hand-eye transform, the camera's optical frame in the tool's; for a tool pose, the
/// tool's frame in the robot's base frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    /// Its origin, m.
    pub position: [f64; 3],
    /// Its rotation, a unit quaternion `[x, y, z, w]`.
    pub orientation: [f64; 4],
}

/// A velocity twist: the linear velocity of a frame's origin and its angular velocity. The
/// service's twists are in the camera frame unless the session's `twist_frame` says
/// otherwise (a result says which in its `frame`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, ToSchema)]
pub struct Twist {
    /// m/s.
    pub linear: [f64; 3],
    /// rad/s.
    pub angular: [f64; 3],
}

impl Twist {
    /// No motion.
    pub const ZERO: Twist = Twist {
        linear: [0.0; 3],
        angular: [0.0; 3],
    };
}

/// The frame a twist is expressed in (docs/protocol.md, "Frames").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum TwistFrame {
    /// The camera's optical frame (x right, y down, z forward): the camera origin's
    /// velocity and the angular velocity, in the camera's axes.
    #[default]
    Camera,
    /// The tool's frame (the flange or tool centre point that the hand-eye transform is
    /// given in): the tool origin's velocity and the angular velocity, in the tool's axes.
    Tool,
    /// The robot's base frame: the tool origin's velocity and the angular velocity, in the
    /// base's axes (a UR's `speedL`, MoveIt Servo in its planning frame).
    Base,
}

impl TwistFrame {
    /// Every frame, in the order of its code in compact results.
    pub const ALL: [TwistFrame; 3] = [TwistFrame::Camera, TwistFrame::Tool, TwistFrame::Base];

    /// Its name on the wire.
    pub fn as_str(&self) -> &'static str {
        match self {
            TwistFrame::Camera => "camera",
            TwistFrame::Tool => "tool",
            TwistFrame::Base => "base",
        }
    }

    /// Whether it is the camera's frame (the default).
    pub fn is_camera(&self) -> bool {
        *self == TwistFrame::Camera
    }
}

/// Why a step produced the twist it did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum StepStatus {
    /// Servoing; estimates, if any, adapting.
    Tracking,
    /// The RMS image error is below the convergence tolerance.
    Converged,
    /// Depth estimates frozen: too little translation to observe depth.
    Frozen,
    /// A twist computed earlier is being held (actuation delay).
    Holding,
    /// `G_d` at or past the halt threshold: zero twist.
    Singular,
    /// Fewer than four visible points: zero twist.
    TooFewPoints,
    /// The measurement was refused (see `error`): zero twist, nothing changed.
    Rejected,
    /// Short of the goal, and for 25 steps in a row the law could act on almost none of
    /// the image error: settled on a wrong equilibrium, it will not reach the goal.
    Stalled,
}

impl StepStatus {
    /// Every status, in the order of their codes in the compact result.
    pub const ALL: [StepStatus; 8] = [
        StepStatus::Tracking,
        StepStatus::Converged,
        StepStatus::Frozen,
        StepStatus::Holding,
        StepStatus::Singular,
        StepStatus::TooFewPoints,
        StepStatus::Rejected,
        StepStatus::Stalled,
    ];
}

/// What the depth estimator did at a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum EstimatorStatus {
    /// Updated, with the prediction-error term.
    Updated,
    /// Updated with the tracking term only (after a gap, reset or new set-point).
    TrackingOnly,
    /// Every estimate held: too little translation to observe depth.
    Frozen,
    /// No update this step (no previous step, a halt, or a law without estimates).
    NotRun,
}

impl EstimatorStatus {
    /// Every status, in the order of their codes in the compact result.
    pub const ALL: [EstimatorStatus; 4] = [
        EstimatorStatus::Updated,
        EstimatorStatus::TrackingOnly,
        EstimatorStatus::Frozen,
        EstimatorStatus::NotRun,
    ];
}

/// The image error of a step, pixels.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, ToSchema)]
pub struct ImageError {
    /// `|p~|`, px.
    pub norm_px: f64,
    /// RMS of the per-point errors, px.
    pub rms_px: f64,
}

/// Why a request or a measurement was refused: the stable code every door reports (HTTP in
/// its error body, zenoh in a query's error reply and in a rejected step result), for
/// programs to act on. The message beside it is for people.
///
/// ```
/// use servo_proto::ErrorCode;
/// let code: ErrorCode = serde_json::from_str("\"unknown_session\"").unwrap();
/// assert_eq!(code, ErrorCode::UnknownSession);
/// assert_eq!(code.as_str(), "unknown_session");
/// // A code from a newer service reads as `Unknown` instead of failing.
/// let newer: ErrorCode = serde_json::from_str("\"quota_exceeded\"").unwrap();
/// assert_eq!(newer, ErrorCode::Unknown);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// The payload is not valid JSON, or not of the expected shape.
    BadJson,
    /// A compact payload whose bytes do not add up (`proto::compact`).
    BadCompact,
    /// A query's parameters cannot be read (HTTP query string, zenoh history payload).
    BadQuery,
    /// A measurement or set-point with values the session cannot take.
    InvalidInput,
    /// A configuration that cannot run (or an invalid session id).
    InvalidConfig,
    /// No session with that id.
    UnknownSession,
    /// A session with that id already exists.
    DuplicateSession,
    /// The request is larger than the service accepts.
    TooLarge,
    /// The request lacks valid credentials.
    Unauthorized,
    /// The credentials are valid but their role may not do this (a viewer token on a
    /// route that changes a session).
    Forbidden,
    /// A limit of the service (sessions, points) is reached.
    LimitReached,
    /// No such route or key.
    NotFound,
    /// The service failed (storage, encoding); the request may be retried.
    Internal,
    /// Another service on the zenoh network serves this session; the message says which
    /// (HTTP 421).
    ServedElsewhere,
    /// An image that cannot be read: truncated or corrupt JPEG or PNG, raw pixels that do
    /// not fill its dimensions, an unknown encoding (HTTP 400).
    BadImage,
    /// A frame the session's newer frame took the place of before it was looked at: a
    /// session keeps one frame waiting, the newest (HTTP 409).
    Superseded,
    /// Sessions are owned on a consensus store, and this service does not command the
    /// session now: its lease is not sure, or the session is not claimed yet (HTTP 503).
    /// Over zenoh such a measurement gets no answer at all.
    NotOwner,
    /// A code this version does not know (from a newer service).
    #[serde(other)]
    Unknown,
}

impl ErrorCode {
    /// Every code but [`ErrorCode::Unknown`].
    pub const ALL: [ErrorCode; 17] = [
        ErrorCode::BadJson,
        ErrorCode::BadCompact,
        ErrorCode::BadQuery,
        ErrorCode::InvalidInput,
        ErrorCode::InvalidConfig,
        ErrorCode::UnknownSession,
        ErrorCode::DuplicateSession,
        ErrorCode::TooLarge,
        ErrorCode::Unauthorized,
        ErrorCode::Forbidden,
        ErrorCode::LimitReached,
        ErrorCode::NotFound,
        ErrorCode::Internal,
        ErrorCode::ServedElsewhere,
        ErrorCode::BadImage,
        ErrorCode::Superseded,
        ErrorCode::NotOwner,
    ];

    /// The code as it is written on the wire, e.g. `"bad_json"`.
    pub fn as_str(self) -> &'static str {
        match self {
            ErrorCode::BadJson => "bad_json",
            ErrorCode::BadCompact => "bad_compact",
            ErrorCode::BadQuery => "bad_query",
            ErrorCode::InvalidInput => "invalid_input",
            ErrorCode::InvalidConfig => "invalid_config",
            ErrorCode::UnknownSession => "unknown_session",
            ErrorCode::DuplicateSession => "duplicate_session",
            ErrorCode::TooLarge => "too_large",
            ErrorCode::Unauthorized => "unauthorized",
            ErrorCode::Forbidden => "forbidden",
            ErrorCode::LimitReached => "limit_reached",
            ErrorCode::NotFound => "not_found",
            ErrorCode::Internal => "internal",
            ErrorCode::ServedElsewhere => "served_elsewhere",
            ErrorCode::BadImage => "bad_image",
            ErrorCode::Superseded => "superseded",
            ErrorCode::NotOwner => "not_owner",
            ErrorCode::Unknown => "unknown",
        }
    }

    /// The code written as `text`; [`ErrorCode::Unknown`] for any other text.
    pub fn parse(text: &str) -> ErrorCode {
        ErrorCode::ALL
            .into_iter()
            .find(|c| c.as_str() == text)
            .unwrap_or(ErrorCode::Unknown)
    }
}

impl std::fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// An error as every door reports it: `{"error": {"code": "...", "message": "..."}}`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct ErrorBody {
    /// What went wrong.
    pub error: ErrorDetail,
}

/// A refusal: its stable code and a message for people.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct ErrorDetail {
    /// Stable, for programs.
    pub code: ErrorCode,
    /// For people.
    pub message: String,
}

impl ErrorDetail {
    /// A refusal with `code` and `message`.
    pub fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        Self {
            code,
            message: message.into(),
        }
    }
}

impl ErrorBody {
    /// The body of a refusal with `code` and `message`.
    pub fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        Self {
            error: ErrorDetail::new(code, message),
        }
    }
}

/// What the caller's credentials let it do: `GET /v1/access`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct Access {
    /// The role the request's token gives.
    pub role: Role,
}

/// A role on the HTTP door (docs/security.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Everything: create, reconfigure, delete, reset, set-points, measurements.
    Operator,
    /// Reads only: sessions, state, history, streams.
    Viewer,
}

/// The result of one measurement: the twist to apply and the step's report. The same JSON
/// comes back from `POST /v1/sessions/{id}/measurements` and on `<prefix>/sessions/<id>/twist`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct StepResult {
    /// The session the result is for.
    pub session: String,
    /// The measurement's `seq` (absent when it could not be read).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seq: Option<u64>,
    /// Why the twist is what it is.
    pub status: StepStatus,
    /// Zero unless `status` allows motion.
    pub twist: Twist,
    /// The frame `twist` is in: the session's `twist_frame`. `camera` when left out.
    #[serde(default)]
    pub frame: TwistFrame,
    /// The image error after the step; `null` when no point is in view (or the measurement
    /// was refused): there is no error to measure.
    #[serde(default)]
    pub image_error: Option<ImageError>,
    /// `V = |p~|^2`, image-plane px^2; `null` when `image_error` is.
    #[serde(default)]
    pub lyapunov: Option<f64>,
    /// Whether `V` fell since the previous comparable sample.
    #[serde(default)]
    pub lyapunov_decreased: Option<bool>,
    /// 2-norm condition number of `G_d`; `null` when infinite or not computed.
    #[serde(default)]
    pub condition_number: Option<f64>,
    /// Smallest singular value of `G_d`.
    pub min_singular_value: f64,
    /// Singularity speed factor applied, 1 = full speed.
    pub slowdown: f64,
    /// The twist was scaled to the velocity limits.
    pub saturated: bool,
    /// The acceleration or jerk limit (`limits.acceleration`, `limits.jerk`) held the twist
    /// back from the one the law computed. False when left out.
    #[serde(default)]
    pub shaped: bool,
    /// Points in view this step.
    pub visible_points: usize,
    /// What the depth estimator did.
    pub estimator: EstimatorStatus,
    /// Depth of each point after the step (m); `null` where unknown.
    pub depths: Vec<Option<f64>>,
    /// The standard deviation of each depth (m), for a law that tracks one (`observer`);
    /// absent for the others.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_std: Option<Vec<Option<f64>>>,
    /// Why the measurement was refused, with `status: rejected`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<ErrorDetail>,
    /// For a step from a camera frame: the tags found in it (the configured ones and any
    /// other of the family), in the frame's own pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detections: Option<Vec<TagDetection>>,
}

/// A tag found in a frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TagDetection {
    /// The tag's id in its family.
    pub id: u32,
    /// Its black square's corners, top-left, top-right, bottom-right, bottom-left as
    /// printed (clockwise on the image), px, in the frame as the camera took it (lens
    /// distortion and all), pixel centres at integers.
    pub corners: [[f64; 2]; 4],
    /// Where its diagonals cross, px.
    pub centre: [f64; 2],
    /// How clearly its bits were read: their mean distance from the threshold, grey
    /// levels (the worse of the white and the black bits').
    pub decision_margin: f64,
    /// Bits that differed from its code.
    pub hamming: u32,
}

impl StepResult {
    /// A refusal: zero twist, the reason, nothing else.
    pub fn rejected(session: impl Into<String>, seq: Option<u64>, error: ErrorDetail) -> Self {
        Self {
            session: session.into(),
            seq,
            status: StepStatus::Rejected,
            twist: Twist::ZERO,
            frame: TwistFrame::Camera,
            image_error: None,
            lyapunov: None,
            lyapunov_decreased: None,
            condition_number: None,
            min_singular_value: 0.0,
            slowdown: 0.0,
            saturated: false,
            shaped: false,
            visible_points: 0,
            estimator: EstimatorStatus::NotRun,
            depths: Vec::new(),
            depth_std: None,
            error: Some(error),
            detections: None,
        }
    }
}

/// The part of a [`StepResult`] a robot acts on: which measurement it answers, what to do,
/// and why not when refused. Decoding a step result's JSON as this reads the diagnostics
/// past without converting their numbers, which is most of the decoding's cost
/// (`cargo bench -p servo-proto`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct StepReply {
    /// The measurement's `seq` (absent when it could not be read).
    #[serde(default)]
    pub seq: Option<u64>,
    /// Why the twist is what it is.
    pub status: StepStatus,
    /// The twist to apply; zero unless `status` allows motion.
    pub twist: Twist,
    /// The frame `twist` is in. `camera` when left out.
    #[serde(default)]
    pub frame: TwistFrame,
    /// Why the measurement was refused, with `status: rejected`.
    #[serde(default)]
    pub error: Option<ErrorDetail>,
}

/// Whether a session is being servoed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Liveness {
    /// No measurement yet.
    Idle,
    /// Measurements arriving within the watchdog time.
    Active,
    /// No measurement for longer than the watchdog time, or the robot's liveliness token left.
    Stale,
}

/// Everything about one session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SessionInfo {
    /// The session id.
    pub id: String,
    /// Its configuration, with its current set-point.
    pub config: SessionConfig,
    /// Whether it is being servoed.
    pub liveness: Liveness,
    /// Measurements stepped (refused ones not counted).
    pub steps: u64,
    /// Measurements refused.
    pub rejected: u64,
    /// The desired points, px, once set.
    #[serde(default)]
    #[schema(value_type = Option<Vec<Vec<f64>>>)]
    pub setpoint: Option<Vec<[f64; 2]>>,
    /// Current depth of each point (m); `null` where unknown.
    pub depths: Vec<Option<f64>>,
    /// The last step's result.
    #[serde(default)]
    pub last: Option<StepResult>,
    /// The session's recording, when it is recorded (`record` in its configuration).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recording: Option<RecordingState>,
    /// The id of the service that serves it, when the service is on zenoh.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub service: Option<String>,
    /// How many times the session changed service (a takeover adds one); 0 for a session
    /// that has stayed where it was created.
    #[serde(default)]
    pub epoch: u64,
    /// What became of the camera frames sent to it, for a session whose points the service
    /// finds (`features`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames: Option<FrameCounts>,
}

/// What became of a session's camera frames.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct FrameCounts {
    /// Frames received, by every door.
    pub received: u64,
    /// Stepped: their tags found and their points through the law.
    pub stepped: u64,
    /// Dropped unread because a newer frame of the session came first (a session keeps
    /// one frame waiting: the newest).
    pub dropped: u64,
    /// Refused: unreadable, or with a configured tag seen twice (which is ambiguous).
    pub refused: u64,
}

/// How a session's recording goes.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct RecordingState {
    /// The MCAP file, as the service names it.
    pub path: String,
    /// Messages written.
    pub messages: u64,
    /// Events the recording lost because its writer fell behind (the steps went on).
    pub dropped: u64,
    /// Why the recording stopped early (a full disk, say); the session went on without it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// Still being written.
    pub active: bool,
}

/// One line of `GET /v1/sessions`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SessionSummary {
    /// The session id.
    pub id: String,
    /// Its law's `kind`.
    pub law: String,
    /// Its number of points.
    pub points: usize,
    /// Whether it is being servoed.
    pub liveness: Liveness,
    /// Measurements stepped.
    pub steps: u64,
    /// The last step's status.
    #[serde(default)]
    pub last_status: Option<StepStatus>,
    /// The last step's RMS image error, px.
    #[serde(default)]
    pub last_rms_px: Option<f64>,
    /// Steps per second lately (an average over the last few intervals); `null` before the
    /// second step, 0 once the session is stale.
    #[serde(default)]
    pub rate_hz: Option<f64>,
    /// Seconds since the last measurement was stepped; `null` before the first.
    #[serde(default)]
    pub last_seen_s: Option<f64>,
    /// The id of the service that serves it, when the service is on zenoh: a list
    /// gathered from several services says where each session lives.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub service: Option<String>,
}

/// What a service tells the others on `<prefix>/replication/<service>`: the replicas of
/// its sessions that changed, and the sessions it deleted. Many sessions to a message, so
/// that replicating a fleet costs a few messages per interval, not one per session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Replication {
    /// The id of the service that sends it.
    pub service: String,
    /// Replicas of sessions it serves.
    #[serde(default)]
    pub replicas: Vec<Replica>,
    /// Sessions it deleted: nobody takes them over.
    #[serde(default)]
    pub deleted: Vec<String>,
}

/// A session as its owner replicates it, so that another service can take it over when the
/// owner goes: what a restart would keep, and the step count.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Replica {
    /// The session id.
    pub id: String,
    /// The configuration, with its id and current set-point: in the first replica after
    /// the session was created, reconfigured or given a new set-point, and in every one a
    /// service answers a `get` with or sends as it stops; `null` in the others, whose
    /// receiver keeps the one it has. A replica that carries one is never dropped.
    #[serde(default)]
    pub config: Option<SessionConfig>,
    /// The adaptive law's inverse depth estimates, 1/m (`null` for a law without any).
    #[serde(default)]
    pub inverse_depths: Option<Vec<f64>>,
    /// Measurements stepped so far.
    pub steps: u64,
    /// The session's epoch: how many times it has changed service.
    pub epoch: u64,
    /// The id of the service that serves it.
    pub service: String,
    /// Where that service's HTTP door listens, e.g. `http://127.0.0.1:8080`, if it has one
    /// worth telling.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub http: Option<String>,
}

/// `GET /v1/sessions` and `<prefix>/sessions`: every session, sorted by id.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SessionList {
    /// One line per session.
    pub sessions: Vec<SessionSummary>,
}

/// One step of a session's history.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct HistoryEntry {
    /// The measurement's `seq`.
    pub seq: u64,
    /// The step's status.
    pub status: StepStatus,
    /// RMS image error, px; `null` when no point was in view.
    #[serde(default)]
    pub rms_px: Option<f64>,
    /// `V = |p~|^2`, image-plane px^2; `null` when no point was in view.
    #[serde(default)]
    pub lyapunov: Option<f64>,
    /// The twist of the step.
    pub twist: Twist,
    /// Depth of each point after the step (m); `null` where unknown.
    pub depths: Vec<Option<f64>>,
}

/// A session's last steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct History {
    /// The session.
    pub session: String,
    /// Oldest first.
    pub steps: Vec<HistoryEntry>,
}

/// The parameters of a history query: `GET /v1/sessions/{id}/history?last=N`, or the
/// payload of a `get` on `<prefix>/sessions/<id>/history`.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema, utoipa::IntoParams,
)]
#[serde(deny_unknown_fields)]
pub struct HistoryQuery {
    /// How many of the last steps (default: all the history keeps).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last: Option<usize>,
}

/// The answer to a zenoh `delete` query: the session is gone.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Deleted {
    /// The session that was deleted.
    pub deleted: String,
}

/// The answer to a zenoh `reset` query: the session's estimates are back to their initial
/// values.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Reset {
    /// The session that was reset.
    pub reset: String,
}

/// The answer to a set-point (`PUT .../setpoint`, the zenoh `setpoint` query): it was taken.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SetpointAccepted {
    /// The session whose set-point was set.
    pub setpoint: String,
    /// The desired points it now has, px: those given, or those the tags' poses or the goal
    /// image gave.
    #[serde(default)]
    #[schema(value_type = Vec<Vec<f64>>)]
    pub points: Vec<[f64; 2]>,
}

/// A `step` event of `GET /v1/sessions/{id}/events`: what the camera saw and what the
/// service answered, with what a recording needs to replay the step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct StepEvent {
    /// When the service received the measurement, ns since the Unix epoch (the service's
    /// clock).
    pub received_ns: u64,
    /// The step came after an interruption (a silence past the watchdog, or the robot's
    /// liveliness lost): the law did not carry its previous sample over.
    #[serde(default)]
    pub interrupted: bool,
    /// The measurement, as the service received it. Its `depths`, when given, are the
    /// truth for a simulated robot, a sensor's for a real one.
    pub measurement: Measurement,
    /// The step's result, as the robot received it.
    pub result: StepResult,
}

/// A `lagged` event of a stream: the viewer fell behind and this many events were skipped;
/// the next event is the latest.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct Lagged {
    /// Events the viewer did not get.
    pub skipped: u64,
}

/// `GET /healthz`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Health {
    /// `ok` while the service runs; `fenced` while its sessions are owned on a consensus
    /// store and it may command none (its lease is not sure).
    pub status: String,
    /// Sessions held.
    pub sessions: usize,
    /// The service's version.
    pub version: String,
    /// With sessions owned on a consensus store (`[cluster] etcd`): how that stands.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ownership: Option<OwnershipHealth>,
}

/// How this service's ownership on the consensus store stands (`/healthz`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct OwnershipHealth {
    /// `leased`, `unreachable` (no member answered; commanding until the lease could
    /// expire), `lost` (the store has no lease of this service: it gave up its sessions)
    /// or `starting`.
    pub store: String,
    /// Whether this service commands its sessions now.
    pub commanding: bool,
    /// How long it goes on commanding without another renewal, s.
    pub lease_left_s: f64,
    /// Sessions this service owns on the store.
    pub owned: usize,
    /// Sessions here whose claim is not decided yet (not commanded).
    pub pending: usize,
    /// Services whose lease the store held at the last look, this one among them.
    pub services_live: usize,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_points_are_null() {
        let m: Measurement =
            serde_json::from_str(r#"{"seq": 3, "points": [[1.5, 2], null]}"#).unwrap();
        assert_eq!(m.points, vec![Some([1.5, 2.0]), None]);
        assert_eq!(m.depths, None);
        assert!(
            serde_json::from_str::<Measurement>(r#"{"seq": 3, "points": [[1, 2, 3]]}"#).is_err()
        );
        assert!(serde_json::from_str::<Measurement>(r#"{"seq": -1, "points": []}"#).is_err());
    }

    fn tracking_result() -> StepResult {
        let mut r = StepResult::rejected("a", Some(9), ErrorDetail::new(ErrorCode::Internal, ""));
        r.status = StepStatus::Tracking;
        r.error = None;
        r.twist = Twist {
            linear: [0.1, -2.5e-3, 1.0 / 3.0],
            angular: [-0.0, 7.0e-12, -0.2],
        };
        r.depths = vec![Some(0.4), None, Some(0.38)];
        r.condition_number = Some(12.5);
        r
    }

    #[test]
    fn a_step_result_read_as_a_reply_keeps_its_seq_status_twist_and_error() {
        let tracking = tracking_result();
        let refused = StepResult::rejected("a", None, ErrorDetail::new(ErrorCode::BadJson, "m"));
        for r in [tracking, refused] {
            let reply: StepReply =
                serde_json::from_slice(&serde_json::to_vec(&r).unwrap()).unwrap();
            assert_eq!(reply.seq, r.seq);
            assert_eq!(reply.status, r.status);
            assert_eq!(reply.error, r.error);
            // Bit for bit, the sign of zero included.
            for (a, b) in reply
                .twist
                .linear
                .iter()
                .chain(&reply.twist.angular)
                .zip(r.twist.linear.iter().chain(&r.twist.angular))
            {
                assert_eq!(a.to_bits(), b.to_bits());
            }
        }
        assert!(serde_json::from_str::<StepReply>(r#"{"seq": 1, "status": "tracking"}"#).is_err());
    }

    #[test]
    fn rejection_has_a_zero_twist_and_the_reason() {
        let r = StepResult::rejected("a", Some(4), ErrorDetail::new(ErrorCode::InvalidInput, "m"));
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["status"], "rejected");
        assert_eq!(json["twist"]["linear"], serde_json::json!([0.0, 0.0, 0.0]));
        assert_eq!(json["error"]["code"], "invalid_input");
    }

    #[test]
    fn every_error_code_is_written_as_its_name_and_read_back() {
        for code in ErrorCode::ALL {
            let json = serde_json::to_string(&code).unwrap();
            assert_eq!(json, format!("\"{}\"", code.as_str()));
            assert_eq!(serde_json::from_str::<ErrorCode>(&json).unwrap(), code);
            assert_eq!(ErrorCode::parse(code.as_str()), code);
        }
        assert_eq!(ErrorCode::parse("no_such_code"), ErrorCode::Unknown);
    }
}
