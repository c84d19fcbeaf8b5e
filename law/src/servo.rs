//! The servo task: one control step of eq. (5) (known depths), eq. (9) (adaptive depths),
//! eq. (5) with the depth observer's estimates, or the classical fixed-depth IBVS, with the
//! safeguards a real robot needs around it.
//!
//! [`ServoLaw`] is the validated configuration; [`ServoState`] is everything that changes
//! from step to step. [`ServoLaw::step`] takes the state and one measurement and returns the
//! twist and a report; the new state is left in place. Nothing here does I/O, reads a clock
//! or allocates per step: every buffer is sized when the state is created.
//!
//! Order of one step, at measurement `k+1`:
//! 1. validate everything (an error leaves the state untouched);
//! 2. convert to image-plane coordinates and low-pass filter (optional);
//! 3. while a twist is being held (actuation delay, section 4) report and return it;
//! 4. adaptive law and observer, causal form: update `theta(k+1)` from the transition
//!    `k -> k+1`, with the twist the robot measured when the measurement carries one;
//! 5. accumulate `G^T G`, `G^T p~`, reduced to the axes the robot can move; measure the
//!    conditioning; halt or slow down near singularity; solve `u = -sigma G_d^+ p~`;
//!    saturate to the velocity limits; shape to the acceleration and jerk limits;
//! 6. adaptive law, lagged form: update `theta(k+1)` with `p(k) - p(k-1)` and `u(k)`;
//! 7. keep the estimates only if the step produced a twist.

use nalgebra::Vector3;

use crate::axes::AxisMask;
use crate::camera::{Distortion, ImagePoint, Intrinsics, PixelPoint};
use crate::convergence::ErrorFilter;
use crate::depth_estimator::{DepthEstimator, EstimatorOutcome, Transition};
use crate::error::{ConfigError, InputError};
use crate::filter::LowPass;
use crate::gain::AdaptiveGain;
use crate::interaction_matrix::{NormalEquationsBuilder, point_rows};
use crate::motion_shaping::{Commanded, MotionShaping};
use crate::pseudo_inverse::{Conditioning, conditioning_on, pseudo_inverse_times};
use crate::twist::{CameraTwist, VelocityLimits};
use crate::twist_frame::Frames;
use crate::{MAX_POINTS, MIN_POINTS};

/// Where the fixed-depth law evaluates the interaction matrix (ViSP's CURRENT, DESIRED, MEAN).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EvaluatedAt {
    Current,
    Desired,
    /// `(G(p) + G(p_d)) / 2`.
    Mean,
}

/// What the adaptive law uses for the displacement `p(k+1) - p(k)` in `d_i(k)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Displacement {
    /// The causal form: the update for `theta(k+1)` runs when `p(k+1)` arrives.
    Forward,
    /// The paper's experiment: `p(k) - p(k-1)` stands in for `p(k+1) - p(k)`.
    Lagged,
}

/// Which law a session runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Law {
    /// Eq. (5): every measurement carries the depth of each visible point.
    KnownDepth,
    /// Eq. (9)-(10): depths estimated online by a [`DepthEstimator`].
    Adaptive { difference: Displacement },
    /// Classical IBVS: one constant depth guess for every point (metres).
    FixedDepth { depth: f64, at: EvaluatedAt },
    /// Eq. (5) with the depths of a [`crate::DepthObserver`], updated in causal form.
    Observer,
}

impl Law {
    /// The law estimates depths, and its state needs an estimator.
    pub fn estimates_depth(&self) -> bool {
        matches!(self, Law::Adaptive { .. } | Law::Observer)
    }
}

/// Slow down as the condition number of `G_d` rises from `slow` to `halt` (MoveIt Servo's
/// scheme): the twist is scaled by `(halt - cond) / (halt - slow)`; at `halt` or above it is
/// zero.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SingularityThresholds {
    pub slow: f64,
    pub halt: f64,
}

impl SingularityThresholds {
    /// The speed factor in `[0, 1]` for a condition number.
    pub fn scale_for(&self, condition_number: f64) -> f64 {
        if condition_number <= self.slow {
            1.0
        } else if condition_number >= self.halt {
            0.0
        } else {
            (self.halt - condition_number) / (self.halt - self.slow)
        }
    }
}

/// Everything the law needs to know, fixed for the life of a session.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoConfig {
    pub intrinsics: Intrinsics,
    /// The lens's distortion, undone on every point (measured and desired) before anything
    /// else; `None` for none. A measured point it cannot be undone on (far outside the
    /// image, where the model folds back) counts as out of view.
    pub distortion: Option<Distortion>,
    /// Sample period `T` (s).
    pub period: f64,
    /// Control gain `sigma`; Proposition 1 needs `0 < sigma < 2`.
    pub sigma: f64,
    /// An adaptive gain in place of `sigma`, from each step's RMS image error; `None` for
    /// the fixed `sigma`.
    pub adaptive_gain: Option<AdaptiveGain>,
    pub law: Law,
    pub limits: VelocityLimits,
    /// The camera axes the robot can move; the law is solved on these alone.
    pub axes: AxisMask,
    /// Acceleration and jerk limits on the commanded twist; `None` for none (each twist is
    /// commanded as computed).
    pub shaping: Option<MotionShaping>,
    pub singularity: SingularityThresholds,
    /// Hold each computed twist for this many samples (`d + 1` for an actuation delay of `d`
    /// samples); at least 1.
    pub hold_samples: u32,
    /// Time from a measurement to the moment its twist takes effect on the robot (s), shorter
    /// than the (held) period. The causal adaptation then attributes the displacement
    /// `p(k+1) - p(k)` to the twist that really acted over it: `u(k-1)` for this long, `u(k)`
    /// for the rest. 0 (the paper's model) by default.
    pub actuation_delay: f64,
    /// Low-pass filter on the measured points; `None` for none.
    pub filter: Option<LowPass>,
    /// The step reports `Converged` when the RMS image error is below this (pixels).
    pub convergence_tolerance: f64,
    /// The standard deviation of each measured pixel coordinate that the convergence test
    /// allows for (pixels; the observer's `pixel_noise` in a session); 0 for exact points,
    /// when each step's own error is judged ([`crate::convergence`]).
    pub pixel_noise: f64,
    /// The frames the robot speaks in. The step works in the camera's; the limits bound
    /// the speed of the origin of the frame the twists are sent in.
    pub frames: Frames,
}

