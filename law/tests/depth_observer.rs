//! The depth observer against its mathematics: the inverse-depth dynamics against finite
//! differences, the rigid motion of a constant twist against integration, one filter update
//! against a hand computation, the uncertainty it reports against the errors it makes
//! (NEES), and what it must not do: learn without translation, or jump on one bad sample.

use nalgebra::Vector3;
use servo_law::depth_observer::{OUTLIER_GATE, inverse_depth_rate};
use servo_law::*;

const F: f64 = 800.0;
const T: f64 = 0.08;

/// SplitMix64 and Box-Muller: seeded, repeatable.
struct Rng(u64);

impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        (((z ^ (z >> 31)) >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }

    fn normal(&mut self) -> f64 {
        let (a, b) = (self.uniform(), self.uniform());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }

    fn between(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }
}

fn project(x: &Vector3<f64>) -> ImagePoint {
    [F * x.x / x.z, F * x.y / x.z]
}

/// What a camera sees of `points` (camera frame), with `sigma` px of noise.
fn observed(points: &[Vector3<f64>], sigma: f64, rng: &mut Rng) -> Vec<ImagePoint> {
    points
        .iter()
        .map(|x| {
            let p = project(x);
            [p[0] + sigma * rng.normal(), p[1] + sigma * rng.normal()]
        })
        .collect()
}

fn twist(v: [f64; 3], w: [f64; 3]) -> CameraTwist {
    CameraTwist {
        linear: v.into(),
        angular: w.into(),
    }
}

fn observer(config: ObserverConfig, depths: &[f64], std: &[f64]) -> DepthObserver {
    DepthObserver::new(config, depths, std).unwrap()
}

/// One transition of `observer` to the points `after` (all visible), under `u`.
fn transition(
    observer: &mut DepthObserver,
    after: &[ImagePoint],
    u: &CameraTwist,
    intact: bool,
) -> EstimatorOutcome {
    let n = after.len();
    let unused = vec![[0.0; 2]; n];
    let usable = vec![true; n];
    observer.update(&Transition {
        focal: F,
        period: T,
        points: &unused,
        errors: &unused,
        flow: intact.then_some(&unused[..]),
        usable: &usable,
        after,
        visible_after: &usable,
        twist: u,
    })
}

#[test]
fn the_inverse_depth_follows_its_dynamics() {
    // d theta / dt = theta^2 v_z + theta (w_x p_y - w_y p_x) / f, against a central
    // difference of 1/Z of a point moved by the twist (exact rigid motion, both ways in time).
    let mut rng = Rng(7);
    for _ in 0..50 {
        let x = Vector3::new(
            rng.between(-0.1, 0.1),
            rng.between(-0.1, 0.1),
            rng.between(0.15, 1.0),
        );
        let u = twist(
            [
                rng.between(-0.1, 0.1),
                rng.between(-0.1, 0.1),
                rng.between(-0.1, 0.1),
            ],
            [
                rng.between(-0.5, 0.5),
                rng.between(-0.5, 0.5),
                rng.between(-0.5, 0.5),
            ],
        );
        let h = 1e-5;
        let theta_at = |dt: f64| {
            let (r, t) = u.motion_over(dt);
            1.0 / (r * x - t).z
        };
        let difference = (theta_at(h) - theta_at(-h)) / (2.0 * h);
        let rate = inverse_depth_rate(project(&x), 1.0 / x.z, F, &u);
        assert!(
            (difference - rate).abs() <= 1e-6 * (1.0 + rate.abs()),
            "difference {difference}, rate {rate}"
        );
    }
}

/// `X' = -v - w x X` from `x0` over `T`, by RK4 in 2000 steps.
fn integrated(u: &CameraTwist, x0: Vector3<f64>) -> Vector3<f64> {
    let field = |x: &Vector3<f64>| -u.linear - u.angular.cross(x);
    let (mut x, steps) = (x0, 2000);
    let h = T / steps as f64;
    for _ in 0..steps {
        let k1 = field(&x);
        let k2 = field(&(x + k1 * (h / 2.0)));
        let k3 = field(&(x + k2 * (h / 2.0)));
        let k4 = field(&(x + k3 * h));
        x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
    }
    x
}

