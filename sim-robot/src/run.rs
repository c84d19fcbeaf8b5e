//! The closed loop: every 80 ms the camera looks, the measurement goes to the service through
//! the client, and the twist that comes back drives the arm from `actuation_delay` after the
//! frame on. Between frames the arm's own loop runs at 1 kHz.
//!
//! `Pace::RealTime` keeps the 12.5 Hz clock (and measures its jitter); `Pace::Fast` runs the
//! same loop in lock step, the next frame as soon as the twist is back. Both go through the
//! service. No twist within the timeout stops the arm (zero joint velocity) until twists come
//! again.

use std::time::Duration;

use nalgebra::Vector3;
use proto::TwistFrame;
use serde::Serialize;
use servo_client::{Client, ClientError};

use crate::arm::{Arm, wire_pose};
use crate::frames::FrameCamera;
use crate::noise::Gaussian;
use crate::scenario::Scenario;
use servo_vision::GrayImage;

pub const PERIOD: f64 = 0.08;
/// Inner loop steps per camera frame (1 kHz).
const INNER: usize = 80;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pace {
    RealTime,
    Fast,
}

/// One camera frame, as logged.
#[derive(Debug, Clone, Serialize)]
pub struct StepRecord {
    pub t: f64,
    pub seq: u64,
    /// The points measured: seen by the camera, or found by the service in its frame.
    pub points: Vec<Option<[f64; 2]>>,
    /// Where they really were, px (`null` out of view).
    pub true_points: Vec<Option<[f64; 2]>>,
    /// Per point `p - p_d`, px (`null` when not visible).
    pub errors: Vec<Option<[f64; 2]>>,
    pub rms_px: f64,
    /// The RMS image error of the true (noise-free) points, px: what convergence is judged on.
    pub true_rms_px: f64,
    pub estimated_depths: Vec<Option<f64>>,
    pub true_depths: Vec<f64>,
    pub twist: proto::Twist,
    pub status: String,
    pub q: [f64; 6],
    pub qd: [f64; 6],
    pub velocity_limited: bool,
    /// The camera twist the arm measured over the period before this frame, when sent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub measured_velocity: Option<proto::Twist>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub scenario: String,
    /// The true image error (without the pixel noise) stays below the tolerance from
    /// `time_to_converge` to the end.
    pub converged: bool,
    /// Simulated time after which the true RMS error stays below the tolerance.
    pub time_to_converge: Option<f64>,
    /// The final RMS error of the true points, px.
    pub final_true_rms_px: f64,
    /// The final RMS error of the measured (noisy) points, px.
    pub final_rms_px: f64,
    /// Mean of |z_est - z| / z over the points, at the end, per cent (`null` without estimates).
    pub final_depth_error_percent: Option<f64>,
    pub peak_joint_speed: [f64; 6],
    /// The largest change of each joint's velocity from one period to the next, per second
    /// (rad/s^2): what the twists ask of the motors.
    pub peak_joint_acceleration: [f64; 6],
    pub velocity_limit_hits: u64,
    pub position_limit_hits: u64,
    pub timeouts: u64,
    pub rejected: u64,
    /// Real-time pace only: the frame period as measured, s (mean, standard deviation, max |error|).
    pub period_jitter: Option<[f64; 3]>,
}

impl Summary {
    pub fn line(&self) -> String {
        let list = |v: &[f64; 6], digits: usize| -> String {
            let v: Vec<String> = v.iter().map(|s| format!("{s:.digits$}")).collect();
            v.join(", ")
        };
        format!(
            "{}: {} {}, final RMS {:.3} px true ({:.3} px measured), final depth error {}, peak joint speeds [{}] rad/s, accelerations [{}] rad/s^2, limits hit: {} velocity / {} position, timeouts {}{}",
            self.scenario,
            if self.converged {
                "converged"
            } else {
                "NOT converged"
            },
            self.time_to_converge
                .map_or("-".to_string(), |t| format!("in {t:.2} s")),
            self.final_true_rms_px,
            self.final_rms_px,
            self.final_depth_error_percent
                .map_or("-".to_string(), |e| format!("{e:.2} %")),
            list(&self.peak_joint_speed, 3),
            list(&self.peak_joint_acceleration, 2),
            self.velocity_limit_hits,
            self.position_limit_hits,
            self.timeouts,
            self.period_jitter
                .map_or(String::new(), |[m, s, x]| format!(
                    ", period {:.2} ms (std {:.3} ms, max error {:.3} ms)",
                    m * 1e3,
                    s * 1e3,
                    x * 1e3
                )),
        )
    }
}