impl ServoConfig {
    /// `law` through a camera with `intrinsics`, everything else at a session's defaults,
    /// which are `proto::SessionConfig`'s (one source for the service and the library):
    /// `T = 0.08` s, `sigma = 0.1`, at most 0.1 m/s and 0.5 rad/s, slowing down from a
    /// condition number of 1e4 and halting at 1e5, no hold, no delay, no filter, converged
    /// below 0.5 px RMS. Change a field with struct update syntax:
    ///
    /// ```
    /// use servo_law::{Intrinsics, Law, ServoConfig, ServoLaw};
    /// let intrinsics = Intrinsics::new(800.0, 800.0, 320.0, 240.0).unwrap();
    /// let config = ServoConfig {
    ///     sigma: 0.5,
    ///     ..ServoConfig::new(intrinsics, Law::KnownDepth)
    /// };
    /// assert!(ServoLaw::new(config).is_ok());
    /// ```
    pub fn new(intrinsics: Intrinsics, law: Law) -> Self {
        let camera =
            proto::Camera::pinhole(intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy);
        let d = proto::SessionConfig::new(camera, MIN_POINTS);
        let filter = LowPass::new(d.filter_alpha)
            .ok()
            .filter(|f| f.alpha() > 0.0);
        Self {
            intrinsics,
            distortion: None,
            period: d.period,
            sigma: d.sigma,
            adaptive_gain: None,
            law,
            limits: VelocityLimits {
                max_linear: d.limits.max_linear,
                max_angular: d.limits.max_angular,
            },
            axes: AxisMask::ALL,
            shaping: None,
            singularity: SingularityThresholds {
                slow: d.singularity.slow,
                halt: d.singularity.halt,
            },
            hold_samples: d.hold_samples,
            actuation_delay: d.actuation_delay,
            filter,
            convergence_tolerance: d.convergence_tolerance,
            pixel_noise: 0.0,
            frames: Frames::default(),
        }
    }
}

/// One measurement: what the camera saw at sample `sequence`.
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    /// Increases by one per sample; a jump is a gap, an equal number a duplicate.
    pub sequence: u64,
    /// Pixels, one entry per session point; `None` for a point out of view.
    pub points: &'a [Option<PixelPoint>],
    /// Depths (m), one per point, for the known-depth law. The other laws do not use them,
    /// but they are checked all the same: every depth given must be finite and positive.
    pub depths: Option<&'a [Option<f64>]>,
    /// The camera twist the robot measured over the period that ended with this sample
    /// (from its encoders); when given, the estimators use it instead of the commanded one.
    pub velocity: Option<CameraTwist>,
}

/// Why a step produced the twist it did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// Servoing; estimates (if any) adapting.
    Tracking,
    /// The RMS image error is below the convergence tolerance.
    Converged,
    /// Servoing, but the depth estimates are frozen (too little translation to observe depth).
    Frozen,
    /// A twist computed earlier is being held (actuation delay).
    Holding,
    /// `G_d` is at or beyond the halt threshold: zero twist, estimates untouched.
    Singular,
    /// Fewer than four visible points: zero twist, estimates untouched.
    TooFewPoints,
    /// Above the convergence tolerance, and for [`STALL_STEPS`] computed twists in a row the
    /// law could act on almost none of the image error: it has settled on a wrong
    /// equilibrium (or on what the free axes cannot do), and will not reach the goal.
    Stalled,
}

/// Computed twists in a row, short of the goal and acting on almost none of the error, after
/// which a step says [`Status::Stalled`]: 2 s at 12.5 Hz.
pub const STALL_STEPS: u32 = 25;

/// "Almost none": the part of the image error in the range of `G_d` (the part `u` can
/// remove, `|G_d G_d^+ p~|`) below this fraction of what it would be for an error of pure
/// noise, `sqrt(k / 2n)` of `|p~|` for `k` free axes and `n` visible points. At a wrong
/// equilibrium it tends to zero; while servoing it stays near the whole error.
pub const STALL_FRACTION: f64 = 0.2;

/// What one step produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput {
    pub sequence: u64,
    pub twist: CameraTwist,
    pub status: Status,
    pub visible_points: u32,
    /// `|p~|` over the visible points, pixels; NaN with no point in view (there is no
    /// error to measure, and a NaN is below no tolerance).
    pub error_norm: f64,
    /// RMS of the per-point image error, pixels; NaN with no point in view.
    pub error_rms: f64,
    /// `V = |p~|^2` (eq. 6), image-plane units (pixels squared); NaN with no point in view.
    pub lyapunov: f64,
    /// Whether `V` fell since the previous sample; `None` when the two are not comparable
    /// (first sample, a gap, a new set-point, another set of visible points).
    pub lyapunov_decreased: Option<bool>,
    /// Conditioning of `G_d` at the last computed twist.
    pub conditioning: Conditioning,
    /// The singularity speed factor applied (1 = full speed).
    pub slowdown: f64,
    /// The twist was scaled down to the velocity limits.
    pub saturated: bool,
    /// The acceleration or jerk limit held the twist back from the one computed.
    pub shaped: bool,
    /// What the depth estimator did this step.
    pub estimator: EstimatorOutcome,
}

