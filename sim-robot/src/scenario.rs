//! Scenarios: TOML files describing one experiment (robot start and goal, object or tags,
//! camera, noise, law and gains, duration, seed). Six ship inside the binary.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};
use serde::Deserialize;

use crate::camera::CameraModel;
use crate::puma560::{self, Joints};

/// The scenarios built into `sim-robot`, by name.
pub const BUILT_IN: [(&str, &str); 6] = [
    ("paper-fig2", include_str!("../scenarios/paper-fig2.toml")),
    ("observer", include_str!("../scenarios/observer.toml")),
    (
        "observer-shaped",
        include_str!("../scenarios/observer-shaped.toml"),
    ),
    ("known-depth", include_str!("../scenarios/known-depth.toml")),
    ("fixed-depth", include_str!("../scenarios/fixed-depth.toml")),
    ("tag", include_str!("../scenarios/tag.toml")),
];

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// Simulated seconds.
    pub duration: f64,
    pub robot: RobotSettings,
    #[serde(default)]
    pub hand_eye: HandEye,
    #[serde(default)]
    pub camera: CameraModel,
    #[serde(default)]
    pub noise: Noise,
    /// Points of a rigid object; or, with `tags`, none (the tags' corners are the points).
    #[serde(default)]
    pub object: Object,
    /// AprilTags (36h11) on the object: each gives its four corners as points, in the
    /// detector's order, tag after tag.
    #[serde(default)]
    pub tags: Vec<TagSetting>,
    /// How frames are rendered when the camera sends images.
    #[serde(default)]
    pub render: Render,
    #[serde(default)]
    pub session: SessionSettings,
}

/// A tag on the object, placed in the camera frame at the goal.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TagSetting {
    pub id: u32,
    /// The side of its black square, m.
    pub size: f64,
    /// Its centre, m.
    pub at: [f64; 3],
    /// Roll, pitch, yaw of its frame, rad; none faces the camera square on, upright.
    #[serde(default)]
    pub rpy: [f64; 3],
}

impl TagSetting {
    /// The tag's frame in the camera frame at the goal.
    pub fn pose(&self) -> Isometry3<f64> {
        let [x, y, z] = self.at;
        let [r, p, yaw] = self.rpy;
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(r, p, yaw),
        )
    }
}

/// The rendered camera (`--camera images`): what it adds to the light, and how its frames
/// are sent.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Render {
    /// Send frames (the service finds the tags) rather than points. `--camera` overrides.
    pub images: bool,
    /// Grey-level noise, standard deviation. Default 1.
    pub noise: f64,
    /// Sub-samples per pixel along each axis where an edge crosses it. Default 4.
    pub supersampling: usize,
    /// How long the shutter is open, s: the frame is the mean of the scene over the
    /// motion in that time (motion blur). Default 0 (none).
    pub exposure: f64,
    /// How frames are sent: `mono8` (the default), `png` or `jpeg`.
    pub encoding: String,
    /// Grey levels of the background, the tags' white and their black.
    pub background: f64,
    pub white: f64,
    pub black: f64,
}

