//! A depth observer: one extended Kalman filter per point on `[p_x, p_y, theta]`.
//!
//! The paper calls better depth estimation future work; this is ours. A static point seen by
//! a camera moving with twist `u = [v; w]` obeys known dynamics: its image point moves as
//! eq. (2) says, and its inverse depth as
//!
//! ```text
//! d theta / dt = theta^2 v_z + theta (w_x p_y - w_y p_x) / f
//! ```
//!
//! ([`inverse_depth_rate`]). The filter predicts each point through the exact rigid motion
//! of a constant twist over the transition ([`CameraTwist::motion_over`]), so there is no
//! discretisation error at 80 ms, and corrects with the measured image point. The image
//! point is part of the state, not a given, so pixel noise enters once per sample as white
//! noise and the reported uncertainty is honest (a filter on `theta` alone, fed the flow
//! `p(k+1) - p(k)`, sees each sample's noise twice, with opposite signs, and cannot be).
//!
//! What it guarantees:
//! - without translation across a point's ray the measurement does not depend on `theta`:
//!   nothing is learned and the reported uncertainty does not fall;
//! - a point out of view is predicted through the motion and corrected again when it comes
//!   back; a gap in the samples, a reset or a new set-point re-anchors the image point and
//!   keeps what was learned of the depth;
//! - an innovation beyond [`OUTLIER_GATE`] standard deviations is down-weighted so that it
//!   moves the state by at most that much (a sample that disagrees with the twist, say the
//!   arm did not move, cannot throw an estimate to a bound);
//! - every estimate stays in `[1/z_max, 1/z_min]`.

use nalgebra::{Matrix3, Vector3};

use crate::camera::ImagePoint;
use crate::depth_estimator::{DepthEstimator, EstimatorOutcome, Transition};
use crate::error::ConfigError;
use crate::twist::CameraTwist;

/// Innovations beyond this many standard deviations (Mahalanobis) are down-weighted to it.
pub const OUTLIER_GATE: f64 = 3.0;

/// `d theta / dt` of a static point at `p` (image plane, pixels) and inverse depth `theta`
/// (1/m) under the camera twist `u`, focal length `f` (pixels).
pub fn inverse_depth_rate(p: ImagePoint, theta: f64, f: f64, u: &CameraTwist) -> f64 {
    let w = u.angular;
    theta * theta * u.linear.z + theta * (w.x * p[1] - w.y * p[0]) / f
}

/// Noise model, prior and bounds of the observer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObserverConfig {
    /// Standard deviation of the measured image points (pixels), `> 0`.
    pub pixel_noise: f64,
    /// Relative error of the twist that moved the camera (the commanded or the measured
    /// twist against the real motion), `>= 0`: it makes the predicted motion of every point
    /// uncertain in proportion to its size.
    pub velocity_noise: f64,
    /// Freeze-report threshold (m/s): below it the step reports the estimates frozen.
    pub freeze_below: f64,
    /// Nearest depth an estimate may take (m), `> 0`.
    pub z_min: f64,
    /// Farthest depth an estimate may take (m), `> z_min`, finite.
    pub z_max: f64,
}

impl Default for ObserverConfig {
    /// A session's defaults: 0.5 px of pixel noise, 10 % twist error, frozen below
    /// 0.5 mm/s, depths in `[0.05, 10]` m.
    fn default() -> Self {
        Self {
            pixel_noise: 0.5,
            velocity_noise: 0.1,
            freeze_below: 5e-4,
            z_min: 0.05,
            z_max: 10.0,
        }
    }
}

impl ObserverConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(self.pixel_noise.is_finite() && self.pixel_noise > 0.0) {
            return Err(ConfigError::Observer(
                "pixel_noise must be finite and positive",
            ));
        }
        if !(self.velocity_noise.is_finite() && self.velocity_noise >= 0.0) {
            return Err(ConfigError::Observer(
                "velocity_noise must be finite and not negative",
            ));
        }
        if !(self.freeze_below.is_finite() && self.freeze_below >= 0.0) {
            return Err(ConfigError::Observer(
                "freeze_below must be finite and not negative",
            ));
        }
        if !(self.z_min.is_finite() && self.z_min > 0.0 && self.z_max.is_finite()) {
            return Err(ConfigError::Observer(
                "z_min and z_max must be finite and z_min positive",
            ));
        }
        if self.z_max <= self.z_min {
            return Err(ConfigError::Observer("z_max must be greater than z_min"));
        }
        Ok(())
    }

    fn theta_bounds(&self) -> (f64, f64) {
        (1.0 / self.z_max, 1.0 / self.z_min)
    }
}