// Every caller moves the output out of the `Result`; up to 128 bytes the compiler copies it
// with a few vector moves, above that with a call to `memcpy`.
const _: () = assert!(std::mem::size_of::<Result<StepOutput, InputError>>() <= 128);

/// A validated configuration; steps any number of [`ServoState`]s.
#[derive(Debug, Clone, PartialEq)]
pub struct ServoLaw {
    config: ServoConfig,
    /// `fx / fy` and `fy / fx`, kept so that a step divides by neither.
    y_scale: f64,
    y_unscale: f64,
    /// How many axes the law may move.
    free_axes: f64,
    /// The point the limits bound the speed of, camera coordinates.
    limited_point: Vector3<f64>,
}

const NO_CONDITIONING: Conditioning = Conditioning {
    condition_number: f64::INFINITY,
    min_singular_value: 0.0,
};

impl ServoLaw {
    pub fn new(config: ServoConfig) -> Result<Self, ConfigError> {
        config.intrinsics.validate()?;
        if let Some(d) = &config.distortion {
            d.validate()?;
        }
        if !(config.period.is_finite() && config.period > 0.0) {
            return Err(ConfigError::Period(config.period));
        }
        if !(config.sigma > 0.0 && config.sigma < 2.0) {
            return Err(ConfigError::Sigma(config.sigma));
        }
        if let Some(gain) = &config.adaptive_gain {
            gain.validate()?;
        }
        if let Law::FixedDepth { depth, .. } = config.law
            && !(depth.is_finite() && depth > 0.0)
        {
            return Err(ConfigError::Law(
                "the fixed depth must be finite and positive",
            ));
        }
        let l = config.limits;
        if !(l.max_linear > 0.0 && l.max_angular > 0.0) {
            return Err(ConfigError::Limits("velocity limits must be positive"));
        }
        config.axes.validate()?;
        if let Some(shaping) = &config.shaping {
            shaping.validate()?;
        }
        let s = config.singularity;
        if !(s.slow >= 1.0 && s.halt > s.slow) {
            return Err(ConfigError::Limits(
                "singularity thresholds need 1 <= slow < halt",
            ));
        }
        if config.hold_samples == 0 {
            return Err(ConfigError::Law("hold_samples must be at least 1"));
        }
        let held = config.period * f64::from(config.hold_samples);
        if !(config.actuation_delay.is_finite()
            && config.actuation_delay >= 0.0
            && config.actuation_delay < held)
        {
            return Err(ConfigError::Law(
                "actuation_delay must be at least 0 and shorter than the period times hold_samples",
            ));
        }
        if !(config.convergence_tolerance.is_finite() && config.convergence_tolerance >= 0.0) {
            return Err(ConfigError::Law(
                "convergence tolerance must be finite, not negative",
            ));
        }
        if !(config.pixel_noise.is_finite() && config.pixel_noise >= 0.0) {
            return Err(ConfigError::Law("pixel noise must be finite, not negative"));
        }
        let k = config.intrinsics;
        Ok(Self {
            free_axes: config.axes.0.iter().filter(|&&a| a).count() as f64,
            limited_point: config.frames.limited_point(),
            config,
            y_scale: k.fx / k.fy,
            y_unscale: k.fy / k.fx,
        })
    }

    pub fn config(&self) -> &ServoConfig {
        &self.config
    }

    /// A pixel as the ideal pinhole camera sees it: the lens's distortion undone.
    #[inline]
    fn undistort(&self, pixel: PixelPoint) -> Option<PixelPoint> {
        match &self.config.distortion {
            None => Some(pixel),
            Some(d) => self.config.intrinsics.undistort_pixel(d, pixel),
        }
    }

    /// The period of one computed twist: `T` times the hold count.
    fn effective_period(&self) -> f64 {
        self.config.period * f64::from(self.config.hold_samples)
    }

    /// Checks a measurement against a state without stepping: `Ok` exactly when
    /// [`ServoLaw::step`] would accept it.
    pub fn check<E: DepthEstimator>(
        &self,
        state: &ServoState<E>,
        m: &Observation<'_>,
    ) -> Result<(), InputError> {
        let n = state.len();
        if m.points.len() != n {
            return Err(InputError::PointCount {
                expected: n,
                got: m.points.len(),
            });
        }
        if let Some(index) = m
            .points
            .iter()
            .position(|p| p.is_some_and(|p| !(p[0].is_finite() && p[1].is_finite())))
        {
            return Err(InputError::NonFinitePoint { index });
        }
        // Depths are checked whatever the law: the laws that do not use them ignore them,
        // but a depth that is not a depth says the sender is wrong.
        if let Some(depths) = m.depths {
            if depths.len() != n {
                return Err(InputError::DepthCount {
                    expected: n,
                    got: depths.len(),
                });
            }
            if let Some((index, z)) = depths
                .iter()
                .enumerate()
                .find_map(|(i, z)| z.filter(|z| !(z.is_finite() && *z > 0.0)).map(|z| (i, z)))
            {
                return Err(InputError::InvalidDepth { index, value: z });
            }
        }
        // With every point out of view the target is lost, whatever the law: the step
        // answers `TooFewPoints` with a zero twist rather than ask for depths of nothing.
        if self.config.law == Law::KnownDepth && m.points.iter().any(Option::is_some) {
            let depths = m.depths.ok_or(InputError::MissingDepths)?;
            if m.points
                .iter()
                .zip(depths)
                .any(|(p, z)| p.is_some() && z.is_none())
            {
                return Err(InputError::MissingDepths);
            }
        }
        if let Some(v) = &m.velocity
            && !v
                .linear
                .iter()
                .chain(v.angular.iter())
                .all(|c| c.is_finite())
        {
            return Err(InputError::NonFiniteVelocity);
        }
        if !state.has_desired {
            return Err(InputError::NoSetpoint);
        }
        if state.last_sequence == Some(m.sequence) {
            return Err(InputError::DuplicateSequence(m.sequence));
        }
        Ok(())
    }

