//! The one place where the wire types of `proto` meet the law's own: a session
//! configuration becomes a law, an estimator and a state; a measurement becomes the law's
//! input; a step's output becomes a `StepResult`. Each name means one thing: the wire's
//! `Measurement`, `Twist`, `InteractionAt` and `FlowDifference` are the law's `Observation`,
//! `CameraTwist`, `EvaluatedAt` and `Displacement`.
//!
//! The service (`servo-server`), `servo replay` and `sim-robot eval` all build their laws
//! here, so that the same configuration is the same law wherever it runs.

use proto::{EstimatorStatus, ImageError, LawConfig, SessionConfig, StepResult, StepStatus};

use crate::error::{ConfigError, InputError, LawError};
pub use crate::estimators::Estimator;
use crate::twist_frame::pose_of;
use crate::{
    self as law, AdaptationConfig, AdaptiveGain, AxisMask, DepthEstimator, DepthObserver,
    EstimatorOutcome, FrameTwist, Frames, Intrinsics, Law, LowPass, MotionShaping,
    NonlinearDepthAdaptation, ObserverConfig, RateLimit, ServoConfig, ServoLaw, ServoState,
    SingularityThresholds, Status, StepOutput, VelocityLimits,
};
use nalgebra::Isometry3;

/// A configuration's camera: its intrinsics, checked, and its lens's distortion (none when
/// it does not distort).
pub fn camera_of(
    c: &proto::Camera,
) -> Result<(Intrinsics, Option<crate::Distortion>), ConfigError> {
    let intrinsics = Intrinsics::new(c.fx, c.fy, c.cx, c.cy)?;
    let distortion = c
        .distortion
        .map(|d| crate::Distortion {
            k1: d.k1,
            k2: d.k2,
            p1: d.p1,
            p2: d.p2,
            k3: d.k3,
        })
        .filter(|d| !d.is_none());
    if let Some(d) = &distortion {
        d.validate()?;
    }
    Ok((intrinsics, distortion))
}

/// Checks what the law reads of a configuration and builds the law and state it describes.
/// What only a service reads (the watchdog, the history, ROS 2) is the service's to check.
pub fn law_and_state(
    config: &SessionConfig,
) -> Result<(ServoLaw, ServoState<Estimator>), LawError> {
    let n = config.derived_points().map_err(ConfigError::Features)?;
    if !(law::MIN_POINTS..=law::MAX_POINTS).contains(&n) {
        return Err(ConfigError::PointCount(n).into());
    }
    let (intrinsics, distortion) = camera_of(&config.camera)?;
    let (law, estimator) = law_of(config, n)?;
    let filter = if config.filter_alpha == 0.0 {
        None
    } else {
        Some(LowPass::new(config.filter_alpha)?)
    };
    let law = ServoLaw::new(ServoConfig {
        intrinsics,
        distortion,
        period: config.period,
        sigma: config.sigma,
        adaptive_gain: config.adaptive_gain.map(|g| AdaptiveGain {
            at_zero: g.at_zero,
            at_infinity: g.at_infinity,
            slope_at_zero: g.slope_at_zero,
        }),
        law,
        limits: VelocityLimits {
            max_linear: config.limits.max_linear,
            max_angular: config.limits.max_angular,
        },
        axes: axes_of(&config.axes)?,
        shaping: shaping_of(&config.limits)?,
        singularity: SingularityThresholds {
            slow: config.singularity.slow,
            halt: config.singularity.halt,
        },
        hold_samples: config.hold_samples,
        actuation_delay: config.actuation_delay,
        filter,
        convergence_tolerance: config.convergence_tolerance,
        // The noise a session states is the observer's; the other laws take exact points.
        pixel_noise: match &config.law {
            LawConfig::Observer(o) => o.pixel_noise,
            _ => 0.0,
        },
        frames: frames_of(config)?,
    })?;
    let mut state = ServoState::new(&law, n, estimator)?;
    if let Some(setpoint) = &config.setpoint {
        law.set_desired(&mut state, setpoint)?;
    }
    Ok((law, state))
}

/// The frames a configuration speaks in, its hand-eye transform checked.
fn frames_of(config: &SessionConfig) -> Result<Frames, ConfigError> {
    let hand_eye = match &config.hand_eye {
        None => Isometry3::identity(),
        Some(p) => pose_of(p.position, p.orientation).map_err(ConfigError::HandEye)?,
    };
    Ok(Frames::new(
        hand_eye,
        config.twist_frame,
        config.velocity_frame(),
    ))
}

/// The axes a configuration lists, each at most once.
fn axes_of(axes: &[proto::Axis]) -> Result<AxisMask, ConfigError> {
    let mut mask = [false; 6];
    for a in axes {
        if std::mem::replace(&mut mask[a.index()], true) {
            return Err(ConfigError::Axes("an axis is listed twice"));
        }
    }
    Ok(AxisMask(mask))
}