/// One point's filter: the state `[p_x, p_y, theta]` and its covariance (upper triangle).
#[derive(Debug, Clone, Copy, PartialEq)]
struct PointFilter {
    p: ImagePoint,
    /// `[xx, xy, xt, yy, yt, tt]`.
    cov: [f64; 6],
    /// The image point has been seen since the last reset or re-anchoring.
    anchored: bool,
}

/// The observer: one filter per point, the inverse depths kept contiguous for the law.
#[derive(Debug, PartialEq)]
pub struct DepthObserver {
    config: ObserverConfig,
    initial: Vec<f64>,
    initial_variance: Vec<f64>,
    theta: Vec<f64>,
    filters: Vec<PointFilter>,
}

impl Clone for DepthObserver {
    fn clone(&self) -> Self {
        Self {
            config: self.config,
            initial: self.initial.clone(),
            initial_variance: self.initial_variance.clone(),
            theta: self.theta.clone(),
            filters: self.filters.clone(),
        }
    }

    /// Reuses the buffers: the law clones the estimator every step and must not allocate.
    fn clone_from(&mut self, source: &Self) {
        self.config = source.config;
        self.initial.clone_from(&source.initial);
        self.initial_variance.clone_from(&source.initial_variance);
        self.theta.clone_from(&source.theta);
        self.filters.clone_from(&source.filters);
    }
}

impl DepthObserver {
    /// Starts point `i` at `initial_depths[i]` metres (within `[z_min, z_max]`) with a
    /// standard deviation of `initial_std[i]` metres, linearised to inverse depth
    /// (`sigma_theta = sigma_z / z^2`).
    pub fn new(
        config: ObserverConfig,
        initial_depths: &[f64],
        initial_std: &[f64],
    ) -> Result<Self, ConfigError> {
        config.validate()?;
        if initial_depths.is_empty() || initial_std.len() != initial_depths.len() {
            return Err(ConfigError::Observer(
                "one initial depth and one standard deviation per point are needed",
            ));
        }
        if initial_depths
            .iter()
            .any(|z| !(z.is_finite() && *z >= config.z_min && *z <= config.z_max))
        {
            return Err(ConfigError::Observer(
                "initial depths must be finite and within [z_min, z_max]",
            ));
        }
        if initial_std.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(ConfigError::Observer(
                "initial depth standard deviations must be finite and positive",
            ));
        }
        let initial: Vec<f64> = initial_depths.iter().map(|z| 1.0 / z).collect();
        let initial_variance: Vec<f64> = initial_depths
            .iter()
            .zip(initial_std)
            .map(|(z, s)| (s / (z * z)).powi(2))
            .collect();
        let mut observer = Self {
            config,
            theta: initial.clone(),
            filters: vec![
                PointFilter {
                    p: [0.0; 2],
                    cov: [0.0; 6],
                    anchored: false,
                };
                initial.len()
            ],
            initial,
            initial_variance,
        };
        observer.reset();
        Ok(observer)
    }

    pub fn config(&self) -> &ObserverConfig {
        &self.config
    }

    /// Replaces the estimates (a restored session), clamped into the bounds, each with its
    /// initial uncertainty: the store keeps estimates, not their covariances.
    pub fn restore(&mut self, inverse_depths: &[f64]) -> Result<(), ConfigError> {
        if inverse_depths.len() != self.theta.len() || inverse_depths.iter().any(|t| !t.is_finite())
        {
            return Err(ConfigError::Observer(
                "restored estimates must be finite, one per point",
            ));
        }
        self.reset();
        let (lo, hi) = self.config.theta_bounds();
        for (dst, src) in self.theta.iter_mut().zip(inverse_depths) {
            *dst = src.clamp(lo, hi);
        }
        Ok(())
    }

    /// The variance of point `i`'s inverse depth (1/m^2).
    pub fn inverse_depth_variance_of(&self, i: usize) -> f64 {
        self.filters[i].cov[5]
    }
}