pub struct Outcome {
    pub records: Vec<StepRecord>,
    /// What went to the service and came back, for the recording (`record`).
    pub exchanges: Vec<Exchange>,
    /// When the run began, ns since the Unix epoch.
    pub started_ns: u64,
    pub summary: Summary,
    /// With a camera that sends frames, its first: what it saw, and the points the service
    /// found in it.
    pub first_frame: Option<(GrayImage, Vec<Option<[f64; 2]>>)>,
}

/// One measurement as sent and its answer (`None` when none came in time).
#[derive(Debug, Clone)]
pub struct Exchange {
    pub measurement: proto::Measurement,
    pub result: Option<proto::StepResult>,
}

fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Who makes the session.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Setup {
    /// The robot configures it (creates or replaces it) before the first frame.
    Configure,
    /// An operator already made it, from the scenario's configuration (`--print-config`):
    /// a robot whose role may only step its session (docs/security.md).
    Attach,
}

/// The robot as the loop drives it: the arm, what its camera sees, what it was last told,
/// and the counts the summary reports.
struct Robot<'a> {
    scenario: &'a Scenario,
    object: Vec<nalgebra::Point3<f64>>,
    noise: Gaussian,
    arm: Arm,
    /// Milliseconds after a frame until its twist takes over (the actuation delay).
    delay_steps: usize,
    /// The twist acting now, and the camera twist the arm really moved with over the last
    /// period (the arm is at rest before the first frame).
    applied: proto::Twist,
    measured: proto::Twist,
    /// No twist came in time: the arm is stopped until one does.
    stopped: bool,
    peak: [f64; 6],
    peak_acceleration: [f64; 6],
    /// The joint velocities at the end of the last period.
    last_qd: [f64; 6],
    timeouts: u64,
    rejected: u64,
    velocity_limit_hits: u64,
    /// The camera that takes frames, when the robot sends images.
    frames: Option<FrameCamera>,
    /// The frame its twists come in and its measured velocity goes in.
    frame: TwistFrame,
}

/// What came back for one frame, as the arm and the log take it.
struct Answer {
    twist: proto::Twist,
    status: String,
    depths: Vec<Option<f64>>,
}

impl<'a> Robot<'a> {
    fn new(scenario: &'a Scenario) -> anyhow::Result<Self> {
        let images = scenario.render.images;
        let frames = images.then(|| FrameCamera::new(scenario)).transpose()?;
        Ok(Self {
            scenario,
            object: scenario.object_in_world(),
            noise: Gaussian::new(scenario.noise.seed, scenario.noise.pixels),
            arm: Arm {
                q: scenario.robot.start,
                hand_eye: scenario.hand_eye.transform(),
                damping_threshold: scenario.robot.damping_threshold,
                damping: scenario.robot.damping,
                position_limit_hits: 0,
            },
            delay_steps: ((scenario.robot.actuation_delay * 1000.0).round() as usize).min(INNER),
            applied: proto::Twist::ZERO,
            measured: proto::Twist::ZERO,
            stopped: false,
            peak: [0.0; 6],
            peak_acceleration: [0.0; 6],
            last_qd: [0.0; 6],
            timeouts: 0,
            rejected: 0,
            velocity_limit_hits: 0,
            frames,
            frame: scenario.session.twist_frame,
        })
    }

    /// The measurement to the service, and its answer: the points themselves, or the frame
    /// the camera takes of them.
    /// The frame is returned too, when there is one.
    async fn ask(
        &self,
        client: &Client,
        id: &str,
        m: &proto::Measurement,
        timeout: Duration,
    ) -> anyhow::Result<(Result<proto::StepResult, ClientError>, Option<GrayImage>)> {
        let Some(camera) = &self.frames else {
            return Ok((client.step(id, m, timeout).await, None));
        };
        let image = camera.take(&self.arm.camera_pose(), m.seq);
        let (header, bytes) = camera.encode(&image, m)?;
        let reply = client.step_frame(id, &header, &bytes, timeout).await;
        Ok((reply, Some(image)))
    }