#[test]
fn the_motion_of_a_constant_twist_is_the_integral_of_its_velocity_field() {
    // X' = -v - w x X, by RK4 in 2000 steps, against X(T) = R X - t.
    let mut rng = Rng(11);
    for _ in 0..20 {
        let x0 = Vector3::new(rng.between(-0.2, 0.2), rng.between(-0.2, 0.2), 0.5);
        let u = twist(
            [
                rng.between(-0.2, 0.2),
                rng.between(-0.2, 0.2),
                rng.between(-0.2, 0.2),
            ],
            [
                rng.between(-2.0, 2.0),
                rng.between(-2.0, 2.0),
                rng.between(-2.0, 2.0),
            ],
        );
        let x = integrated(&u, x0);
        let (r, t) = u.motion_over(T);
        assert!((r * x0 - t - x).norm() < 1e-12, "{:?} vs {x:?}", r * x0 - t);
        assert!((r.transpose() * r - nalgebra::Matrix3::identity()).norm() < 1e-14);
    }
    // And the small-angle branch agrees with the closed form at its edge.
    let tiny = twist([0.1, -0.2, 0.3], [1e-3, -2e-3, 5e-4]);
    let (r, t) = tiny.motion_over(T);
    let x0 = Vector3::new(0.1, 0.05, 0.4);
    let x = integrated(&tiny, x0);
    assert!((r * x0 - t - x).norm() < 1e-14);
}

#[test]
fn one_filter_update_matches_a_hand_computation() {
    let config = ObserverConfig {
        pixel_noise: 0.5,
        velocity_noise: 0.0,
        ..ObserverConfig::default()
    };
    // theta = 4 (0.25 m), sigma_z = 0.05 m: sigma_theta = 0.05 / 0.25^2 = 0.8, variance 0.64.
    let mut obs = observer(config, &[0.25], &[0.05]);
    assert!((obs.inverse_depth_variance_of(0) - 0.64).abs() < 1e-12);
    // The first sample anchors the image point at (40, -30) with variance r = 0.25.
    transition(&mut obs, &[[40.0, -30.0]], &CameraTwist::ZERO, false);
    // v = (0.05, 0, 0) m/s over T = 0.08 s: t = (0.004, 0, 0), R = I.
    //   g = (40/800 - 4 * 0.004, -30/800, 1) = (0.034, -0.0375, 1); predicted p = (27.2, -30),
    //   theta stays 4. F = [[1, 0, -f t_x], [0, 1, 0], [0, 0, 1]], f t_x = 3.2.
    //   P' = F P F^T (no process noise: the twist is exact here):
    //     xx = 0.25 + 3.2^2 * 0.64 = 6.8036, xt = -3.2 * 0.64 = -2.048,
    //     yy = 0.25, tt = 0.64, xy = yt = 0.
    //   Measured (26.0, -30.2): innovation (-1.2, -0.2); S = diag(7.0536, 0.5).
    //   theta += xt / S_xx * (-1.2) = 4 + 2.048 * 1.2 / 7.0536
    //   tt -= xt^2 / S_xx = 0.64 - 4.194304 / 7.0536
    let outcome = transition(
        &mut obs,
        &[[26.0, -30.2]],
        &twist([0.05, 0.0, 0.0], [0.0; 3]),
        true,
    );
    assert_eq!(
        outcome,
        EstimatorOutcome::Updated {
            points: 1,
            prediction: true
        }
    );
    let theta = 4.0 + 2.048 * 1.2 / 7.0536;
    let variance = 0.64 - 4.194304 / 7.0536;
    assert!(
        (obs.inverse_depths()[0] - theta).abs() < 1e-12,
        "{} vs {theta}",
        obs.inverse_depths()[0]
    );
    assert!((obs.inverse_depth_variance_of(0) - variance).abs() < 1e-12);
}