impl DepthEstimator for DepthObserver {
    fn inverse_depths(&self) -> &[f64] {
        &self.theta
    }

    fn inverse_depth_variance(&self, i: usize) -> Option<f64> {
        self.filters.get(i).map(|f| f.cov[5])
    }

    fn update(&mut self, t: &Transition<'_>) -> EstimatorOutcome {
        if t.flow.is_none() {
            // The motion since the last sample is not known: start the image points again
            // from what is seen now, keep what was learned of the depths.
            for i in 0..self.filters.len() {
                self.filters[i].anchored = false;
                if t.visible_after[i] {
                    self.anchor(i, t.after[i]);
                }
            }
            return EstimatorOutcome::Updated {
                points: 0,
                prediction: false,
            };
        }
        let motion = t.twist.motion_over(t.period);
        let updated = self.filter_points(t, &motion);
        if t.twist.linear.norm() < self.config.freeze_below {
            return EstimatorOutcome::Frozen;
        }
        EstimatorOutcome::Updated {
            points: updated,
            prediction: true,
        }
    }

    fn seed(&mut self, i: usize, depth: f64, std: f64) {
        let (lo, hi) = self.config.theta_bounds();
        let theta = (1.0 / depth).clamp(lo, hi);
        self.theta[i] = theta;
        // What is known of the depth now is the seed: no correlation with the image point.
        let cov = &mut self.filters[i].cov;
        cov[2] = 0.0;
        cov[4] = 0.0;
        cov[5] = (std * theta * theta).powi(2);
    }

    fn reset(&mut self) {
        self.theta.copy_from_slice(&self.initial);
        for (filter, var) in self.filters.iter_mut().zip(&self.initial_variance) {
            *filter = PointFilter {
                p: [0.0; 2],
                cov: [0.0, 0.0, 0.0, 0.0, 0.0, *var],
                anchored: false,
            };
        }
    }
}

impl DepthObserver {
    /// Predicts and corrects every point over a transition with the camera's motion;
    /// returns how many were corrected. On x86-64 processors with AVX2 the same code runs
    /// compiled for AVX2 (three-operand instructions: the 3x3 products need fewer register
    /// copies); no fused multiply-add is enabled, so both give the same bits.
    fn filter_points(&mut self, t: &Transition<'_>, motion: &(Matrix3<f64>, Vector3<f64>)) -> u32 {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the processor has AVX2, checked just above.
            return unsafe { self.filter_points_avx2(t, motion) };
        }
        self.filter_points_portable(t, motion)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn filter_points_avx2(
        &mut self,
        t: &Transition<'_>,
        motion: &(Matrix3<f64>, Vector3<f64>),
    ) -> u32 {
        self.filter_points_portable(t, motion)
    }

    #[inline(always)]
    fn filter_points_portable(
        &mut self,
        t: &Transition<'_>,
        (rotation, translation): &(Matrix3<f64>, Vector3<f64>),
    ) -> u32 {
        let (lo, hi) = self.config.theta_bounds();
        let r = self.config.pixel_noise * self.config.pixel_noise;
        let kappa_sq = self.config.velocity_noise * self.config.velocity_noise;
        let f = t.focal;
        let mut updated = 0;
        let n = self.theta.len();
        let points = self
            .filters
            .iter_mut()
            .zip(&mut self.theta)
            .zip(&t.after[..n])
            .zip(&t.visible_after[..n]);
        for (((filter, theta), seen), &visible) in points {
            if !filter.anchored {
                // First seen now (or not yet): its image point starts here.
                if visible {
                    *filter = PointFilter::anchored_at(*seen, r, filter.cov[5]);
                }
                continue;
            }
            let predicted = predict(filter, *theta, f, rotation, translation, kappa_sq);
            // A point out of view is carried through the motion, and corrected when it is back.
            let corrected = if visible {
                updated += 1;
                correct(filter, predicted, *seen, r)
            } else {
                predicted
            };
            // `f64::clamp` would check `lo <= hi` again for every point.
            *theta = if corrected < lo {
                lo
            } else if corrected > hi {
                hi
            } else {
                corrected
            };
        }
        updated
    }