    /// Sets the desired image points `p_d` (pixels, every point present). The next step will
    /// not use the prediction-error term, since `p~` changed under it.
    pub fn set_desired<E: DepthEstimator>(
        &self,
        state: &mut ServoState<E>,
        desired: &[PixelPoint],
    ) -> Result<(), InputError> {
        if desired.len() != state.len() {
            return Err(InputError::PointCount {
                expected: state.len(),
                got: desired.len(),
            });
        }
        if let Some(index) = desired
            .iter()
            .position(|p| !(p[0].is_finite() && p[1].is_finite()))
        {
            return Err(InputError::NonFinitePoint { index });
        }
        let mut converted = [[0.0; 2]; MAX_POINTS];
        for (index, (dst, src)) in converted.iter_mut().zip(desired).enumerate() {
            let ideal = self
                .undistort(*src)
                .ok_or(InputError::CannotUndistort { index })?;
            *dst = self.config.intrinsics.to_image_plane(ideal);
        }
        state.desired.copy_from_slice(&converted[..desired.len()]);
        state.has_desired = true;
        state.interrupt();
        Ok(())
    }

    /// One control step. On error the state is exactly as it was.
    pub fn step<E: DepthEstimator>(
        &self,
        state: &mut ServoState<E>,
        m: &Observation<'_>,
    ) -> Result<StepOutput, InputError> {
        self.check(state, m)?;
        let consecutive = state.last_sequence.map(|s| s.wrapping_add(1)) == Some(m.sequence);
        if !consecutive {
            state.chain_intact = false;
        }
        state.last_sequence = Some(m.sequence);
        state.measured.add(m.velocity.as_ref());
        // What moved the camera into this sample: read by the noise measurement and by the
        // causal update, found once.
        let acting = self.acting_twist(state);
        let mut out = self.observe(state, m, consecutive, &acting);

        if state.hold_remaining > 0 && consecutive {
            state.hold_remaining -= 1;
            out.twist = state.prev_twist;
            out.status = Status::Holding;
            return Ok(out);
        }
        if (out.visible_points as usize) < MIN_POINTS {
            out.status = Status::TooFewPoints;
            out.conditioning = NO_CONDITIONING;
            self.finish_without_motion(state, &mut out);
            return Ok(out);
        }
        if let Some(known) = m.depths.filter(|_| self.config.law == Law::KnownDepth) {
            for ((theta, z), seen) in state.thetas.iter_mut().zip(known).zip(&state.visible) {
                if let (true, Some(z)) = (seen, z) {
                    *theta = 1.0 / z;
                }
            }
        }
        let estimator = self.causal_update(state, &acting);
        let Some(twist) = self.twist(state, &mut out) else {
            out.status = Status::Singular;
            out.estimator = EstimatorOutcome::NotRun;
            self.finish_without_motion(state, &mut out);
            return Ok(out);
        };
        let twist = self.shape(state, &twist, &mut out);
        out.estimator = self.lagged_update(state, &twist).unwrap_or(estimator);
        if let (Some(estimator), Some(candidate)) = (&mut state.estimator, &mut state.candidate) {
            std::mem::swap(estimator, candidate);
        }
        let converged = state.error_filter.converged(
            out.error_rms,
            self.config.convergence_tolerance,
            self.config.pixel_noise,
        );
        state.stalled_steps = match (converged, self.acts_on_too_little(state, &out)) {
            (false, true) => state.stalled_steps.saturating_add(1),
            _ => 0,
        };
        out.status = if converged {
            Status::Converged
        } else if state.stalled_steps >= STALL_STEPS {
            Status::Stalled
        } else if out.estimator == EstimatorOutcome::Frozen {
            Status::Frozen
        } else {
            Status::Tracking
        };
        state.remember_sample(twist);
        state.hold_remaining = self.config.hold_samples - 1;
        Ok(out)
    }