/// The acceleration and jerk limits of a configuration, when it has them.
fn shaping_of(limits: &proto::Limits) -> Result<Option<MotionShaping>, ConfigError> {
    let rate = |r: proto::RateLimits| RateLimit {
        linear: r.linear,
        angular: r.angular,
    };
    match (limits.acceleration, limits.jerk) {
        (None, None) => Ok(None),
        (None, Some(_)) => Err(ConfigError::Limits("limits.jerk needs limits.acceleration")),
        (Some(a), j) => Ok(Some(MotionShaping {
            acceleration: rate(a),
            jerk: j.map(rate),
        })),
    }
}

/// One initial depth per point: the list when given (of the right length), else `one`.
fn initial_depths(n: usize, one: f64, each: &Option<Vec<f64>>) -> Result<Vec<f64>, ConfigError> {
    match each {
        Some(depths) if depths.len() != n => Err(ConfigError::InitialDepths {
            given: depths.len(),
            points: n,
        }),
        Some(depths) => Ok(depths.clone()),
        None => Ok(vec![one; n]),
    }
}

/// The law a configuration names, with its estimator for the laws that estimate depth.
fn law_of(config: &SessionConfig, n: usize) -> Result<(Law, Option<Estimator>), ConfigError> {
    Ok(match &config.law {
        LawConfig::KnownDepth => (Law::KnownDepth, None),
        LawConfig::FixedDepth { depth, at } => (
            Law::FixedDepth {
                depth: *depth,
                at: interaction_at(*at),
            },
            None,
        ),
        LawConfig::Observer(o) => {
            let initial = initial_depths(n, o.initial_depth, &o.initial_depths)?;
            let std: Vec<f64> = match o.initial_depth_std {
                Some(s) => vec![s; n],
                None => initial.clone(),
            };
            let observer = DepthObserver::new(
                ObserverConfig {
                    pixel_noise: o.pixel_noise,
                    velocity_noise: o.velocity_noise,
                    freeze_below: o.freeze_below,
                    z_min: o.z_min,
                    z_max: o.z_max,
                },
                &initial,
                &std,
            )?;
            (Law::Observer, Some(Estimator::Observer(observer)))
        }
        LawConfig::Adaptive(a) => {
            let initial = initial_depths(n, a.initial_depth, &a.initial_depths)?;
            let estimator = NonlinearDepthAdaptation::new(
                AdaptationConfig {
                    gamma1: a.gamma1,
                    gamma2: a.gamma2,
                    freeze_below: a.freeze_below,
                    min_flow: a.min_flow,
                    z_min: a.z_min,
                    z_max: a.z_max,
                },
                &initial,
            )?;
            let difference = flow_difference(a.difference);
            (
                Law::Adaptive { difference },
                Some(Estimator::Adaptation(estimator)),
            )
        }
    })
}

fn interaction_at(at: proto::InteractionAt) -> law::EvaluatedAt {
    match at {
        proto::InteractionAt::Current => law::EvaluatedAt::Current,
        proto::InteractionAt::Desired => law::EvaluatedAt::Desired,
        proto::InteractionAt::Mean => law::EvaluatedAt::Mean,
    }
}

fn flow_difference(d: proto::FlowDifference) -> law::Displacement {
    match d {
        proto::FlowDifference::Forward => law::Displacement::Forward,
        proto::FlowDifference::Lagged => law::Displacement::Lagged,
    }
}

/// The law's view of a measurement, its measured velocity brought to the camera frame,
/// and the tool's pose when the session's frames need it (refused when it is missing or
/// not a pose). Borrows the points, copies nothing.
pub fn measurement<'a>(
    frames: &Frames,
    m: &'a proto::Measurement,
) -> Result<(law::Observation<'a>, Option<Isometry3<f64>>), InputError> {
    let tool = if frames.needs_tool_pose() {
        let p = m.tool_pose.as_ref().ok_or(InputError::MissingToolPose)?;
        Some(pose_of(p.position, p.orientation).map_err(InputError::InvalidToolPose)?)
    } else {
        None
    };
    let observation = law::Observation {
        sequence: m.seq,
        points: &m.points,
        depths: m.depths.as_deref(),
        velocity: m
            .velocity
            .map(|v| frames.to_camera(&v.linear.into(), &v.angular.into(), tool.as_ref())),
    };
    Ok((observation, tool))
}