    /// What the camera sees at frame `seq`, as the measurement sent; the true points and
    /// depths beside.
    fn observe(
        &mut self,
        seq: u64,
        known_depth: bool,
    ) -> (proto::Measurement, Vec<Option<[f64; 2]>>, Vec<f64>) {
        let pose = self.arm.camera_pose();
        let camera = &self.scenario.camera;
        let (points, true_depths) = camera.observe(&pose, &self.object, &mut self.noise);
        let (true_points, _) = camera.observe(&pose, &self.object, &mut Gaussian::new(0, 0.0));
        let robot = &self.scenario.robot;
        let m = proto::Measurement {
            seq,
            // The truth, where the point is seen: the known-depth law uses it, the others
            // never read it, and the service's dashboard plots it beside the estimates.
            depths: (known_depth || robot.send_true_depths).then(|| {
                points
                    .iter()
                    .zip(&true_depths)
                    .map(|(p, z)| p.and(Some(*z)))
                    .collect()
            }),
            points,
            velocity: robot.measured_velocity.then_some(self.measured),
            stamp_ns: None,
            depth_priors: None,
            // What the arm's forward kinematics say, for a session that speaks in its base.
            tool_pose: (self.frame == TwistFrame::Base).then(|| wire_pose(&self.arm.tool_pose())),
        };
        (m, true_points, true_depths)
    }

    /// The points the service found in the frame it was sent, in the session's order; none
    /// when the robot sends points, or when no result came back.
    fn found(
        &self,
        reply: &Result<proto::StepResult, ClientError>,
    ) -> Option<Vec<Option<[f64; 2]>>> {
        let camera = self.frames.as_ref()?;
        let detections = reply.as_ref().ok()?.detections.as_ref()?;
        Some(camera.points_of(detections))
    }

    /// The service's answer to `m`, as the arm takes it: a missing twist stops the arm, a
    /// refusal too.
    fn answer(&mut self, seq: u64, answer: Result<proto::StepResult, ClientError>) -> Answer {
        let none = || vec![None; self.object.len()];
        match answer {
            // A twist in another frame than the arm's controller takes would move it wrong.
            Ok(r) if r.frame != self.frame => {
                self.rejected += 1;
                tracing::warn!(
                    seq,
                    frame = r.frame.as_str(),
                    expected = self.frame.as_str(),
                    "a twist in another frame: the arm stops"
                );
                Answer {
                    twist: proto::Twist::ZERO,
                    status: "wrong_frame".into(),
                    depths: none(),
                }
            }
            Ok(r) => {
                if self.stopped {
                    tracing::info!(seq, "twists are back: moving again");
                    self.stopped = false;
                }
                Answer {
                    twist: r.twist,
                    status: format!("{:?}", r.status).to_lowercase(),
                    depths: r.depths,
                }
            }
            Err(e @ (ClientError::Timeout(_) | ClientError::Unreachable(_))) => {
                self.timeouts += 1;
                if !self.stopped {
                    tracing::warn!(seq, error = %e, "no twist: the arm stops");
                    self.stopped = true;
                }
                Answer {
                    twist: proto::Twist::ZERO,
                    status: "no_twist".into(),
                    depths: none(),
                }
            }
            Err(e) => {
                self.rejected += 1;
                tracing::warn!(seq, error = %e, "measurement refused: the arm stops");
                Answer {
                    twist: proto::Twist::ZERO,
                    status: "rejected".into(),
                    depths: none(),
                }
            }
        }
    }