    /// Takes in the measured points (image plane, filtered) and their errors, and reports
    /// the image error and `V` of the step, with a zero twist for now.
    #[inline(always)]
    fn observe<E: DepthEstimator>(
        &self,
        state: &mut ServoState<E>,
        m: &Observation<'_>,
        consecutive: bool,
        acting: &CameraTwist,
    ) -> StepOutput {
        let k = &self.config.intrinsics;
        let mut same_visible_set = consecutive && state.last_lyapunov.is_some();
        let mut visible_points = 0u32;
        let mut lyapunov = 0.0;
        let mut error_px_sq = 0.0;
        // How far each point moved since the previous sample beyond what the twist that
        // acted predicts (eq. 4): the noise, for the convergence test.
        let mut change_px_sq = 0.0;
        let noise_aware = self.config.pixel_noise > 0.0;
        let flow_twist = if noise_aware {
            (acting.to_vector() * self.config.period).into()
        } else {
            [0.0; 6]
        };
        let f = k.focal();
        for i in 0..state.len() {
            let now = m.points[i]
                .and_then(|px| self.undistort(px))
                .map(|px| [px[0] - k.cx, (px[1] - k.cy) * self.y_scale]);
            same_visible_set &= state.visible[i] == now.is_some();
            if let Some(p) = now {
                let before = state.current[i];
                state.current[i] = match self.config.filter {
                    Some(lp) if consecutive && state.visible[i] => lp.apply(state.current[i], p),
                    _ => p,
                };
                if noise_aware && state.visible[i] {
                    let theta = state
                        .estimator
                        .as_ref()
                        .map_or(state.thetas[i], |e| e.inverse_depths()[i]);
                    let (rx, ry) = point_rows(before, theta, f);
                    let dot =
                        |r: &[f64; 6]| r.iter().zip(&flow_twist).map(|(a, b)| a * b).sum::<f64>();
                    let now = state.current[i];
                    let dx = now[0] - before[0] - dot(&rx);
                    let dy = (now[1] - before[1] - dot(&ry)) * self.y_unscale;
                    change_px_sq += dx * dx + dy * dy;
                }
                let d = state.desired[i];
                let e = [state.current[i][0] - d[0], state.current[i][1] - d[1]];
                state.errors[i] = e;
                lyapunov += e[0] * e[0] + e[1] * e[1];
                let ey_px = e[1] * self.y_unscale;
                error_px_sq += e[0] * e[0] + ey_px * ey_px;
                visible_points += 1;
            }
            state.visible[i] = now.is_some();
        }
        let (error_rms, error_norm) = if visible_points > 0 {
            let n = f64::from(visible_points);
            let change = same_visible_set.then_some(change_px_sq / n);
            state.error_filter.update(error_px_sq / n, change);
            ((error_px_sq / n).sqrt(), error_px_sq.sqrt())
        } else {
            lyapunov = f64::NAN;
            (f64::NAN, f64::NAN)
        };
        let lyapunov_decreased = if same_visible_set && visible_points > 0 {
            state.last_lyapunov.map(|last| lyapunov < last)
        } else {
            None
        };
        state.last_lyapunov = Some(lyapunov);
        StepOutput {
            sequence: m.sequence,
            twist: CameraTwist::ZERO,
            status: Status::Tracking,
            visible_points,
            error_norm,
            error_rms,
            lyapunov,
            lyapunov_decreased,
            conditioning: state.last_conditioning,
            slowdown: 1.0,
            saturated: false,
            shaped: false,
            estimator: EstimatorOutcome::NotRun,
        }
    }

    /// The causal form of eq. (9): `theta(k+1)` from the transition `k -> k+1`, into the
    /// candidate estimator, before `u(k+1)` is computed with it.
    #[inline(always)]
    fn causal_update<E: DepthEstimator>(
        &self,
        state: &mut ServoState<E>,
        acting: &CameraTwist,
    ) -> EstimatorOutcome {
        let (Some(estimator), Some(candidate)) = (&state.estimator, &mut state.candidate) else {
            return EstimatorOutcome::NotRun;
        };
        candidate.clone_from(estimator);
        let forward = Law::Adaptive {
            difference: Displacement::Forward,
        };
        let causal = self.config.law == forward || self.config.law == Law::Observer;
        if !causal || !state.has_prev {
            return EstimatorOutcome::NotRun;
        }
        self.update_candidate(state, false, acting)
            .unwrap_or(EstimatorOutcome::NotRun)
    }

    /// The twist that acted over the transition into this sample: the robot's measurement of
    /// it, or else u(k-1) until the delay, then u(k).
    #[inline(always)]
    fn acting_twist<E>(&self, state: &ServoState<E>) -> CameraTwist {
        state.measured.mean().unwrap_or_else(|| {
            let a = self.config.actuation_delay / self.effective_period();
            CameraTwist {
                linear: state.prev_twist.linear * (1.0 - a) + state.acting_before.linear * a,
                angular: state.prev_twist.angular * (1.0 - a) + state.acting_before.angular * a,
            }
        })
    }

    /// Runs the candidate estimator over the transition from the previous sample to this
    /// one, with `twist` as what acted over it; `C_i` and `B_i` at this sample (`lagged`)
    /// or at the previous one (causal). `None` for a law without an estimator.
    #[inline(always)]
    fn update_candidate<E: DepthEstimator>(
        &self,
        state: &mut ServoState<E>,
        lagged: bool,
        twist: &CameraTwist,
    ) -> Option<EstimatorOutcome> {
        let ServoState {
            candidate,
            transition,
            current,
            visible,
            errors,
            prev_points,
            prev_errors,
            prev_visible,
            chain_intact,
            ..
        } = state;
        let candidate = candidate.as_mut()?;
        // Only the paper's law reads the flow; the observer keeps its own image points.
        let adaptive = matches!(self.config.law, Law::Adaptive { .. });
        transition.prepare(
            *chain_intact && adaptive,
            (current, visible),
            (prev_points, prev_visible),
        );
        let (points, errors) = if lagged {
            (&current[..], &errors[..])
        } else {
            (&prev_points[..], &prev_errors[..])
        };
        Some(candidate.update(&Transition {
            focal: self.config.intrinsics.focal(),
            period: self.effective_period(),
            points,
            errors,
            flow: chain_intact.then_some(&transition.flow[..]),
            usable: &transition.usable,
            after: current,
            visible_after: visible,
            twist,
        }))
    }