/// A static scene of `n` points and a camera that translates and turns at random, seen with
/// `sigma` px of noise; the observer starts from a prior drawn from its own uncertainty.
/// Returns, per point, the squared error over the reported variance after `steps` steps.
fn normalised_errors(seed: u64, n: usize, steps: usize, sigma: f64) -> Vec<f64> {
    let mut rng = Rng(seed);
    let mut points: Vec<Vector3<f64>> = (0..n)
        .map(|_| {
            Vector3::new(
                rng.between(-0.08, 0.08),
                rng.between(-0.06, 0.06),
                rng.between(0.2, 0.5),
            )
        })
        .collect();
    let relative = 0.3;
    let initial: Vec<f64> = points
        .iter()
        .map(|x| {
            let theta = 1.0 / x.z;
            1.0 / (theta * (1.0 + relative * rng.normal())).clamp(0.2, 19.0)
        })
        .collect();
    // sigma_theta = relative * theta, given as the depth deviation it linearises from.
    let std: Vec<f64> = points
        .iter()
        .zip(&initial)
        .map(|(x, z0)| relative / x.z * z0 * z0)
        .collect();
    let config = ObserverConfig {
        pixel_noise: sigma,
        velocity_noise: 0.0,
        ..ObserverConfig::default()
    };
    let mut obs = observer(config, &initial, &std);
    let first = observed(&points, sigma, &mut rng);
    transition(&mut obs, &first, &CameraTwist::ZERO, false);
    let u = twist(
        [
            rng.between(-0.03, 0.03),
            rng.between(-0.03, 0.03),
            rng.between(-0.02, 0.02),
        ],
        [
            rng.between(-0.1, 0.1),
            rng.between(-0.1, 0.1),
            rng.between(-0.1, 0.1),
        ],
    );
    let (r, t) = u.motion_over(T);
    for _ in 0..steps {
        for x in &mut points {
            *x = r * *x - t;
        }
        let seen = observed(&points, sigma, &mut rng);
        transition(&mut obs, &seen, &u, true);
    }
    points
        .iter()
        .enumerate()
        .map(|(i, x)| {
            (obs.inverse_depths()[i] - 1.0 / x.z).powi(2) / obs.inverse_depth_variance_of(i)
        })
        .collect()
}

#[test]
fn the_reported_uncertainty_is_honest() {
    // Over 400 independent points the mean normalised estimation error squared is a
    // chi-squared with 400 degrees of freedom over 400: inside [0.81, 1.20] with 99.5 %
    // probability. Too small would mean the filter is timid, too large overconfident.
    for steps in [3, 12, 40] {
        let nees: Vec<f64> = (0..40)
            .flat_map(|run| normalised_errors(1000 + run, 10, steps, 0.5))
            .collect();
        let mean = nees.iter().sum::<f64>() / nees.len() as f64;
        assert!(
            (0.81..=1.20).contains(&mean),
            "mean NEES {mean} after {steps} steps"
        );
    }
}

#[test]
fn nothing_is_learned_without_translation() {
    let config = ObserverConfig::default();
    let mut obs = observer(config, &[0.3, 0.4], &[0.1, 0.1]);
    let mut rng = Rng(3);
    let points = [
        Vector3::new(0.02, -0.01, 0.25),
        Vector3::new(-0.03, 0.02, 0.35),
    ];
    transition(
        &mut obs,
        &observed(&points, 0.5, &mut rng),
        &CameraTwist::ZERO,
        false,
    );
    let before: Vec<f64> = obs.inverse_depths().to_vec();
    let variance: Vec<f64> = (0..2).map(|i| obs.inverse_depth_variance_of(i)).collect();
    // Standing still: estimates and their variances exactly as they were, whatever the noise.
    for _ in 0..30 {
        let outcome = transition(
            &mut obs,
            &observed(&points, 0.5, &mut rng),
            &CameraTwist::ZERO,
            true,
        );
        assert_eq!(outcome, EstimatorOutcome::Frozen);
    }
    assert_eq!(obs.inverse_depths(), &before[..]);
    for (i, v) in variance.iter().enumerate() {
        assert_eq!(obs.inverse_depth_variance_of(i), *v);
    }
    // Turning in place: the depths change only as the rotation moves them, and the relative
    // uncertainty never falls.
    let u = twist([0.0; 3], [0.2, -0.1, 0.3]);
    let (r, _) = u.motion_over(T);
    let mut moved = points;
    let relative =
        |o: &DepthObserver, i: usize| o.inverse_depth_variance_of(i).sqrt() / o.inverse_depths()[i];
    let first: Vec<f64> = (0..2).map(|i| relative(&obs, i)).collect();
    for _ in 0..30 {
        for x in &mut moved {
            *x = r * *x;
        }
        transition(&mut obs, &observed(&moved, 0.5, &mut rng), &u, true);
        for (i, was) in first.iter().enumerate() {
            // What the image points' correlation with the depth leaves: parts in 1e8.
            let now = relative(&obs, i);
            assert!(now >= was * (1.0 - 1e-6), "point {i}: {now} < {was}");
        }
    }
    for (i, x) in moved.iter().enumerate() {
        // Each estimate is still its prior, carried through the rotation: theta / theta_true
        // as it was, to a fraction of the prior's spread.
        let ratio_now = obs.inverse_depths()[i] * x.z;
        let ratio_before = before[i] * points[i].z;
        assert!(
            (ratio_now - ratio_before).abs() < 0.02,
            "{ratio_now} vs {ratio_before}"
        );
    }
}