/// One step of the law as a session takes it: its output, and the twist in the session's
/// twist frame. After an `interrupted` period the state forgets its previous sample, but
/// only once the measurement is known to be good, so that a refused measurement changes
/// nothing at all.
pub fn step(
    law: &ServoLaw,
    state: &mut ServoState<Estimator>,
    m: &proto::Measurement,
    interrupted: bool,
) -> Result<(StepOutput, FrameTwist), LawError> {
    let frames = &law.config().frames;
    let (observation, tool) = measurement(frames, m)?;
    let priors = m.depth_priors.as_deref();
    if interrupted || priors.is_some() {
        law.check(state, &observation)?;
    }
    if let Some(priors) = priors {
        if priors.len() != state.len() {
            return Err(InputError::DepthPriorCount {
                expected: state.len(),
                got: priors.len(),
            }
            .into());
        }
        let bad = |p: &proto::DepthPrior| {
            !(p.depth.is_finite() && p.depth > 0.0 && p.std.is_finite() && p.std > 0.0)
        };
        if let Some(index) = priors.iter().position(|p| p.as_ref().is_some_and(bad)) {
            return Err(InputError::InvalidDepthPrior { index }.into());
        }
        state.seed_depths(priors.iter().map(|p| p.map(|p| (p.depth, p.std))));
    }
    if interrupted {
        state.interrupt();
    }
    let out = law.step(state, &observation)?;
    Ok((out, frames.from_camera(&out.twist, tool.as_ref())))
}

/// The wire result of a step of session `id` that sent `twist`, with the depths (and
/// deviations) it left.
pub fn result_of(
    id: &str,
    out: &StepOutput,
    twist: &FrameTwist,
    state: &ServoState<Estimator>,
) -> StepResult {
    let variance = |i| state.estimator().and_then(|e| e.inverse_depth_variance(i));
    step_result(
        id,
        out,
        twist,
        depths_and_std(state.inverse_depths(), variance),
    )
}

/// Each point's depth and its standard deviation (m) from inverse depths and, for an
/// estimator that tracks them, their variances (`variance(0)` is `None` for one that does
/// not); the deviation is linearised, `sigma_z = sigma_theta / theta^2`.
pub fn depths_and_std(
    thetas: &[f64],
    variance: impl Fn(usize) -> Option<f64>,
) -> (Vec<Option<f64>>, Option<Vec<Option<f64>>>) {
    let depths = thetas.iter().map(|t| (*t > 0.0).then(|| 1.0 / t)).collect();
    let std = variance(0).map(|_| {
        thetas
            .iter()
            .enumerate()
            .map(|(i, t)| {
                let var = variance(i)?;
                (*t > 0.0).then(|| var.max(0.0).sqrt() / (t * t))
            })
            .collect()
    });
    (depths, std)
}

pub fn step_status(s: Status) -> StepStatus {
    match s {
        Status::Tracking => StepStatus::Tracking,
        Status::Converged => StepStatus::Converged,
        Status::Frozen => StepStatus::Frozen,
        Status::Holding => StepStatus::Holding,
        Status::Singular => StepStatus::Singular,
        Status::TooFewPoints => StepStatus::TooFewPoints,
        Status::Stalled => StepStatus::Stalled,
    }
}

pub fn estimator_status(o: EstimatorOutcome) -> EstimatorStatus {
    match o {
        EstimatorOutcome::Updated {
            prediction: true, ..
        } => EstimatorStatus::Updated,
        EstimatorOutcome::Updated {
            prediction: false, ..
        } => EstimatorStatus::TrackingOnly,
        EstimatorOutcome::Frozen => EstimatorStatus::Frozen,
        EstimatorOutcome::NotRun => EstimatorStatus::NotRun,
    }
}

pub fn twist(t: &FrameTwist) -> proto::Twist {
    proto::Twist {
        linear: [t.linear.x, t.linear.y, t.linear.z],
        angular: [t.angular.x, t.angular.y, t.angular.z],
    }
}

/// The wire result of one step of session `id` that sent `twist` (its output's, in the
/// session's frame), with the depths it left and their standard deviations where the law
/// has them.
pub fn step_result(
    id: &str,
    out: &StepOutput,
    sent: &FrameTwist,
    (depths, depth_std): (Vec<Option<f64>>, Option<Vec<Option<f64>>>),
) -> StepResult {
    let cond = out.conditioning.condition_number;
    StepResult {
        session: id.to_string(),
        seq: Some(out.sequence),
        status: step_status(out.status),
        twist: twist(sent),
        frame: sent.frame,
        image_error: (out.visible_points > 0).then_some(ImageError {
            norm_px: out.error_norm,
            rms_px: out.error_rms,
        }),
        lyapunov: (out.visible_points > 0).then_some(out.lyapunov),
        lyapunov_decreased: out.lyapunov_decreased,
        condition_number: cond.is_finite().then_some(cond),
        min_singular_value: out.conditioning.min_singular_value,
        slowdown: out.slowdown,
        saturated: out.saturated,
        shaped: out.shaped,
        visible_points: out.visible_points as usize,
        estimator: estimator_status(out.estimator),
        depths,
        depth_std,
        error: None,
        detections: None,
    }
}