    /// Eq. (5) with the step's inverse depths: `u = -sigma G_d^+ p~`, slowed down near
    /// singularity and scaled to the velocity limits; `None` at or past the halt threshold.
    /// Fills in the conditioning, slowdown and saturation of `out`.
    #[inline(always)]
    fn twist<E: DepthEstimator>(
        &self,
        state: &mut ServoState<E>,
        out: &mut StepOutput,
    ) -> Option<CameraTwist> {
        let cfg = &self.config;
        let f = cfg.intrinsics.focal();
        let period = self.effective_period();
        let thetas: &[f64] = match &state.candidate {
            Some(candidate) => candidate.inverse_depths(),
            None => &state.thetas,
        };
        let mut ne = NormalEquationsBuilder::new();
        for (i, &theta) in thetas.iter().enumerate() {
            if state.visible[i] {
                ne.add_point(&self.rows(state, i, theta, f), state.errors[i]);
            }
        }
        let mut ne = ne.finish();
        if !cfg.axes.is_all() {
            cfg.axes.reduce(&mut ne);
        }
        // The solve does not need the conditioning; started first, its dependent chain runs
        // beside the Jacobi rounds. Its result is dropped when the conditioning halts.
        let solution = pseudo_inverse_times(&ne, period);
        // |G_d G_d^+ p~|^2 = T (G^T p~) . (G_d^+ p~), in the image-plane units of V.
        state.acted_on = solution.map_or(0.0, |x| period * ne.rhs.dot(&x));
        let cond = conditioning_on(&ne.gram, period, &cfg.axes);
        state.last_conditioning = cond;
        out.conditioning = cond;
        let slowdown = cfg.singularity.scale_for(cond.condition_number);
        let solution = solution.filter(|_| slowdown > 0.0)?;
        let gain = cfg.adaptive_gain.map_or(cfg.sigma, |g| g.at(out.error_rms));
        let unlimited = CameraTwist::from_vector(&(solution * (-gain * slowdown)));
        let saturation = cfg.limits.scale_for(&unlimited.at(&self.limited_point));
        let twist = if saturation < 1.0 {
            unlimited.scaled(saturation)
        } else {
            unlimited
        };
        out.twist = twist;
        out.slowdown = slowdown;
        out.saturated = saturation < 1.0;
        Some(twist)
    }

    /// Whether the last computed twist acted on less of the image error than
    /// [`Status::Stalled`] allows: `|G_d G_d^+ p~| / |p~| < STALL_FRACTION sqrt(k / 2n)`,
    /// squared so that a step takes no square root or division for it.
    #[inline(always)]
    fn acts_on_too_little<E>(&self, state: &ServoState<E>, out: &StepOutput) -> bool {
        let n = f64::from(out.visible_points);
        state.acted_on * 2.0 * n < STALL_FRACTION * STALL_FRACTION * self.free_axes * out.lyapunov
    }

    /// The twist to command for the computed `twist`: within the acceleration and jerk
    /// limits from the last one commanded, when the session has them.
    #[inline(always)]
    fn shape<E>(
        &self,
        state: &mut ServoState<E>,
        twist: &CameraTwist,
        out: &mut StepOutput,
    ) -> CameraTwist {
        let Some(shaping) = &self.config.shaping else {
            return *twist;
        };
        let (shaped, limited) = shaping.shape(
            twist,
            &mut state.commanded,
            self.effective_period(),
            &self.limited_point,
        );
        out.twist = shaped;
        out.shaped = limited;
        shaped
    }

    /// Point `i`'s two rows of `G`, where the law evaluates them.
    #[inline(always)]
    fn rows<E>(&self, state: &ServoState<E>, i: usize, theta: f64, f: f64) -> ([f64; 6], [f64; 6]) {
        match self.config.law {
            Law::FixedDepth {
                at: EvaluatedAt::Desired,
                ..
            } => point_rows(state.desired[i], theta, f),
            Law::FixedDepth {
                at: EvaluatedAt::Mean,
                ..
            } => {
                let (cx, cy) = point_rows(state.current[i], theta, f);
                let (dx, dy) = point_rows(state.desired[i], theta, f);
                (
                    std::array::from_fn(|j| 0.5 * (cx[j] + dx[j])),
                    std::array::from_fn(|j| 0.5 * (cy[j] + dy[j])),
                )
            }
            _ => point_rows(state.current[i], theta, f),
        }
    }

    /// The paper's lagged form: `theta(k+1)` from `p(k) - p(k-1)` and `u(k)`, after `u(k)`.
    /// `None` for the other laws.
    #[inline(always)]
    fn lagged_update<E: DepthEstimator>(
        &self,
        state: &mut ServoState<E>,
        twist: &CameraTwist,
    ) -> Option<EstimatorOutcome> {
        let lagged = Law::Adaptive {
            difference: Displacement::Lagged,
        };
        if self.config.law != lagged || !state.has_prev {
            return None;
        }
        // p(k) - p(k-1) answers to the twist measured over that period, when there is one.
        let acting = state.measured.mean().unwrap_or(*twist);
        self.update_candidate(state, true, &acting)
    }