    /// One period of the arm's 1 kHz loop: the old twist until the actuation delay, then
    /// `next`. Returns whether the joint velocities were limited, and the last of them.
    fn actuate(&mut self, next: proto::Twist) -> (bool, [f64; 6]) {
        let mut limited = false;
        let mut last_qd = [0.0; 6];
        let (mut linear, mut angular) = (Vector3::zeros(), Vector3::zeros());
        for step in 0..INNER {
            // A missing twist stops the arm at once.
            let twist = if self.stopped {
                proto::Twist::ZERO
            } else if step < self.delay_steps {
                self.applied
            } else {
                next
            };
            let arm = &mut self.arm;
            let c = arm.command_in(
                self.frame,
                Vector3::from(twist.linear),
                Vector3::from(twist.angular),
            );
            let (v, w) = arm.twist_in(self.frame, &c.qd);
            linear += v / INNER as f64;
            angular += w / INNER as f64;
            arm.integrate(&c.qd, 1e-3);
            if let Some(camera) = &mut self.frames {
                camera.moved(arm.camera_pose());
            }
            limited |= c.velocity_limited;
            for (peak, qd) in self.peak.iter_mut().zip(&c.qd) {
                *peak = peak.max(qd.abs());
            }
            last_qd = c.qd.into();
        }
        for (j, qd) in last_qd.iter().enumerate() {
            let acceleration = (qd - self.last_qd[j]).abs() / PERIOD;
            self.peak_acceleration[j] = self.peak_acceleration[j].max(acceleration);
        }
        self.last_qd = last_qd;
        self.applied = next;
        self.measured = proto::Twist {
            linear: linear.into(),
            angular: angular.into(),
        };
        self.velocity_limit_hits += u64::from(limited);
        (limited, last_qd)
    }
}

/// What the run keeps of one measurement and its answer: an unanswered one has none, a
/// refusal the client reported stands as a rejected result.
fn exchange(
    id: &str,
    m: proto::Measurement,
    answer: &Result<proto::StepResult, ClientError>,
) -> Exchange {
    let result = match answer {
        Ok(r) => Some(r.clone()),
        Err(ClientError::Timeout(_) | ClientError::Unreachable(_)) => None,
        Err(e) => Some(proto::StepResult::rejected(
            id,
            Some(m.seq),
            proto::ErrorDetail::new(proto::ErrorCode::Unknown, e.to_string()),
        )),
    };
    Exchange {
        measurement: m,
        result,
    }
}

/// Runs `scenario` as session `id` through `client`; when its camera renders images, it
/// sends frames and the service finds the points.
pub async fn run(
    client: &Client,
    id: &str,
    scenario: &Scenario,
    setup: Setup,
    pace: Pace,
    timeout: Duration,
) -> anyhow::Result<Outcome> {
    let config = scenario.session_config(id)?;
    let known_depth = matches!(config.law, proto::LawConfig::KnownDepth);
    let setpoint = config.setpoint.clone().unwrap_or_default();
    if setup == Setup::Configure {
        client.configure(id, &config).await?;
    }
    let mut robot = Robot::new(scenario)?;
    let frames = (scenario.duration / PERIOD).round() as u64;
    let mut records = Vec::with_capacity(frames as usize);
    let mut exchanges = Vec::with_capacity(frames as usize);
    let started_ns = unix_ns();
    let mut ticker = tokio::time::interval(Duration::from_secs_f64(PERIOD));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
    let mut frame_times = Vec::new();
    let mut first_frame = None;
    for seq in 0..frames {
        if pace == Pace::RealTime {
            ticker.tick().await;
            // When the frame really started, not when it was scheduled: that is the jitter.
            frame_times.push(tokio::time::Instant::now());
        }
        let (mut m, true_points, true_depths) = robot.observe(seq, known_depth);
        let measured_velocity = m.velocity;
        let (reply, image) = robot.ask(client, id, &m, timeout).await?;
        // With frames, what was measured is what the service found in them.
        if let Some(found) = robot.found(&reply) {
            m.points = found;
        }
        if let (Some(image), None) = (image, &first_frame) {
            first_frame = Some((image, m.points.clone()));
        }
        let points = m.points.clone();
        exchanges.push(exchange(id, m, &reply));
        let answer = robot.answer(seq, reply);
        let (limited, qd) = robot.actuate(answer.twist);
        let errors = image_errors(&points, &setpoint);
        records.push(StepRecord {
            t: seq as f64 * PERIOD,
            seq,
            rms_px: rms(&errors),
            true_rms_px: rms(&image_errors(&true_points, &setpoint)),
            true_points,
            points,
            errors,
            estimated_depths: answer.depths,
            true_depths,
            twist: answer.twist,
            status: answer.status,
            q: robot.arm.q,
            qd,
            velocity_limited: limited,
            measured_velocity,
        });
    }
    let summary = summarise(
        scenario,
        &records,
        config.convergence_tolerance,
        &robot,
        &frame_times,
    );
    Ok(Outcome {
        records,
        exchanges,
        started_ns,
        summary,
        first_frame,
    })
}