    /// Point `i`'s image point is `p` as measured, its depth as it was.
    fn anchor(&mut self, i: usize, p: ImagePoint) {
        let r = self.config.pixel_noise * self.config.pixel_noise;
        self.filters[i] = PointFilter::anchored_at(p, r, self.filters[i].cov[5]);
    }
}

impl PointFilter {
    /// The image point at `p` with the measurement's variance `r` and no correlation with
    /// the depth, whose variance `tt` is kept.
    fn anchored_at(p: ImagePoint, r: f64, tt: f64) -> Self {
        PointFilter {
            p,
            cov: [r, 0.0, 0.0, r, 0.0, tt],
            anchored: true,
        }
    }
}

/// The prediction through the rigid motion `X' = R X - t` of a static point: moves the
/// filter's image point and covariance, returns the predicted inverse depth.
#[inline(always)]
fn predict(
    filter: &mut PointFilter,
    theta: f64,
    f: f64,
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
    kappa_sq: f64,
) -> f64 {
    let [px, py] = filter.p;
    let inv_f = 1.0 / f;
    // q = R p_bar with p_bar = (p / f, 1); g = q - theta t is the moved point over its old depth.
    let q = rotation * Vector3::new(px * inv_f, py * inv_f, 1.0);
    let g = q - translation * theta;
    let inv_s = 1.0 / g.z;
    let p1 = [f * g.x * inv_s, f * g.y * inv_s];
    let theta1 = theta * inv_s;
    // Jacobian of (p1, theta1) with respect to (p, theta): columns dg/dp = R[:, 0..2] / f and
    // dg/dtheta = -t, through p1 = f g_xy / g_z and theta1 = theta / g_z.
    let dg = [
        rotation.column(0) * inv_f,
        rotation.column(1) * inv_f,
        -translation,
    ];
    // F = G / g_z, so F P F^T = (G P G^T) / g_z^2.
    let mut g_jac = Matrix3::zeros();
    for (col, d) in dg.iter().enumerate() {
        g_jac[(0, col)] = f * d.x - p1[0] * d.z;
        g_jac[(1, col)] = f * d.y - p1[1] * d.z;
        g_jac[(2, col)] = -theta1 * d.z;
    }
    g_jac[(2, 2)] += 1.0;
    let c = &filter.cov;
    let full = Matrix3::new(c[0], c[1], c[2], c[1], c[3], c[4], c[2], c[4], c[5]);
    let moved = (g_jac * full * g_jac.transpose()) * (inv_s * inv_s);
    let fpf = |a: usize, b: usize| moved[(a, b)];
    // Process noise: the twist is known to a relative error, so each point's predicted
    // motion (image and inverse depth) is uncertain in proportion to its size. The scene
    // is static: with an exact twist the model is exact, and there is no other noise.
    let moved_sq = (p1[0] - px).powi(2) + (p1[1] - py).powi(2);
    let q_p = kappa_sq * moved_sq;
    let q_t = kappa_sq * ((theta1 - theta).powi(2) + (theta * theta1 * translation.norm()).powi(2));
    filter.cov = [
        fpf(0, 0) + q_p,
        fpf(0, 1),
        fpf(0, 2),
        fpf(1, 1) + q_p,
        fpf(1, 2),
        fpf(2, 2) + q_t,
    ];
    filter.p = p1;
    theta1
}

