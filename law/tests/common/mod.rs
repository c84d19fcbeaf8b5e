//! What the law's tests share: the camera, a law with nothing but its mathematics, a rigid
//! object and its images, the Euler model (4) and dense references computed by SVD.

#![allow(dead_code)]

use nalgebra::{DMatrix, DVector, Vector6};
use servo_law::interaction_matrix::interaction_matrix;
use servo_law::*;

pub const T: f64 = 0.08;

pub fn intrinsics() -> Intrinsics {
    Intrinsics::new(800.0, 780.0, 320.0, 240.0).unwrap()
}

/// The law with no limits, no slowdown and no convergence status: the mathematics alone.
pub fn config(law: Law, sigma: f64) -> ServoConfig {
    ServoConfig {
        period: T,
        sigma,
        limits: VelocityLimits::NONE,
        singularity: SingularityThresholds {
            slow: 1e9,
            halt: 1e10,
        },
        convergence_tolerance: 0.0,
        ..ServoConfig::new(intrinsics(), law)
    }
}

pub fn adaptation(gamma1: f64, gamma2: f64) -> AdaptationConfig {
    AdaptationConfig {
        gamma1,
        gamma2,
        freeze_below: 1e-4,
        min_flow: 1e-6,
        z_max: 5.0,
        ..AdaptationConfig::default()
    }
}

pub const ADAPTIVE: Law = Law::Adaptive {
    difference: Displacement::Forward,
};

/// Twelve points of a rigid, non-coplanar object in the camera frame (metres).
pub fn object(depth: f64) -> Vec<[f64; 3]> {
    (0..12)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / 12.0;
            let r = if i % 2 == 0 { 0.08 } else { 0.05 };
            [
                r * a.cos(),
                r * a.sin(),
                depth + 0.06 * ((i % 3) as f64 - 1.0),
            ]
        })
        .collect()
}

/// Moves the object rigidly: rotation about the camera's optical axis and a translation.
pub fn displaced(points: &[[f64; 3]], angle: f64, shift: [f64; 3]) -> Vec<[f64; 3]> {
    let (s, c) = angle.sin_cos();
    points
        .iter()
        .map(|p| {
            [
                c * p[0] - s * p[1] + shift[0],
                s * p[0] + c * p[1] + shift[1],
                p[2] + shift[2],
            ]
        })
        .collect()
}

pub fn pixels(points: &[[f64; 3]]) -> Vec<PixelPoint> {
    points
        .iter()
        .map(|p| intrinsics().project(*p).unwrap())
        .collect()
}

pub fn image_plane(px: &[PixelPoint]) -> Vec<ImagePoint> {
    px.iter().map(|p| intrinsics().to_image_plane(*p)).collect()
}

pub fn seen(px: &[PixelPoint]) -> Vec<Option<PixelPoint>> {
    px.iter().copied().map(Some).collect()
}

pub fn measurement<'a>(
    sequence: u64,
    points: &'a [Option<PixelPoint>],
    depths: Option<&'a [Option<f64>]>,
) -> Observation<'a> {
    Observation {
        sequence,
        points,
        depths,
        velocity: None,
    }
}

/// The Euler model (4): `p(k+1) = p(k) + T G(p(k), theta) u(k)`, in image-plane coordinates.
pub fn euler_step(p: &[ImagePoint], thetas: &[f64], u: &CameraTwist) -> Vec<ImagePoint> {
    let g = interaction_matrix(p, thetas, intrinsics().focal());
    let dp = g * u.to_vector() * T;
    p.iter()
        .enumerate()
        .map(|(i, q)| [q[0] + dp[2 * i], q[1] + dp[2 * i + 1]])
        .collect()
}

pub fn to_pixels(p: &[ImagePoint]) -> Vec<PixelPoint> {
    p.iter().map(|q| intrinsics().to_pixels(*q)).collect()
}

pub fn lyapunov(p: &[ImagePoint], pd: &[ImagePoint]) -> f64 {
    p.iter()
        .zip(pd)
        .map(|(a, b)| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2))
        .sum()
}

/// `p~^T G_d G_d^+ p~` from a dense SVD: the decrease predicted by eq. (7).
pub fn projected_error(p: &[ImagePoint], thetas: &[f64], pd: &[ImagePoint]) -> f64 {
    let gd = interaction_matrix(p, thetas, intrinsics().focal()) * T;
    let e = DVector::from_iterator(
        2 * p.len(),
        p.iter()
            .zip(pd)
            .flat_map(|(a, b)| [a[0] - b[0], a[1] - b[1]]),
    );
    let pinv = gd.clone().svd(true, true).pseudo_inverse(1e-12).unwrap();
    e.dot(&(gd * pinv * &e))
}

/// `-sigma G^+ p~` computed densely by SVD, from an explicit `G` (already times T).
pub fn reference_twist(gd: &DMatrix<f64>, errors: &[ImagePoint], sigma: f64) -> Vector6<f64> {
    let e = DVector::from_iterator(2 * errors.len(), errors.iter().flat_map(|e| [e[0], e[1]]));
    let u = gd.clone().svd(true, true).pseudo_inverse(1e-12).unwrap() * e * (-sigma);
    Vector6::from_iterator(u.iter().copied())
}

pub fn errors(p: &[ImagePoint], pd: &[ImagePoint]) -> Vec<ImagePoint> {
    p.iter()
        .zip(pd)
        .map(|(a, b)| [a[0] - b[0], a[1] - b[1]])
        .collect()
}

pub fn close(a: &Vector6<f64>, b: &Vector6<f64>, tol: f64) -> bool {
    (a - b).amax() <= tol * (1.0 + b.amax())
}

pub fn depths_of(points: &[[f64; 3]]) -> Vec<Option<f64>> {
    points.iter().map(|p| Some(p[2])).collect()
}

/// The first step of a fresh state of a law without an estimator: the object seen where
/// `start` puts it, the set-point where `goal` would, the true depths supplied.
pub fn first_step(config: ServoConfig, start: &[[f64; 3]], goal: &[[f64; 3]]) -> StepOutput {
    let law = ServoLaw::new(config).unwrap();
    let mut state = ServoState::<NonlinearDepthAdaptation>::new(&law, start.len(), None).unwrap();
    law.set_desired(&mut state, &pixels(goal)).unwrap();
    let (points, depths) = (seen(&pixels(start)), depths_of(start));
    law.step(&mut state, &measurement(0, &points, Some(&depths)))
        .unwrap()
}
