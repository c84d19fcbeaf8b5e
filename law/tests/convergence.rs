//! `converged` under pixel noise: at the goal it holds however the noise falls, off the goal
//! it never does, and a configured noise that the camera does not have does not loosen it.

mod common;

use common::*;
use servo_law::*;

/// Gaussian samples (xorshift64* and Box-Muller), the same on every run.
struct Noise(u64, f64);

impl Noise {
    fn sample(&mut self) -> f64 {
        let mut uniform = || {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            ((self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let (u, v) = (uniform(), uniform());
        self.1 * (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// The fraction of 200 steps (after 10 to settle) that say `converged`, for a still camera
/// whose true image error is `offset` px in x at every point, measured with `noise` px of
/// noise, in a session that allows for `configured` px.
fn converged_fraction(offset: f64, noise: f64, configured: f64) -> f64 {
    let start = object(0.5);
    let law = ServoLaw::new(ServoConfig {
        pixel_noise: configured,
        convergence_tolerance: 0.5,
        ..config(Law::KnownDepth, 0.5)
    })
    .unwrap();
    let mut state = ServoState::<Estimator>::new(&law, start.len(), None).unwrap();
    let seen_px = pixels(&start);
    let goal: Vec<PixelPoint> = seen_px.iter().map(|p| [p[0] - offset, p[1]]).collect();
    law.set_desired(&mut state, &goal).unwrap();
    let depths = depths_of(&start);
    let mut rng = Noise(0x9e37_79b9_7f4a_7c15, noise);
    let mut converged = 0;
    for k in 0..210u64 {
        let measured: Vec<Option<PixelPoint>> = seen_px
            .iter()
            .map(|p| Some([p[0] + rng.sample(), p[1] + rng.sample()]))
            .collect();
        let out = law
            .step(&mut state, &measurement(k, &measured, Some(&depths)))
            .unwrap();
        if k >= 10 && out.status == Status::Converged {
            converged += 1;
        }
    }
    f64::from(converged) / 200.0
}

#[test]
fn at_the_goal_under_the_configured_noise_it_stays_converged() {
    // 0.5 px of noise at the goal: the measured RMS error is about 0.71 px.
    let allowed = converged_fraction(0.0, 0.5, 0.5);
    assert!(allowed >= 0.99, "{allowed}");
    // Judged step by step, as without the allowance, it is mostly not.
    let raw = converged_fraction(0.0, 0.5, 0.0);
    assert!(raw < 0.2, "{raw}");
}

#[test]
fn off_the_goal_it_is_never_converged_with_or_without_noise() {
    for (noise, configured) in [(0.5, 0.5), (0.0, 0.5), (0.0, 0.0), (0.3, 0.5)] {
        let off = converged_fraction(0.8, noise, configured);
        assert_eq!(
            off, 0.0,
            "0.8 px off, noise {noise}, configured {configured}"
        );
    }
}

#[test]
fn a_configured_noise_the_camera_does_not_have_does_not_loosen_it() {
    // Exact points, 0.5 px of noise configured: the floor is what the jitter shows (none),
    // so 0.6 px off the goal is not converged, and 0.3 px is.
    assert_eq!(converged_fraction(0.6, 0.0, 0.5), 0.0);
    assert_eq!(converged_fraction(0.3, 0.0, 0.5), 1.0);
    // Without noise and without an allowance: the step's own error, as ever.
    assert_eq!(converged_fraction(0.3, 0.0, 0.0), 1.0);
    assert_eq!(converged_fraction(0.6, 0.0, 0.0), 0.0);
}

#[test]
fn a_negative_or_infinite_noise_is_refused() {
    for bad in [-0.1, f64::NAN, f64::INFINITY] {
        let refused = ServoLaw::new(ServoConfig {
            pixel_noise: bad,
            ..config(Law::KnownDepth, 0.5)
        });
        assert!(matches!(refused, Err(ConfigError::Law(_))), "{bad}");
    }
}

/// A closed loop on the Euler model with exact points: the step at which each step says
/// `converged` first, and whether any said it with the error at or above the tolerance.
fn exact_run(sigma: f64, configured: f64) -> (Option<u64>, bool) {
    let start = object(0.5);
    let goal = displaced(&start, 0.2, [0.02, -0.01, 0.04]);
    let law = ServoLaw::new(ServoConfig {
        pixel_noise: configured,
        convergence_tolerance: 0.5,
        ..config(Law::KnownDepth, sigma)
    })
    .unwrap();
    let mut state = ServoState::<Estimator>::new(&law, start.len(), None).unwrap();
    law.set_desired(&mut state, &pixels(&goal)).unwrap();
    let thetas: Vec<f64> = start.iter().map(|p| 1.0 / p[2]).collect();
    let depths: Vec<Option<f64>> = thetas.iter().map(|t| Some(1.0 / t)).collect();
    let mut p = image_plane(&pixels(&start));
    let (mut first, mut early) = (None, false);
    for k in 0..300u64 {
        let out = law
            .step(
                &mut state,
                &measurement(k, &seen(&to_pixels(&p)), Some(&depths)),
            )
            .unwrap();
        if out.status == Status::Converged {
            first.get_or_insert(k);
            early |= out.error_rms >= 0.5;
        }
        p = euler_step(&p, &thetas, &out.twist);
    }
    (first, early)
}

#[test]
fn with_exact_points_the_allowance_neither_delays_nor_hastens_converged() {
    for sigma in [0.1, 0.5, 1.0] {
        let (plain, plain_early) = exact_run(sigma, 0.0);
        let (allowed, allowed_early) = exact_run(sigma, 0.5);
        assert!(plain.is_some(), "sigma {sigma}");
        assert_eq!(allowed, plain, "sigma {sigma}: the first converged step");
        assert!(
            !plain_early && !allowed_early,
            "sigma {sigma}: converged above 0.5 px"
        );
    }
}