/// Per point `p - p_d`, px (`None` when not visible).
fn image_errors(points: &[Option<[f64; 2]>], setpoint: &[[f64; 2]]) -> Vec<Option<[f64; 2]>> {
    points
        .iter()
        .zip(setpoint)
        .map(|(p, d)| p.map(|p| [p[0] - d[0], p[1] - d[1]]))
        .collect()
}

/// RMS over the visible points, px; NaN when none is.
fn rms(errors: &[Option<[f64; 2]>]) -> f64 {
    let visible: Vec<[f64; 2]> = errors.iter().flatten().copied().collect();
    if visible.is_empty() {
        return f64::NAN;
    }
    (visible
        .iter()
        .map(|e| e[0] * e[0] + e[1] * e[1])
        .sum::<f64>()
        / visible.len() as f64)
        .sqrt()
}

fn summarise(
    scenario: &Scenario,
    records: &[StepRecord],
    tolerance: f64,
    robot: &Robot<'_>,
    frame_times: &[tokio::time::Instant],
) -> Summary {
    let settled_from = records
        .iter()
        .rposition(|r| r.true_rms_px.is_nan() || r.true_rms_px >= tolerance)
        .map_or(0, |i| i + 1);
    let converged = settled_from < records.len();
    let last = records.last();
    let final_depth_error_percent = last.and_then(|r| {
        let errs: Vec<f64> = r
            .estimated_depths
            .iter()
            .zip(&r.true_depths)
            .filter_map(|(e, z)| e.map(|e| (e - z).abs() / z))
            .collect();
        (!errs.is_empty()).then(|| 100.0 * errs.iter().sum::<f64>() / errs.len() as f64)
    });
    let period_jitter = (frame_times.len() > 2).then(|| {
        let periods: Vec<f64> = frame_times
            .windows(2)
            .map(|w| (w[1] - w[0]).as_secs_f64())
            .collect();
        let mean = periods.iter().sum::<f64>() / periods.len() as f64;
        let std =
            (periods.iter().map(|p| (p - mean).powi(2)).sum::<f64>() / periods.len() as f64).sqrt();
        let max = periods
            .iter()
            .map(|p| (p - PERIOD).abs())
            .fold(0.0, f64::max);
        [mean, std, max]
    });
    Summary {
        scenario: scenario.name.clone(),
        converged,
        time_to_converge: converged.then(|| records[settled_from].t),
        final_true_rms_px: last.map_or(f64::NAN, |r| r.true_rms_px),
        final_rms_px: last.map_or(f64::NAN, |r| r.rms_px),
        final_depth_error_percent,
        peak_joint_speed: robot.peak,
        peak_joint_acceleration: robot.peak_acceleration,
        velocity_limit_hits: robot.velocity_limit_hits,
        position_limit_hits: robot.arm.position_limit_hits,
        timeouts: robot.timeouts,
        rejected: robot.rejected,
        period_jitter,
    }
}

/// Writes the run as a recording ([`servo_record`]): the session's channels as the robot
/// saw them (log time: the simulation's, from when the run began), and `/sim/truth` with
/// the arm's joints and the true depths at each frame.
pub fn write_recording(
    path: &std::path::Path,
    config: &proto::SessionConfig,
    outcome: &Outcome,
) -> anyhow::Result<()> {
    use anyhow::Context;
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let start = outcome.started_ns;
    let mut w = servo_record::Writer::new(std::io::BufWriter::new(file), config, start)?;
    for (x, r) in outcome.exchanges.iter().zip(&outcome.records) {
        // The simulation's clock, which `--fast` runs faster than the wall's.
        let t = start + (r.t * 1e9).round() as u64;
        w.measurement(t, &x.measurement, false)?;
        if let Some(result) = &x.result {
            w.result(t, result, x.measurement.stamp_ns)?;
        }
        let truth = servo_record::Truth {
            seq: r.seq,
            joints: r.q.to_vec(),
            depths: r.true_depths.iter().map(|z| Some(*z)).collect(),
        };
        w.truth(t, &truth)?;
    }
    w.finish()?;
    Ok(())
}