/// An observer converged on a translating camera, with the scene where it left it.
fn converged() -> (DepthObserver, Vec<Vector3<f64>>, CameraTwist) {
    let mut rng = Rng(5);
    let mut points: Vec<Vector3<f64>> = (0..6)
        .map(|i| {
            Vector3::new(
                0.02 * i as f64 - 0.05,
                0.01 * i as f64 - 0.03,
                0.2 + 0.03 * i as f64,
            )
        })
        .collect();
    let mut obs = observer(ObserverConfig::default(), &[0.5; 6], &[0.5; 6]);
    let u = twist([0.03, -0.02, 0.02], [0.02, 0.0, 0.05]);
    let (r, t) = u.motion_over(T);
    transition(
        &mut obs,
        &observed(&points, 0.5, &mut rng),
        &CameraTwist::ZERO,
        false,
    );
    for _ in 0..40 {
        for x in &mut points {
            *x = r * *x - t;
        }
        transition(&mut obs, &observed(&points, 0.5, &mut rng), &u, true);
    }
    for (i, x) in points.iter().enumerate() {
        let z = 1.0 / obs.inverse_depths()[i];
        assert!((z - x.z).abs() / x.z < 0.03, "point {i}: {z} vs {}", x.z);
    }
    (obs, points, u)
}

#[test]
fn one_inconsistent_sample_moves_no_estimate_to_a_bound() {
    let (mut obs, points, u) = converged();
    let before: Vec<f64> = obs.inverse_depths().to_vec();
    // The twist says the camera moved; the image says it did not (the arm stalled).
    let still: Vec<ImagePoint> = points.iter().map(project).collect();
    transition(&mut obs, &still, &u, true);
    let config = ObserverConfig::default();
    for (i, (now, was)) in obs.inverse_depths().iter().zip(&before).enumerate() {
        assert!(
            *now > 1.0 / config.z_max * 1.5 && *now < 1.0 / config.z_min / 1.5,
            "point {i} at a bound: {now}"
        );
        assert!(
            (now - was).abs() / was < 0.1,
            "point {i} moved from {was} to {now}"
        );
    }
    // And the down-weighting is Huber's: whatever the size of the outlier, it moves an
    // estimate at most OUTLIER_GATE of its standard deviations, a sample 20 gates out about
    // as far as one 200 gates out.
    let (mut a, points, u) = converged();
    let sigma = a.inverse_depth_variance_of(0).sqrt();
    let mut b = a.clone();
    let (r, t) = u.motion_over(T);
    let next: Vec<Vector3<f64>> = points.iter().map(|x| r * *x - t).collect();
    let shifted = |k: f64| -> Vec<ImagePoint> {
        next.iter()
            .map(|x| {
                let p = project(x);
                [p[0] + k, p[1]]
            })
            .collect()
    };
    let theta0 = a.inverse_depths()[0];
    transition(&mut a, &shifted(20.0 * OUTLIER_GATE), &u, true);
    transition(&mut b, &shifted(200.0 * OUTLIER_GATE), &u, true);
    let (da, db) = (
        a.inverse_depths()[0] - theta0,
        b.inverse_depths()[0] - theta0,
    );
    for d in [da, db] {
        assert!(
            d.abs() <= OUTLIER_GATE * sigma * 1.05,
            "moved {d}, sigma {sigma}"
        );
    }
    assert!((da - db).abs() <= 0.1 * da.abs(), "{da} vs {db}");
}