    /// A step that stops the law: a zero twist (or, under acceleration limits, one step of
    /// the ramp down to it); the estimates stay, the sample becomes the previous one. The
    /// estimates did not follow the transition into this sample, so the next one starts a
    /// new chain: an estimator that tracks the image points re-anchors them rather than take
    /// this transition's motion for none.
    fn finish_without_motion<E: DepthEstimator>(
        &self,
        state: &mut ServoState<E>,
        out: &mut StepOutput,
    ) {
        out.twist = CameraTwist::ZERO;
        out.slowdown = 0.0;
        state.stalled_steps = 0;
        let twist = self.shape(state, &CameraTwist::ZERO, out);
        state.remember_sample(twist);
        state.chain_intact = false;
        state.hold_remaining = 0;
    }
}

/// What the estimator reads of a transition between two samples, kept in buffers sized once.
#[derive(Debug, Clone, PartialEq)]
struct TransitionBuffers {
    /// `p(now) - p(previous)` (only read when the chain of samples is intact).
    flow: Vec<ImagePoint>,
    /// Visible in both samples.
    usable: Vec<bool>,
}

impl TransitionBuffers {
    fn new(n: usize) -> Self {
        Self {
            flow: vec![[0.0; 2]; n],
            usable: vec![false; n],
        }
    }

    fn prepare(
        &mut self,
        intact: bool,
        (current, visible): (&[ImagePoint], &[bool]),
        (previous, previously_visible): (&[ImagePoint], &[bool]),
    ) {
        if intact {
            for ((d, c), p) in self.flow.iter_mut().zip(current).zip(previous) {
                *d = [c[0] - p[0], c[1] - p[1]];
            }
        }
        for ((u, now), before) in self.usable.iter_mut().zip(visible).zip(previously_visible) {
            *u = *now && *before;
        }
    }
}

/// The robot's measured twists since the last computed twist, averaged over the samples it
/// was held for; usable only when every one of those samples carried one.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct MeasuredVelocity {
    sum: CameraTwist,
    samples: u32,
    missing: bool,
}

impl MeasuredVelocity {
    fn add(&mut self, v: Option<&CameraTwist>) {
        match v {
            Some(v) => {
                self.sum.linear += v.linear;
                self.sum.angular += v.angular;
                self.samples += 1;
            }
            None => self.missing = true,
        }
    }

    fn mean(&self) -> Option<CameraTwist> {
        (self.samples > 0 && !self.missing).then(|| self.sum.scaled(1.0 / f64::from(self.samples)))
    }
}

/// Everything that changes from step to step for one session. Buffers are sized once, at
/// creation, for the session's number of points.
#[derive(Debug, Clone, PartialEq)]
pub struct ServoState<E> {
    desired: Vec<ImagePoint>,
    has_desired: bool,
    /// The latest (filtered) image-plane points and which were visible.
    current: Vec<ImagePoint>,
    visible: Vec<bool>,
    errors: Vec<ImagePoint>,
    /// Inverse depths used by the laws without an estimator: supplied or fixed; 0 = unknown.
    thetas: Vec<f64>,
    estimator: Option<E>,
    /// Scratch copy of the estimator for the update of a step that may yet be refused.
    candidate: Option<E>,
    /// The sample of the last computed twist, `k`, and that twist `u(k)`.
    prev_points: Vec<ImagePoint>,
    prev_errors: Vec<ImagePoint>,
    prev_visible: Vec<bool>,
    prev_twist: CameraTwist,
    /// The twist before `prev_twist`: what still acted for the actuation delay after `k`.
    acting_before: CameraTwist,
    has_prev: bool,
    /// What the robot measured of the twist since the last computed one.
    measured: MeasuredVelocity,
    transition: TransitionBuffers,
    last_sequence: Option<u64>,
    /// Every sample since the last computed twist was consecutive, with no reset or new
    /// set-point: the measured displacement can be trusted.
    chain_intact: bool,
    hold_remaining: u32,
    last_lyapunov: Option<f64>,
    last_conditioning: Conditioning,
    /// Point `i`'s estimate has started from a measured depth since the last reset.
    seeded: Vec<bool>,
    /// What the robot was last commanded, for motion shaping: kept over a reset and a new
    /// set-point, which the robot does not stop for.
    commanded: Commanded,
    /// The smoothed image error the convergence test judges under noise.
    error_filter: ErrorFilter,
    /// `|G_d G_d^+ p~|^2` at the last computed twist: the part of `V` it acted on; and how
    /// many computed twists in a row acted on too little of it.
    acted_on: f64,
    stalled_steps: u32,
}