impl Default for Render {
    fn default() -> Self {
        Self {
            images: false,
            noise: 1.0,
            supersampling: 4,
            exposure: 0.0,
            encoding: "mono8".into(),
            background: 120.0,
            white: 225.0,
            black: 25.0,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSettings {
    /// Start configuration, rad.
    pub start: Joints,
    /// Goal configuration, rad: the set-point is what the camera sees there.
    pub goal: Joints,
    /// Time from a camera frame to the moment its twist is applied, s (the paper's 56 ms).
    #[serde(default = "default_delay")]
    pub actuation_delay: f64,
    /// Damped least squares starts below this smallest singular value of the Jacobian.
    #[serde(default = "default_damping_threshold")]
    pub damping_threshold: f64,
    /// The largest damping factor, reached at a singular value of zero.
    #[serde(default = "default_damping")]
    pub damping: f64,
    /// Send, with each measurement, the camera twist measured over the last period (from
    /// the joint velocities and the Jacobian). Default true.
    #[serde(default = "default_true")]
    pub measured_velocity: bool,
    /// Send, with each measurement, the true depth of each point in view. Only the
    /// known-depth law uses depths; the others ignore them, and the service's dashboard
    /// plots them beside the estimates. Default true (the known-depth law always sends them).
    #[serde(default = "default_true")]
    pub send_true_depths: bool,
}

fn default_true() -> bool {
    true
}

fn default_delay() -> f64 {
    0.056
}
fn default_damping_threshold() -> f64 {
    0.04
}
fn default_damping() -> f64 {
    0.04
}

/// The camera in the flange frame.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandEye {
    #[serde(default)]
    pub translation: [f64; 3],
    /// Roll, pitch, yaw, rad.
    #[serde(default)]
    pub rpy: [f64; 3],
}

impl HandEye {
    pub fn transform(&self) -> Isometry3<f64> {
        let [x, y, z] = self.translation;
        let [r, p, yaw] = self.rpy;
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(r, p, yaw),
        )
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Noise {
    /// Standard deviation of the pixel noise.
    #[serde(default)]
    pub pixels: f64,
    #[serde(default = "default_seed")]
    pub seed: u64,
}

impl Default for Noise {
    fn default() -> Self {
        Self {
            pixels: 0.0,
            seed: default_seed(),
        }
    }
}

fn default_seed() -> u64 {
    1
}

/// The rigid object, given in the camera frame at the goal (so the set-point is designed
/// where it is seen); placed in the world from there.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Object {
    pub points: Vec<[f64; 3]>,
}

/// The session the robot asks for (everything but camera, points and set-point).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionSettings {
    #[serde(default = "default_sigma")]
    pub sigma: f64,
    #[serde(default)]
    pub law: proto::LawConfig,
    #[serde(default)]
    pub limits: proto::Limits,
    #[serde(default)]
    pub singularity: proto::Singularity,
    #[serde(default = "default_hold")]
    pub hold_samples: u32,
    #[serde(default)]
    pub filter_alpha: f64,
    #[serde(default = "default_tolerance")]
    pub convergence_tolerance: f64,
    /// The frame the service's twists come in (and the arm's measured velocity goes in):
    /// `camera`, `tool` (the flange) or `base`. Default `camera`.
    #[serde(default)]
    pub twist_frame: proto::TwistFrame,
}

impl Default for SessionSettings {
    fn default() -> Self {
        Self {
            sigma: default_sigma(),
            law: proto::LawConfig::default(),
            limits: proto::Limits::default(),
            singularity: proto::Singularity::default(),
            hold_samples: default_hold(),
            filter_alpha: 0.0,
            convergence_tolerance: default_tolerance(),
            twist_frame: proto::TwistFrame::Camera,
        }
    }
}

fn default_sigma() -> f64 {
    0.1
}
fn default_hold() -> u32 {
    1
}
fn default_tolerance() -> f64 {
    0.5
}

impl Scenario {
    /// A built-in scenario by name, or a TOML file by path.
    pub fn load(name_or_path: &str) -> anyhow::Result<Self> {
        let text = match BUILT_IN.iter().find(|(n, _)| *n == name_or_path) {
            Some((_, text)) => text.to_string(),
            None => std::fs::read_to_string(name_or_path).map_err(|e| {
                anyhow::anyhow!(
                    "{name_or_path:?} is neither a built-in scenario ({}) nor a readable file: {e}",
                    BUILT_IN.map(|b| b.0).join(", ")
                )
            })?,
        };
        let s: Scenario =
            toml::from_str(&text).map_err(|e| anyhow::anyhow!("scenario {name_or_path}: {e}"))?;
        s.validate()?;
        Ok(s)
    }

    fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.duration > 0.0 && self.duration.is_finite(),
            "duration must be positive"
        );
        anyhow::ensure!(
            puma560::within_limits(&self.robot.start),
            "start configuration outside the joint limits"
        );
        anyhow::ensure!(
            puma560::within_limits(&self.robot.goal),
            "goal configuration outside the joint limits"
        );
        anyhow::ensure!(
            self.object.points.is_empty() != self.tags.is_empty(),
            "give the object's points or its tags, one or the other"
        );
        anyhow::ensure!(
            self.points_at_goal().len() >= 4,
            "the object needs at least 4 points"
        );
        anyhow::ensure!(
            self.tags.iter().all(|t| t.size > 0.0 && t.id < 587),
            "a tag's size must be positive and its id one of 36h11's (0 to 586)"
        );
        anyhow::ensure!(
            ["mono8", "png", "jpeg"].contains(&self.render.encoding.as_str()),
            "render.encoding is mono8, png or jpeg"
        );
        anyhow::ensure!(
            self.robot.actuation_delay >= 0.0,
            "actuation delay must not be negative"
        );
        Ok(())
    }

    /// The camera pose (camera to world) at a configuration.
    pub fn camera_pose(&self, q: &Joints) -> Isometry3<f64> {
        puma560::fkine(q) * self.hand_eye.transform()
    }

    /// The object's points in the camera frame at the goal: its points, or its tags'
    /// corners in the detector's order (top-left, top-right, bottom-right, bottom-left as
    /// printed).
    pub fn points_at_goal(&self) -> Vec<Point3<f64>> {
        if self.tags.is_empty() {
            return self
                .object
                .points
                .iter()
                .map(|p| Point3::from(*p))
                .collect();
        }
        self.tags
            .iter()
            .flat_map(|t| {
                let (pose, h) = (t.pose(), 0.5 * t.size);
                [[-h, -h], [h, -h], [h, h], [-h, h]].map(|[x, y]| pose * Point3::new(x, y, 0.0))
            })
            .collect()
    }

    /// The object in the world frame.
    pub fn object_in_world(&self) -> Vec<Point3<f64>> {
        let goal = self.camera_pose(&self.robot.goal);
        self.points_at_goal().iter().map(|p| goal * p).collect()
    }

    /// Each tag's frame in the world frame.
    pub fn tags_in_world(&self) -> Vec<Isometry3<f64>> {
        let goal = self.camera_pose(&self.robot.goal);
        self.tags.iter().map(|t| goal * t.pose()).collect()
    }

    /// The session configuration for this scenario, with the set-point seen at the goal;
    /// when the camera sends images, the service finds the points itself (the tags as its
    /// features).
    pub fn session_config(&self, id: &str) -> anyhow::Result<proto::SessionConfig> {
        let images = self.render.images;
        anyhow::ensure!(
            !images || !self.tags.is_empty(),
            "a camera that sends images needs tags in the scenario"
        );
        let goal = self.camera_pose(&self.robot.goal);
        let setpoint: Option<Vec<[f64; 2]>> = self
            .object_in_world()
            .iter()
            .map(|x| self.camera.project(&goal.inverse_transform_point(x)))
            .collect();
        let setpoint = setpoint
            .ok_or_else(|| anyhow::anyhow!("the camera does not see every point at the goal"))?;
        let s = &self.session;
        let mut c = proto::SessionConfig::new(self.camera.intrinsics(), setpoint.len());
        if images {
            c.points = 0;
            c.features = Some(proto::Features::Apriltag(proto::AprilTagFeatures {
                family: "36h11".into(),
                tags: self
                    .tags
                    .iter()
                    .map(|t| proto::TagConfig {
                        id: t.id,
                        size: t.size,
                    })
                    .collect(),
                centres: false,
                fit_pattern: true,
                seed_depths: true,
            }));
        }
        c.id = Some(id.to_string());
        c.period = 0.08;
        c.sigma = s.sigma;
        c.law = s.law.clone();
        c.limits = s.limits;
        c.singularity = s.singularity;
        c.hold_samples = s.hold_samples;
        // The robot knows its own delay; the service uses it to credit displacements.
        c.actuation_delay = self.robot.actuation_delay;
        c.filter_alpha = s.filter_alpha;
        c.convergence_tolerance = s.convergence_tolerance;
        // The service needs the hand-eye transform for twists in the tool or base frame.
        c.hand_eye = Some(crate::arm::wire_pose(&self.hand_eye.transform()));
        c.twist_frame = s.twist_frame;
        c.watchdog = 1.0;
        c.history = 64;
        c.setpoint = Some(setpoint);
        Ok(c)
    }
}