/// The correction with a measured image point `z` of variance `r` per axis; returns the
/// corrected inverse depth. An innovation past [`OUTLIER_GATE`] standard deviations has its
/// gain scaled by `gate / d` (Huber's weight), so it moves the state no further than one on
/// the gate would; the covariance then falls by the same fraction, less than the optimal
/// update would make it fall, so a down-weighted sample never makes the filter confident.
#[inline(always)]
fn correct(filter: &mut PointFilter, theta: f64, z: ImagePoint, r: f64) -> f64 {
    let [xx, xy, xt, yy, yt, tt] = filter.cov;
    let y = [z[0] - filter.p[0], z[1] - filter.p[1]];
    let (s00, s01, s11) = (xx + r, xy, yy + r);
    let inv_det = 1.0 / (s00 * s11 - s01 * s01);
    let inv = [s11 * inv_det, -s01 * inv_det, s00 * inv_det];
    let d2 = y[0] * (inv[0] * y[0] + inv[1] * y[1]) + y[1] * (inv[1] * y[0] + inv[2] * y[1]);
    let weight = if d2 > OUTLIER_GATE * OUTLIER_GATE {
        OUTLIER_GATE / d2.sqrt()
    } else {
        1.0
    };
    // K = P H^T S^-1 with H = [I2 0]: the first two columns of P times S^-1.
    let ph = [[xx, xy], [xy, yy], [xt, yt]];
    let mut k = [[0.0; 2]; 3];
    for (row, h) in k.iter_mut().zip(&ph) {
        row[0] = weight * (h[0] * inv[0] + h[1] * inv[1]);
        row[1] = weight * (h[0] * inv[1] + h[1] * inv[2]);
    }
    filter.p = [
        filter.p[0] + k[0][0] * y[0] + k[0][1] * y[1],
        filter.p[1] + k[1][0] * y[0] + k[1][1] * y[1],
    ];
    // P - K H P: H P is the first two rows of P.
    let kh = |a: usize, b: usize| k[a][0] * ph[b][0] + k[a][1] * ph[b][1];
    filter.cov = [
        xx - kh(0, 0),
        xy - kh(0, 1),
        xt - kh(0, 2),
        yy - kh(1, 1),
        yt - kh(1, 2),
        tt - kh(2, 2),
    ];
    theta + k[2][0] * y[0] + k[2][1] * y[1]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_filter_gives_the_portable_bits() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            return;
        }
        // Twelve points, one out of view every third step, a camera that turns and
        // translates, image points that wander off the prediction (outliers included).
        let n = 12;
        let depths: Vec<f64> = (0..n).map(|i| 0.2 + 0.03 * i as f64).collect();
        let mut portable = DepthObserver::new(ObserverConfig::default(), &depths, &depths).unwrap();
        let mut fast = portable.clone();
        let usable = vec![true; n];
        let mut after: Vec<ImagePoint> = (0..n)
            .map(|i| [20.0 * i as f64 - 110.0, 13.0 * (i % 4) as f64 - 20.0])
            .collect();
        let twist = CameraTwist {
            linear: Vector3::new(0.03, -0.02, 0.01),
            angular: Vector3::new(0.05, -0.1, 0.2),
        };
        let motion = twist.motion_over(0.08);
        for k in 0..40 {
            for (i, p) in after.iter_mut().enumerate() {
                p[0] += -2.4 + 0.7 * ((k * 7 + i * 3) % 5) as f64;
                p[1] += 1.1 - 0.9 * ((k * 3 + i) % 4) as f64;
            }
            let visible: Vec<bool> = (0..n).map(|i| (i + k) % 3 != 0).collect();
            let t = Transition {
                focal: 800.0,
                period: 0.08,
                points: &after,
                errors: &after,
                flow: Some(&after),
                usable: &usable,
                after: &after,
                visible_after: &visible,
                twist: &twist,
            };
            let a = portable.filter_points_portable(&t, &motion);
            // SAFETY: the processor has AVX2, checked above.
            let b = unsafe { fast.filter_points_avx2(&t, &motion) };
            assert_eq!(a, b);
            let bits = |o: &DepthObserver| -> Vec<u64> {
                o.theta
                    .iter()
                    .chain(o.filters.iter().flat_map(|f| f.p.iter().chain(&f.cov)))
                    .map(|x| x.to_bits())
                    .collect()
            };
            assert_eq!(bits(&portable), bits(&fast), "step {k}");
        }
    }
}