impl<E: DepthEstimator> ServoState<E> {
    /// A state for `n` points. The adaptive law needs an estimator with `n` estimates; the
    /// other laws take `None`.
    pub fn new(law: &ServoLaw, n: usize, estimator: Option<E>) -> Result<Self, ConfigError> {
        if !(MIN_POINTS..=MAX_POINTS).contains(&n) {
            return Err(ConfigError::PointCount(n));
        }
        let estimates = law.config.law.estimates_depth();
        match &estimator {
            None if estimates => {
                return Err(ConfigError::Law(
                    "the adaptive and observer laws need an estimator",
                ));
            }
            Some(_) if !estimates => {
                return Err(ConfigError::Law(
                    "only the adaptive and observer laws take an estimator",
                ));
            }
            Some(e) if e.inverse_depths().len() != n => {
                return Err(ConfigError::Law(
                    "the estimator must have one estimate per point",
                ));
            }
            _ => {}
        }
        let theta0 = match law.config.law {
            Law::FixedDepth { depth, .. } => 1.0 / depth,
            _ => 0.0,
        };
        Ok(Self {
            desired: vec![[0.0; 2]; n],
            has_desired: false,
            current: vec![[0.0; 2]; n],
            visible: vec![false; n],
            errors: vec![[0.0; 2]; n],
            thetas: vec![theta0; n],
            candidate: estimator.clone(),
            estimator,
            prev_points: vec![[0.0; 2]; n],
            prev_errors: vec![[0.0; 2]; n],
            prev_visible: vec![false; n],
            prev_twist: CameraTwist::ZERO,
            acting_before: CameraTwist::ZERO,
            has_prev: false,
            measured: MeasuredVelocity::default(),
            transition: TransitionBuffers::new(n),
            last_sequence: None,
            chain_intact: false,
            hold_remaining: 0,
            last_lyapunov: None,
            last_conditioning: NO_CONDITIONING,
            seeded: vec![false; n],
            commanded: Commanded::REST,
            error_filter: ErrorFilter::default(),
            acted_on: 0.0,
            stalled_steps: 0,
        })
    }

    /// Starts each point not started yet since the last reset from its depth in `priors`
    /// (m, and its standard deviation; `None` where there is none): a point's first measured
    /// depth seeds its estimate, and the estimator goes on from there. Returns how many it
    /// seeded; none for a law without an estimator, or with `priors` of the wrong length.
    pub fn seed_depths(
        &mut self,
        priors: impl ExactSizeIterator<Item = Option<(f64, f64)>>,
    ) -> usize {
        let Some(estimator) = &mut self.estimator else {
            return 0;
        };
        if priors.len() != self.seeded.len() {
            return 0;
        }
        let mut count = 0;
        for (i, (prior, seeded)) in priors.zip(&mut self.seeded).enumerate() {
            if let (Some((depth, std)), false) = (prior, *seeded)
                && depth.is_finite()
                && depth > 0.0
                && std.is_finite()
                && std > 0.0
            {
                estimator.seed(i, depth, std);
                *seeded = true;
                count += 1;
            }
        }
        count
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.desired.len()
    }

    pub fn is_empty(&self) -> bool {
        self.desired.is_empty()
    }

    /// The inverse depths the law uses: the estimator's, the supplied ones (0 until a point's
    /// depth has been given) or the fixed guess.
    pub fn inverse_depths(&self) -> &[f64] {
        match &self.estimator {
            Some(e) => e.inverse_depths(),
            None => &self.thetas,
        }
    }

    /// Depth of point `i` in metres, if known.
    pub fn depth(&self, i: usize) -> Option<f64> {
        let theta = *self.inverse_depths().get(i)?;
        (theta > 0.0).then(|| 1.0 / theta)
    }

    pub fn estimator(&self) -> Option<&E> {
        self.estimator.as_ref()
    }

    /// Mutable access for restoring saved estimates; the next step skips the prediction term.
    /// Restored estimates were learned: no depth prior replaces them until a reset.
    pub fn estimator_mut(&mut self) -> Option<&mut E> {
        self.interrupt();
        self.seeded.fill(true);
        self.estimator.as_mut()
    }

    /// The desired points in pixels of the ideal pinhole camera (the lens's distortion
    /// undone), once set.
    pub fn desired_pixels(
        &self,
        intrinsics: &Intrinsics,
    ) -> Option<impl Iterator<Item = PixelPoint> + '_> {
        let k = *intrinsics;
        self.has_desired
            .then(|| self.desired.iter().map(move |p| k.to_pixels(*p)))
    }

    pub fn last_sequence(&self) -> Option<u64> {
        self.last_sequence
    }

    /// Marks a discontinuity (a stale robot, a reconnection): the next step does not use the
    /// prediction-error term, and does not hold an old twist.
    pub fn interrupt(&mut self) {
        self.chain_intact = false;
        self.hold_remaining = 0;
        self.last_lyapunov = None;
        self.stalled_steps = 0;
    }

    /// Forgets the image points seen so far, for a camera model that changed under them:
    /// the next sample starts the filter and the estimators' image points again, and the
    /// depths learned are kept. The set-point must be set again, in the new model's terms.
    pub fn forget_points(&mut self) {
        self.visible.fill(false);
        self.interrupt();
    }

    /// The robot is at rest (it stopped sending, and its own watchdog stopped it): motion
    /// shaping ramps the next twist up from zero.
    pub fn assume_at_rest(&mut self) {
        self.commanded = Commanded::REST;
    }

    /// Back to the initial estimates and no history; the set-point is kept. The twist
    /// last commanded is kept too: under acceleration limits the next one ramps from it.
    pub fn reset(&mut self) {
        if let Some(e) = &mut self.estimator {
            e.reset();
        }
        self.has_prev = false;
        self.measured = MeasuredVelocity::default();
        self.prev_twist = CameraTwist::ZERO;
        self.acting_before = CameraTwist::ZERO;
        self.last_sequence = None;
        self.visible.fill(false);
        self.last_conditioning = NO_CONDITIONING;
        self.seeded.fill(false);
        self.interrupt();
    }

    fn remember_sample(&mut self, twist: CameraTwist) {
        self.prev_points.copy_from_slice(&self.current);
        self.prev_errors.copy_from_slice(&self.errors);
        self.prev_visible.copy_from_slice(&self.visible);
        self.acting_before = self.prev_twist;
        self.prev_twist = twist;
        self.has_prev = true;
        self.chain_intact = true;
        self.measured = MeasuredVelocity::default();
    }
}