#[test]
fn a_gap_re_anchors_the_image_points_and_keeps_the_depths() {
    let (mut obs, points, u) = converged();
    let before: Vec<f64> = obs.inverse_depths().to_vec();
    let variance = obs.inverse_depth_variance_of(2);
    // After a gap the points are somewhere else entirely: nothing is predicted over it.
    let elsewhere: Vec<ImagePoint> = points
        .iter()
        .map(|x| {
            let p = project(x);
            [p[0] + 40.0, p[1] - 25.0]
        })
        .collect();
    transition(&mut obs, &elsewhere, &u, false);
    assert_eq!(obs.inverse_depths(), &before[..]);
    assert_eq!(obs.inverse_depth_variance_of(2), variance);
    // A reset goes back to the prior.
    obs.reset();
    assert_eq!(obs.inverse_depths(), &[2.0; 6][..]);
    assert!((obs.inverse_depth_variance_of(0) - 4.0).abs() < 1e-12);
}

/// A closed loop through the law: 12 points, a camera that moves with `slip` times each
/// commanded twist (a tracking error), reporting what it really did when `report` is set.
/// Returns the last step's output and the final mean relative depth error.
fn closed_loop(
    law: Law,
    estimator: Estimator,
    slip: f64,
    report: bool,
    noise: f64,
    steps: u64,
) -> (StepOutput, f64) {
    let intrinsics = Intrinsics::new(F, F, 320.0, 240.0).unwrap();
    let servo = ServoLaw::new(ServoConfig::new(intrinsics, law)).unwrap();
    let mut state = ServoState::new(&servo, 12, Some(estimator)).unwrap();
    let goal: Vec<Vector3<f64>> = (0..12)
        .map(|i| {
            let (row, col) = ((i / 4) as f64, (i % 4) as f64);
            Vector3::new(
                0.03 * (col - 1.5),
                0.03 * (row - 1.0),
                0.3 + 0.02 * ((i % 3) as f64 - 1.0),
            )
        })
        .collect();
    let pixel = |x: &Vector3<f64>| intrinsics.project([x.x, x.y, x.z]).unwrap();
    let setpoint: Vec<PixelPoint> = goal.iter().map(pixel).collect();
    servo.set_desired(&mut state, &setpoint).unwrap();
    let (r0, t0) = twist([0.04, -0.03, -0.05], [0.1, -0.15, 0.3]).motion_over(1.0);
    let mut points: Vec<Vector3<f64>> = goal.iter().map(|x| r0 * *x - t0).collect();
    let mut rng = Rng(99);
    let mut moved = CameraTwist::ZERO;
    let mut last = None;
    for k in 0..steps {
        let seen: Vec<Option<PixelPoint>> = points
            .iter()
            .map(|x| {
                let p = pixel(x);
                Some([p[0] + noise * rng.normal(), p[1] + noise * rng.normal()])
            })
            .collect();
        let out = servo
            .step(
                &mut state,
                &Observation {
                    sequence: k,
                    points: &seen,
                    depths: None,
                    velocity: report.then_some(moved),
                },
            )
            .unwrap();
        moved = out.twist.scaled(slip);
        let (r, t) = moved.motion_over(T);
        for x in &mut points {
            *x = r * *x - t;
        }
        last = Some(out);
    }
    let error = points
        .iter()
        .enumerate()
        .map(|(i, x)| (state.depth(i).unwrap() - x.z).abs() / x.z)
        .sum::<f64>()
        / 12.0;
    (last.unwrap(), error)
}

fn observer_estimator() -> Estimator {
    Estimator::Observer(observer(
        ObserverConfig::default(),
        &[0.15; 12],
        &[0.15; 12],
    ))
}

fn paper_estimator() -> Estimator {
    let e = NonlinearDepthAdaptation::new(AdaptationConfig::default(), &[0.15; 12]).unwrap();
    Estimator::Adaptation(e)
}

#[test]
fn the_observer_law_converges_with_noise_and_learns_the_depths() {
    let (out, error) = closed_loop(Law::Observer, observer_estimator(), 1.0, true, 0.5, 150);
    assert_eq!(out.status, Status::Converged, "{out:?}");
    assert!(error < 0.03, "depth error {error}");
}

#[test]
fn the_measured_velocity_is_what_the_estimators_believe() {
    // The arm moves at 60 % of every commanded twist. Told so, the observer learns the
    // depths; left to believe the commanded twist, it takes the short flow for far points.
    let (_, told) = closed_loop(Law::Observer, observer_estimator(), 0.6, true, 0.0, 150);
    let (_, fooled) = closed_loop(Law::Observer, observer_estimator(), 0.6, false, 0.0, 150);
    assert!(told < 0.01, "with the measured velocity: {told}");
    assert!(
        fooled > 0.03 && fooled > 5.0 * told,
        "with the commanded one: {fooled}"
    );
    // The paper's estimator reads the same field.
    let adaptive = Law::Adaptive {
        difference: Displacement::Forward,
    };
    let (_, told) = closed_loop(adaptive, paper_estimator(), 0.6, true, 0.0, 150);
    let (_, fooled) = closed_loop(adaptive, paper_estimator(), 0.6, false, 0.0, 150);
    assert!(
        told < fooled / 2.0,
        "adaptive: {told} told, {fooled} fooled"
    );
}

#[test]
fn a_velocity_that_is_not_finite_is_refused_and_changes_nothing() {
    let intrinsics = Intrinsics::new(F, F, 320.0, 240.0).unwrap();
    let servo = ServoLaw::new(ServoConfig::new(intrinsics, Law::Observer)).unwrap();
    let mut state = ServoState::new(
        &servo,
        4,
        Some(Estimator::Observer(observer(
            ObserverConfig::default(),
            &[0.3; 4],
            &[0.3; 4],
        ))),
    )
    .unwrap();
    let px: Vec<PixelPoint> = vec![
        [300.0, 200.0],
        [340.0, 200.0],
        [340.0, 280.0],
        [300.0, 280.0],
    ];
    servo.set_desired(&mut state, &px).unwrap();
    let seen: Vec<Option<PixelPoint>> = px.iter().map(|p| Some([p[0] + 5.0, p[1]])).collect();
    let before = state.clone();
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let m = Observation {
            sequence: 0,
            points: &seen,
            depths: None,
            velocity: Some(twist([0.0, bad, 0.0], [0.0; 3])),
        };
        assert_eq!(
            servo.step(&mut state, &m),
            Err(InputError::NonFiniteVelocity)
        );
        let m = Observation {
            velocity: Some(twist([0.0; 3], [0.0, 0.0, bad])),
            ..m
        };
        assert_eq!(
            servo.step(&mut state, &m),
            Err(InputError::NonFiniteVelocity)
        );
        assert_eq!(state, before);
    }
}

/// A measurement of four points seen by the tests' camera, with depth priors.
fn with_priors(seq: u64, priors: Option<Vec<Option<(f64, f64)>>>) -> proto::Measurement {
    proto::Measurement {
        seq,
        points: vec![
            Some([300.0, 220.0]),
            Some([340.0, 221.0]),
            Some([341.0, 262.0]),
            Some([299.0, 261.0]),
        ],
        depths: None,
        velocity: None,
        stamp_ns: None,
        depth_priors: priors.map(|p| {
            p.into_iter()
                .map(|p| p.map(|(depth, std)| proto::DepthPrior { depth, std }))
                .collect()
        }),
        tool_pose: None,
    }
}

fn session_with(law: serde_json::Value) -> (ServoLaw, ServoState<Estimator>) {
    let config: proto::SessionConfig = serde_json::from_value(serde_json::json!({
        "camera": {"fx": F, "fy": F, "cx": 320.0, "cy": 240.0},
        "points": 4,
        "setpoint": [[310.0, 230.0], [330.0, 230.0], [330.0, 250.0], [310.0, 250.0]],
        "law": law,
    }))
    .unwrap();
    let (law, mut state) = proto_conversion::law_and_state(&config).unwrap();
    law.set_desired(&mut state, config.setpoint.as_ref().unwrap())
        .unwrap();
    (law, state)
}

/// A point's first prior since the start or a reset seeds it, with its deviation; later
/// ones are not read; a reset lets the next one seed again; a bad prior is refused and
/// changes nothing.
#[test]
fn a_depth_prior_seeds_each_point_once_until_a_reset() {
    let (law, mut state) =
        session_with(serde_json::json!({"kind": "observer", "initial_depth": 1.0}));
    let std_of = |state: &ServoState<Estimator>, i: usize| {
        let theta = state.inverse_depths()[i];
        state
            .estimator()
            .unwrap()
            .inverse_depth_variance(i)
            .unwrap()
            .sqrt()
            / (theta * theta)
    };
    let seeds = vec![
        Some((0.4, 0.004)),
        Some((0.41, 0.005)),
        Some((0.42, 0.006)),
        None,
    ];
    proto_conversion::step(&law, &mut state, &with_priors(1, Some(seeds)), false).unwrap();
    for (i, (z, s)) in [(0.4, 0.004), (0.41, 0.005), (0.42, 0.006)]
        .into_iter()
        .enumerate()
    {
        assert!((state.depth(i).unwrap() - z).abs() < 1e-12, "point {i}");
        assert!(
            (std_of(&state, i) - s).abs() < 1e-9,
            "point {i}: {}",
            std_of(&state, i)
        );
    }
    assert_eq!(state.depth(3), Some(1.0), "no prior, no seed");
    assert!((std_of(&state, 3) - 1.0).abs() < 1e-9);

    // Later priors seed only the point that had none.
    let later = vec![Some((0.7, 0.01)); 4];
    proto_conversion::step(
        &law,
        &mut state,
        &with_priors(2, Some(later.clone())),
        false,
    )
    .unwrap();
    for i in 0..3 {
        assert!(
            (state.depth(i).unwrap() - 0.7).abs() > 0.2,
            "point {i} was seeded again"
        );
    }
    assert!((state.depth(3).unwrap() - 0.7).abs() < 1e-12);

    // A bad prior is refused before anything changes.
    let before: Vec<f64> = state.inverse_depths().to_vec();
    let bad = vec![Some((0.5, 0.0)), None, None, None];
    assert_eq!(
        proto_conversion::step(&law, &mut state, &with_priors(3, Some(bad)), false),
        Err(LawError::Input(InputError::InvalidDepthPrior { index: 0 }))
    );
    assert_eq!(
        proto_conversion::step(
            &law,
            &mut state,
            &with_priors(3, Some(vec![None; 3])),
            false
        ),
        Err(LawError::Input(InputError::DepthPriorCount {
            expected: 4,
            got: 3
        }))
    );
    assert_eq!(state.inverse_depths(), &before[..]);

    // After a reset the next prior seeds every point again.
    state.reset();
    assert_eq!(state.depth(0), Some(1.0));
    proto_conversion::step(&law, &mut state, &with_priors(4, Some(later)), false).unwrap();
    for i in 0..4 {
        assert!((state.depth(i).unwrap() - 0.7).abs() < 1e-12);
    }

    // Restored estimates were learned: a prior does not replace them.
    let (law, mut state) =
        session_with(serde_json::json!({"kind": "observer", "initial_depth": 1.0}));
    state.estimator_mut().unwrap().restore(&[2.0; 4]).unwrap();
    proto_conversion::step(
        &law,
        &mut state,
        &with_priors(1, Some(vec![Some((0.9, 0.01)); 4])),
        false,
    )
    .unwrap();
    assert!((state.depth(0).unwrap() - 0.5).abs() < 1e-12);
}

#[test]
fn the_papers_law_starts_from_a_prior_and_the_laws_without_estimates_ignore_it() {
    let (law, mut state) =
        session_with(serde_json::json!({"kind": "adaptive", "initial_depth": 1.0}));
    let priors = Some(vec![Some((0.3, 0.01)); 4]);
    proto_conversion::step(&law, &mut state, &with_priors(1, priors.clone()), false).unwrap();
    assert!((state.depth(2).unwrap() - 0.3).abs() < 1e-12);
    let (law, mut state) = session_with(serde_json::json!({"kind": "fixed_depth", "depth": 0.8}));
    proto_conversion::step(&law, &mut state, &with_priors(1, priors), false).unwrap();
    assert_eq!(state.depth(2), Some(0.8));
}
