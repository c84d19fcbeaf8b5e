//! The control law against its mathematics: Proposition 1 on the Euler model (4), the
//! adaptation of eq. (9)-(10) and every safeguard around the step.

mod common;

use common::*;
use proptest::prelude::*;
use servo_law::interaction_matrix::interaction_matrix;
use servo_law::*;

/// Runs Proposition 1's closed loop on the Euler model and returns V(k), k = 0..=steps, with
/// the decrease eq. (7) predicts at each step.
fn proposition_1_run(
    sigma: f64,
    start: &[[f64; 3]],
    goal: &[[f64; 3]],
    steps: usize,
) -> Vec<(f64, f64)> {
    // The law refuses sigma >= 2. Without limits or slowdown its twist is linear in sigma,
    // so beyond the bound the model is driven with sigma times the unit-gain twist.
    let (law_sigma, scale) = if sigma < 2.0 {
        (sigma, 1.0)
    } else {
        (1.0, sigma)
    };
    let law = ServoLaw::new(config(Law::KnownDepth, law_sigma)).unwrap();
    let mut state = ServoState::<NonlinearDepthAdaptation>::new(&law, start.len(), None).unwrap();
    law.set_desired(&mut state, &pixels(goal)).unwrap();
    let pd = image_plane(&pixels(goal));
    let thetas: Vec<f64> = start.iter().map(|p| 1.0 / p[2]).collect();
    let depths: Vec<Option<f64>> = thetas.iter().map(|t| Some(1.0 / t)).collect();
    let mut p = image_plane(&pixels(start));
    let mut out = Vec::new();
    for k in 0..steps {
        let v = lyapunov(&p, &pd);
        let predicted = (sigma * sigma - 2.0 * sigma) * projected_error(&p, &thetas, &pd);
        let px = to_pixels(&p);
        let step = law
            .step(
                &mut state,
                &measurement(k as u64, &seen(&px), Some(&depths)),
            )
            .unwrap();
        assert!(
            (step.lyapunov - v).abs() <= 1e-9 * v.max(1.0),
            "the step reports V"
        );
        out.push((v, predicted));
        p = euler_step(&p, &thetas, &step.twist.scaled(scale));
    }
    out.push((lyapunov(&p, &pd), 0.0));
    out
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    /// Proposition 1: for sigma in (0, 2), V = |p~|^2 decreases at every step, by exactly
    /// (sigma^2 - 2 sigma) p~^T G_d G_d^+ p~ (eq. 7).
    #[test]
    fn proposition_1_v_decreases_for_sigma_inside_0_2(
        angle in -0.4f64..0.4, sx in -0.04f64..0.04, sy in -0.04f64..0.04, sz in -0.1f64..0.1,
        sigma in prop::sample::select(vec![0.05, 1.0, 1.95]),
    ) {
        let start = object(0.5);
        let goal = displaced(&start, angle, [sx, sy, sz]);
        let run = proposition_1_run(sigma, &start, &goal, 40);
        for k in 0..run.len() - 1 {
            let (v, predicted) = run[k];
            let dv = run[k + 1].0 - v;
            prop_assert!((dv - predicted).abs() <= 1e-6 * v.max(1e-3), "step {k}: dV {dv} vs eq. (7) {predicted}");
            if -predicted > 1e-9 * v {
                prop_assert!(dv < 0.0, "step {k}: V rose from {v} by {dv} with sigma {sigma}");
            } else {
                prop_assert!(dv <= 1e-9 * v.max(1e-3), "step {k}: V rose from {v} by {dv}");
            }
        }
        prop_assert!(run.last().unwrap().0 < run[0].0, "V fell overall");
    }

    /// The other side of the bound: sigma = 2.05 makes V grow at every step; it never converges.
    #[test]
    fn proposition_1_v_grows_for_sigma_above_2(
        angle in -0.4f64..0.4, sx in -0.04f64..0.04, sy in -0.04f64..0.04, sz in -0.1f64..0.1,
    ) {
        let start = object(0.5);
        let goal = displaced(&start, angle, [sx, sy, sz]);
        prop_assume!(lyapunov(&image_plane(&pixels(&start)), &image_plane(&pixels(&goal))) > 1.0);
        let run = proposition_1_run(2.05, &start, &goal, 40);
        for k in 0..run.len() - 1 {
            prop_assert!(run[k + 1].0 > run[k].0, "step {k}: V fell from {} to {}", run[k].0, run[k + 1].0);
        }
    }

    /// Whatever the measurements, the estimates stay finite and inside [1/z_max, 1/z_min].
    #[test]
    fn adaptive_estimates_stay_within_the_projection(
        frames in proptest::collection::vec(proptest::collection::vec((0.0f64..640.0, 0.0f64..480.0, any::<bool>()), 12), 2..12),
        gamma1 in 1e-6f64..1.0, gamma2 in 0.0f64..1e6,
    ) {
        let cfg = adaptation(gamma1, gamma2);
        let law = ServoLaw::new(config(ADAPTIVE, 0.5)).unwrap();
        let estimator = NonlinearDepthAdaptation::new(cfg, &[0.2; 12]).unwrap();
        let mut state = ServoState::new(&law, 12, Some(estimator)).unwrap();
        law.set_desired(&mut state, &pixels(&object(0.4))).unwrap();
        for (k, frame) in frames.iter().enumerate() {
            let points: Vec<Option<PixelPoint>> = frame.iter().map(|(u, v, s)| s.then_some([*u, *v])).collect();
            law.step(&mut state, &measurement(k as u64, &points, None)).unwrap();
            for theta in state.inverse_depths() {
                prop_assert!(theta.is_finite() && *theta >= 1.0 / cfg.z_max && *theta <= 1.0 / cfg.z_min);
            }
        }
    }

    /// The fast path (normal equations, LDL^T) gives the dense SVD pseudo-inverse's twist.
    #[test]
    fn known_depth_twist_equals_the_svd_pseudo_inverse(
        angle in -0.5f64..0.5, sx in -0.05f64..0.05, sy in -0.05f64..0.05, sz in -0.1f64..0.1, sigma in 0.01f64..1.99,
    ) {
        let start = object(0.5);
        let goal = displaced(&start, angle, [sx, sy, sz]);
        let out = first_step(config(Law::KnownDepth, sigma), &start, &goal);
        let p = image_plane(&pixels(&start));
        let thetas: Vec<f64> = start.iter().map(|x| 1.0 / x[2]).collect();
        let gd = interaction_matrix(&p, &thetas, intrinsics().focal()) * T;
        let reference = reference_twist(&gd, &errors(&p, &image_plane(&pixels(&goal))), sigma);
        prop_assert!(close(&out.twist.to_vector(), &reference, 1e-9), "{:?} vs {reference:?}", out.twist);
    }
}

/// A closed loop of the adaptive law on the Euler model (4) with the true inverse depths,
/// with an actuation delay in the plant: over each period the previous twist acts for the
/// fraction `plant_delay` and the new one for the rest (0: the model (4) itself). The law is
/// told `law_delay` seconds. Returns the mean inverse-depth error before and after.
fn adaptive_run_with(gamma2: f64, steps: usize, plant_delay: f64, law_delay: f64) -> (f64, f64) {
    let start = object(0.35);
    let goal = displaced(&start, 0.2, [0.03, -0.02, 0.12]);
    let truth: Vec<f64> = start.iter().map(|p| 1.0 / p[2]).collect();
    let law = ServoLaw::new(ServoConfig {
        actuation_delay: law_delay,
        ..config(ADAPTIVE, 0.1)
    })
    .unwrap();
    let estimator = NonlinearDepthAdaptation::new(adaptation(1e-5, gamma2), &[0.2; 12]).unwrap();
    let mut state = ServoState::new(&law, 12, Some(estimator)).unwrap();
    law.set_desired(&mut state, &pixels(&goal)).unwrap();
    let error = |s: &ServoState<NonlinearDepthAdaptation>| {
        s.inverse_depths()
            .iter()
            .zip(&truth)
            .map(|(a, b)| (a - b).abs())
            .sum::<f64>()
            / 12.0
    };
    let before = error(&state);
    let mut p = image_plane(&pixels(&start));
    let mut previous = CameraTwist::ZERO;
    for k in 0..steps {
        let px = to_pixels(&p);
        let out = law
            .step(&mut state, &measurement(k as u64, &seen(&px), None))
            .unwrap();
        let acting = CameraTwist {
            linear: previous.linear * plant_delay + out.twist.linear * (1.0 - plant_delay),
            angular: previous.angular * plant_delay + out.twist.angular * (1.0 - plant_delay),
        };
        p = euler_step(&p, &truth, &acting);
        previous = out.twist;
    }
    (before, error(&state))
}

fn adaptive_run(gamma2: f64, steps: usize) -> (f64, f64) {
    adaptive_run_with(gamma2, steps, 0.0, 0.0)
}

#[test]
fn prediction_error_term_reduces_the_inverse_depth_error() {
    let (before, with_prediction) = adaptive_run(1e6, 60);
    let (_, tracking_only) = adaptive_run(0.0, 60);
    assert!(
        with_prediction < 0.01 * before,
        "error {before} -> {with_prediction}"
    );
    assert!(
        with_prediction < 0.5 * tracking_only,
        "prediction {with_prediction} vs tracking only {tracking_only}"
    );
}

fn adaptive_state(gamma2: f64) -> (ServoLaw, ServoState<NonlinearDepthAdaptation>) {
    let law = ServoLaw::new(config(ADAPTIVE, 0.2)).unwrap();
    let estimator = NonlinearDepthAdaptation::new(adaptation(1e-5, gamma2), &[0.2; 12]).unwrap();
    let mut state = ServoState::new(&law, 12, Some(estimator)).unwrap();
    law.set_desired(
        &mut state,
        &pixels(&displaced(&object(0.3), 0.1, [0.02, 0.0, 0.1])),
    )
    .unwrap();
    (law, state)
}

/// Two steps, the second at `second_sequence`, with the points moved between them.
fn two_steps(gamma2: f64, second_sequence: u64) -> Vec<f64> {
    let (law, mut state) = adaptive_state(gamma2);
    let first = pixels(&object(0.3));
    law.step(&mut state, &measurement(0, &seen(&first), None))
        .unwrap();
    let second = pixels(&displaced(&object(0.3), 0.01, [0.001, 0.0, 0.004]));
    let out = law
        .step(
            &mut state,
            &measurement(second_sequence, &seen(&second), None),
        )
        .unwrap();
    assert!(
        matches!(out.estimator, EstimatorOutcome::Updated { points: 12, .. }),
        "{:?}",
        out.estimator
    );
    state.inverse_depths().to_vec()
}

#[test]
fn prediction_term_is_skipped_after_a_gap() {
    let consecutive = two_steps(2.5e4, 1);
    let after_gap = two_steps(2.5e4, 2);
    let tracking_only = two_steps(0.0, 1);
    assert_eq!(
        after_gap, tracking_only,
        "after a gap only the tracking term runs"
    );
    assert_ne!(
        consecutive, tracking_only,
        "without a gap the prediction term changes the update"
    );
}

#[test]
fn prediction_term_is_skipped_after_a_new_setpoint() {
    let (law, mut state) = adaptive_state(2.5e4);
    let (law0, mut tracking) = adaptive_state(0.0);
    let first = pixels(&object(0.3));
    let second = pixels(&displaced(&object(0.3), 0.01, [0.001, 0.0, 0.004]));
    let goal = pixels(&displaced(&object(0.3), -0.1, [0.0, 0.02, 0.05]));
    for (law, state) in [(&law, &mut state), (&law0, &mut tracking)] {
        law.step(state, &measurement(0, &seen(&first), None))
            .unwrap();
        law.set_desired(state, &goal).unwrap();
        law.step(state, &measurement(1, &seen(&second), None))
            .unwrap();
    }
    assert_eq!(state.inverse_depths(), tracking.inverse_depths());
}

#[test]
fn estimates_freeze_while_translation_is_below_epsilon() {
    let law = ServoLaw::new(config(ADAPTIVE, 0.2)).unwrap();
    let mut cfg = adaptation(1e-5, 2.5e4);
    cfg.freeze_below = 10.0; // m/s: nothing this law commands here reaches it
    let mut state = ServoState::new(
        &law,
        12,
        Some(NonlinearDepthAdaptation::new(cfg, &[0.2; 12]).unwrap()),
    )
    .unwrap();
    law.set_desired(
        &mut state,
        &pixels(&displaced(&object(0.3), 0.1, [0.02, 0.0, 0.1])),
    )
    .unwrap();
    let before = state.inverse_depths().to_vec();
    for k in 0..5u64 {
        let px = pixels(&displaced(
            &object(0.3),
            0.01 * k as f64,
            [0.001 * k as f64, 0.0, 0.004],
        ));
        let out = law
            .step(&mut state, &measurement(k, &seen(&px), None))
            .unwrap();
        if k > 0 {
            assert_eq!(out.estimator, EstimatorOutcome::Frozen);
            assert_eq!(out.status, Status::Frozen);
            assert!(out.twist.linear.norm() > 0.0);
        }
    }
    assert_eq!(state.inverse_depths(), &before[..]);

    // And with a zero twist (p = p_d) the next update is frozen at the default epsilon.
    let (law, mut state) = adaptive_state(2.5e4);
    let goal = pixels(&displaced(&object(0.3), 0.1, [0.02, 0.0, 0.1]));
    law.set_desired(&mut state, &goal).unwrap();
    let out = law
        .step(&mut state, &measurement(0, &seen(&goal), None))
        .unwrap();
    assert!(out.twist.is_zero());
    let out = law
        .step(&mut state, &measurement(1, &seen(&goal), None))
        .unwrap();
    assert_eq!(out.estimator, EstimatorOutcome::Frozen);
}

#[test]
fn a_point_moving_along_its_own_ray_is_left_out() {
    let law = ServoLaw::new(config(ADAPTIVE, 0.2)).unwrap();
    let estimator = NonlinearDepthAdaptation::new(adaptation(1e-3, 1e3), &[0.2; 4]).unwrap();
    let mut state = estimator.clone();
    // Pure forward motion: the point at the principal point has c = 0.
    let twist = CameraTwist {
        linear: nalgebra::Vector3::new(0.0, 0.0, 0.1),
        angular: nalgebra::Vector3::zeros(),
    };
    let points = [[0.0, 0.0], [100.0, 0.0], [0.0, 100.0], [-100.0, -100.0]];
    let errors = [[10.0, 10.0]; 4];
    let flow = [[0.0, 0.0], [3.0, 0.0], [0.0, 3.0], [-3.0, -3.0]];
    let outcome = state.update(&Transition {
        focal: 800.0,
        period: T,
        points: &points,
        errors: &errors,
        flow: Some(&flow),
        usable: &[true; 4],
        after: &points,
        visible_after: &[true; 4],
        twist: &twist,
    });
    assert_eq!(
        outcome,
        EstimatorOutcome::Updated {
            points: 3,
            prediction: true
        }
    );
    assert_eq!(state.inverse_depths()[0], estimator.inverse_depths()[0]);
    for i in 1..4 {
        assert_ne!(state.inverse_depths()[i], estimator.inverse_depths()[i]);
    }
    let _ = law;
}

#[test]
fn collinear_points_are_singular_with_a_zero_twist_and_untouched_estimates() {
    // Image points on a line, every estimate equal: the back-projected points are collinear
    // in space and the camera can rotate about that line unseen.
    let line: Vec<PixelPoint> = (0..6)
        .map(|i| [200.0 + 30.0 * i as f64, 100.0 + 20.0 * i as f64])
        .collect();
    let goal: Vec<PixelPoint> = line.iter().map(|p| [p[0] + 15.0, p[1] - 5.0]).collect();
    let law = ServoLaw::new(ServoConfig {
        singularity: SingularityThresholds {
            slow: 1e3,
            halt: 1e5,
        },
        ..config(ADAPTIVE, 0.2)
    })
    .unwrap();
    let estimator = NonlinearDepthAdaptation::new(adaptation(1e-3, 1e3), &[0.4; 6]).unwrap();
    let mut state = ServoState::new(&law, 6, Some(estimator)).unwrap();
    law.set_desired(&mut state, &goal).unwrap();
    for k in 0..3 {
        let before = state.inverse_depths().to_vec();
        let out = law
            .step(&mut state, &measurement(k, &seen(&line), None))
            .unwrap();
        assert_eq!(out.status, Status::Singular);
        assert!(out.twist.is_zero());
        assert!(out.conditioning.condition_number >= 1e5);
        assert_eq!(state.inverse_depths(), &before[..]);
    }

    // Known depths of 3-D collinear points.
    let points: Vec<[f64; 3]> = (0..5)
        .map(|i| {
            [
                -0.1 + 0.05 * i as f64,
                0.02 * i as f64,
                0.4 + 0.03 * i as f64,
            ]
        })
        .collect();
    let config = ServoConfig {
        singularity: SingularityThresholds {
            slow: 1e3,
            halt: 1e5,
        },
        ..config(Law::KnownDepth, 0.2)
    };
    let out = first_step(config, &points, &displaced(&points, 0.1, [0.01, 0.0, 0.0]));
    assert_eq!(out.status, Status::Singular);
    assert!(out.twist.is_zero());
}

#[test]
fn slows_down_linearly_between_the_thresholds() {
    let start = object(0.5);
    let goal = displaced(&start, 0.2, [0.02, 0.01, 0.05]);
    let run = |singularity| {
        let config = ServoConfig {
            singularity,
            ..config(Law::KnownDepth, 0.5)
        };
        first_step(config, &start, &goal)
    };
    let free = run(SingularityThresholds {
        slow: 1e9,
        halt: 1e10,
    });
    let cond = free.conditioning.condition_number;
    assert!(cond.is_finite() && cond > 1.0);
    assert_eq!(free.slowdown, 1.0);
    let slowed = run(SingularityThresholds {
        slow: cond / 2.0,
        halt: cond * 2.0,
    });
    let expected = (2.0 * cond - cond) / (2.0 * cond - cond / 2.0);
    assert!((slowed.slowdown - expected).abs() < 1e-12);
    assert!(close(
        &slowed.twist.to_vector(),
        &(free.twist.to_vector() * expected),
        1e-12
    ));
    let halted = run(SingularityThresholds {
        slow: cond / 4.0,
        halt: cond / 2.0,
    });
    assert_eq!(halted.status, Status::Singular);
    assert!(halted.twist.is_zero());
}

/// `law_kind` at gain 0.5 on 12 points, with the paper's estimator when it is the adaptive
/// law, its set-point `goal`.
fn law_towards(
    law_kind: Law,
    goal: &[PixelPoint],
) -> (ServoLaw, ServoState<NonlinearDepthAdaptation>) {
    let law = ServoLaw::new(config(law_kind, 0.5)).unwrap();
    let estimator = matches!(law_kind, Law::Adaptive { .. })
        .then(|| NonlinearDepthAdaptation::new(adaptation(1e-5, 1e4), &[0.2; 12]).unwrap());
    let mut state = ServoState::new(&law, 12, estimator).unwrap();
    law.set_desired(&mut state, goal).unwrap();
    (law, state)
}

#[test]
fn p_equal_to_pd_gives_a_zero_twist_for_every_law() {
    let goal = pixels(&object(0.4));
    let laws = [
        Law::KnownDepth,
        ADAPTIVE,
        Law::FixedDepth {
            depth: 0.3,
            at: EvaluatedAt::Current,
        },
        Law::FixedDepth {
            depth: 0.3,
            at: EvaluatedAt::Desired,
        },
        Law::FixedDepth {
            depth: 0.3,
            at: EvaluatedAt::Mean,
        },
    ];
    for law_kind in laws {
        let (law, mut state) = law_towards(law_kind, &goal);
        let depths = depths_of(&object(0.4));
        let out = law
            .step(&mut state, &measurement(7, &seen(&goal), Some(&depths)))
            .unwrap();
        assert!(out.twist.is_zero(), "{law_kind:?}: {:?}", out.twist);
        assert_eq!(out.lyapunov, 0.0);
    }
}

#[test]
fn saturation_scales_the_whole_twist_and_keeps_its_direction() {
    let start = object(0.5);
    let goal = displaced(&start, 0.3, [0.05, 0.02, 0.1]);
    let run = |limits| {
        let config = ServoConfig {
            limits,
            ..config(Law::KnownDepth, 1.0)
        };
        first_step(config, &start, &goal)
    };
    let free = run(VelocityLimits::NONE);
    assert!(!free.saturated);
    let (v, w) = (free.twist.linear.norm(), free.twist.angular.norm());
    for limits in [
        VelocityLimits {
            max_linear: v / 3.0,
            max_angular: f64::INFINITY,
        },
        VelocityLimits {
            max_linear: f64::INFINITY,
            max_angular: w / 5.0,
        },
        VelocityLimits {
            max_linear: v / 2.0,
            max_angular: w / 4.0,
        },
    ] {
        let limited = run(limits);
        assert!(limited.saturated);
        assert!(limited.twist.linear.norm() <= limits.max_linear * (1.0 + 1e-12));
        assert!(limited.twist.angular.norm() <= limits.max_angular * (1.0 + 1e-12));
        let a = limited.twist.to_vector();
        let b = free.twist.to_vector();
        let cosine = a.dot(&b) / (a.norm() * b.norm());
        assert!(
            (cosine - 1.0).abs() < 1e-12,
            "direction kept: cos = {cosine}"
        );
    }
}

#[test]
fn missing_points_are_left_out_and_keep_their_estimates() {
    let (law, mut state) = adaptive_state(2.5e4);
    let goal = pixels(&displaced(&object(0.3), 0.1, [0.02, 0.0, 0.1]));
    let mut before = Vec::new();
    for k in 0..4u64 {
        let px = pixels(&displaced(
            &object(0.3),
            0.01 * k as f64,
            [0.002 * k as f64, 0.0, 0.01 * k as f64],
        ));
        let mut points = seen(&px);
        if k >= 2 {
            points[3] = None;
            points[7] = None;
        }
        if k == 2 {
            before = state.inverse_depths().to_vec();
        }
        let out = law
            .step(&mut state, &measurement(k, &points, None))
            .unwrap();
        if k == 3 {
            assert_eq!(out.visible_points, 10);
            // The twist is the dense pseudo-inverse's over the ten visible points.
            let keep: Vec<usize> = (0..12).filter(|i| *i != 3 && *i != 7).collect();
            let p: Vec<ImagePoint> = keep
                .iter()
                .map(|i| intrinsics().to_image_plane(px[*i]))
                .collect();
            let pd: Vec<ImagePoint> = keep
                .iter()
                .map(|i| intrinsics().to_image_plane(goal[*i]))
                .collect();
            let thetas: Vec<f64> = keep.iter().map(|i| state.inverse_depths()[*i]).collect();
            let gd = interaction_matrix(&p, &thetas, intrinsics().focal()) * T;
            assert!(close(
                &out.twist.to_vector(),
                &reference_twist(&gd, &errors(&p, &pd), 0.2),
                1e-9
            ));
        }
    }
    assert_eq!(state.inverse_depths()[3], before[3]);
    assert_eq!(state.inverse_depths()[7], before[7]);
    assert_ne!(state.inverse_depths()[0], before[0]);
}

#[test]
fn fewer_than_four_visible_points_stop_the_camera() {
    let (law, mut state) = adaptive_state(2.5e4);
    let px = pixels(&object(0.3));
    law.step(&mut state, &measurement(0, &seen(&px), None))
        .unwrap();
    let before = state.inverse_depths().to_vec();
    let mut points = vec![None; 12];
    for i in 0..3 {
        points[i] = Some(px[i]);
    }
    let out = law
        .step(&mut state, &measurement(1, &points, None))
        .unwrap();
    assert_eq!(out.status, Status::TooFewPoints);
    assert!(out.twist.is_zero());
    assert_eq!(state.inverse_depths(), &before[..]);
}

/// With every point out of view the target is lost: a zero twist and `TooFewPoints`, for
/// every law, the known-depth one too (it has no visible point to want a depth for). With
/// one point in view and no depth, the known-depth law still refuses.
#[test]
fn every_point_out_of_view_is_a_lost_target_for_every_law() {
    let start = pixels(&object(0.4));
    let goal = pixels(&displaced(&object(0.4), 0.1, [0.02, 0.0, 0.03]));
    let laws = [
        Law::KnownDepth,
        ADAPTIVE,
        Law::FixedDepth {
            depth: 0.3,
            at: EvaluatedAt::Current,
        },
    ];
    for law_kind in laws {
        let (law, mut state) = law_towards(law_kind, &goal);
        let depths = depths_of(&object(0.4));
        let moving = law
            .step(&mut state, &measurement(0, &seen(&start), Some(&depths)))
            .unwrap();
        assert!(!moving.twist.is_zero(), "{law_kind:?}");
        let before = state.inverse_depths().to_vec();
        let out = law
            .step(&mut state, &measurement(1, &[None; 12], None))
            .unwrap();
        assert_eq!(out.status, Status::TooFewPoints, "{law_kind:?}");
        assert!(out.twist.is_zero(), "{law_kind:?}: {:?}", out.twist);
        assert_eq!(out.visible_points, 0);
        assert_eq!(state.inverse_depths(), &before[..]);
        // No error to measure: NaN, below no tolerance, and no comparison of V.
        assert!(out.error_rms.is_nan() && out.error_norm.is_nan() && out.lyapunov.is_nan());
        assert_eq!(out.lyapunov_decreased, None);
        let again = law
            .step(&mut state, &measurement(2, &[None; 12], None))
            .unwrap();
        assert_eq!(again.lyapunov_decreased, None, "{law_kind:?}");
    }
    let law = ServoLaw::new(config(Law::KnownDepth, 0.5)).unwrap();
    let mut state = ServoState::<NonlinearDepthAdaptation>::new(&law, 12, None).unwrap();
    law.set_desired(&mut state, &goal).unwrap();
    let mut one = vec![None; 12];
    one[4] = Some(start[4]);
    assert_eq!(
        law.step(&mut state, &measurement(0, &one, None)).err(),
        Some(InputError::MissingDepths)
    );
}

#[test]
fn fixed_depth_evaluates_the_interaction_matrix_where_asked() {
    let start = object(0.5);
    let goal = displaced(&start, 0.2, [0.03, 0.01, 0.05]);
    let (px, gpx) = (pixels(&start), pixels(&goal));
    let (p, pd) = (image_plane(&px), image_plane(&gpx));
    let z = 0.45;
    let f = intrinsics().focal();
    let thetas = vec![1.0 / z; 12];
    let current = interaction_matrix(&p, &thetas, f) * T;
    let desired = interaction_matrix(&pd, &thetas, f) * T;
    for (at, gd) in [
        (EvaluatedAt::Current, current.clone()),
        (EvaluatedAt::Desired, desired.clone()),
        (EvaluatedAt::Mean, (&current + &desired) * 0.5),
    ] {
        let law = ServoLaw::new(config(Law::FixedDepth { depth: z, at }, 0.3)).unwrap();
        let mut state = ServoState::<NonlinearDepthAdaptation>::new(&law, 12, None).unwrap();
        law.set_desired(&mut state, &gpx).unwrap();
        let out = law
            .step(&mut state, &measurement(0, &seen(&px), None))
            .unwrap();
        assert!(
            close(
                &out.twist.to_vector(),
                &reference_twist(&gd, &errors(&p, &pd), 0.3),
                1e-9
            ),
            "{at:?}"
        );
        assert!((state.depth(0).unwrap() - z).abs() < 1e-12);
    }
}

#[test]
fn a_held_twist_repeats_for_hold_samples() {
    let start = object(0.5);
    let goal = displaced(&start, 0.2, [0.03, 0.01, 0.05]);
    let law = ServoLaw::new(ServoConfig {
        hold_samples: 3,
        ..config(Law::KnownDepth, 0.3)
    })
    .unwrap();
    let mut state = ServoState::<NonlinearDepthAdaptation>::new(&law, 12, None).unwrap();
    law.set_desired(&mut state, &pixels(&goal)).unwrap();
    let thetas: Vec<f64> = start.iter().map(|x| 1.0 / x[2]).collect();
    let mut p = image_plane(&pixels(&start));
    let mut twists = Vec::new();
    for k in 0..7u64 {
        let out = law
            .step(
                &mut state,
                &measurement(k, &seen(&to_pixels(&p)), Some(&depths_of(&start))),
            )
            .unwrap();
        assert_eq!(out.status == Status::Holding, k % 3 != 0, "sample {k}");
        twists.push(out.twist);
        p = euler_step(&p, &thetas, &out.twist);
    }
    assert_eq!(twists[0], twists[1]);
    assert_eq!(twists[1], twists[2]);
    assert_ne!(twists[2], twists[3]);
    // The effective period is 3 T: the twist is a third of what the one-sample law gives.
    let one = first_step(config(Law::KnownDepth, 0.3), &start, &goal);
    assert!(close(
        &(twists[0].to_vector() * 3.0),
        &one.twist.to_vector(),
        1e-12
    ));
    // A gap ends the hold at once.
    let out = law
        .step(
            &mut state,
            &measurement(20, &seen(&to_pixels(&p)), Some(&depths_of(&start))),
        )
        .unwrap();
    assert_ne!(out.status, Status::Holding);
}

#[test]
fn the_low_pass_filter_smooths_a_jump() {
    let goal = pixels(&object(0.5));
    let alpha = 0.6;
    let law = ServoLaw::new(ServoConfig {
        filter: Some(LowPass::new(alpha).unwrap()),
        ..config(
            Law::FixedDepth {
                depth: 0.5,
                at: EvaluatedAt::Desired,
            },
            0.3,
        )
    })
    .unwrap();
    let mut state = ServoState::<NonlinearDepthAdaptation>::new(&law, 12, None).unwrap();
    law.set_desired(&mut state, &goal).unwrap();
    let out = law
        .step(&mut state, &measurement(0, &seen(&goal), None))
        .unwrap();
    assert_eq!(out.error_rms, 0.0);
    let jumped: Vec<PixelPoint> = goal.iter().map(|p| [p[0] + 10.0, p[1]]).collect();
    for k in 1..6 {
        let out = law
            .step(&mut state, &measurement(k, &seen(&jumped), None))
            .unwrap();
        let expected = 10.0 * (1.0 - alpha.powi(k as i32));
        assert!(
            (out.error_rms - expected).abs() < 1e-9,
            "sample {k}: {} vs {expected}",
            out.error_rms
        );
    }
}

#[test]
fn converged_below_the_tolerance() {
    let start = object(0.5);
    let law = ServoLaw::new(ServoConfig {
        convergence_tolerance: 0.5,
        ..config(Law::KnownDepth, 0.5)
    })
    .unwrap();
    let mut state = ServoState::<NonlinearDepthAdaptation>::new(&law, 12, None).unwrap();
    let goal = pixels(&start);
    law.set_desired(&mut state, &goal).unwrap();
    let near: Vec<PixelPoint> = goal.iter().map(|p| [p[0] + 0.3, p[1] - 0.2]).collect();
    let far: Vec<PixelPoint> = goal.iter().map(|p| [p[0] + 0.6, p[1]]).collect();
    let d = depths_of(&start);
    let out = law
        .step(&mut state, &measurement(0, &seen(&far), Some(&d)))
        .unwrap();
    assert_eq!(out.status, Status::Tracking);
    let out = law
        .step(&mut state, &measurement(1, &seen(&near), Some(&d)))
        .unwrap();
    assert_eq!(out.status, Status::Converged);
    assert!((out.error_rms - (0.3f64.hypot(0.2))).abs() < 1e-9);
}

#[test]
fn every_invalid_input_leaves_the_state_exactly_as_it_was() {
    let start = object(0.4);
    let px = pixels(&start);
    let law = ServoLaw::new(config(Law::KnownDepth, 0.5)).unwrap();
    let mut state = ServoState::<NonlinearDepthAdaptation>::new(&law, 12, None).unwrap();
    let d = depths_of(&start);
    assert_eq!(
        law.step(
            &mut state,
            &Observation {
                sequence: 0,
                points: &seen(&px),
                depths: Some(&d),
                velocity: None,
            }
        ),
        Err(InputError::NoSetpoint)
    );
    law.set_desired(
        &mut state,
        &pixels(&displaced(&start, 0.1, [0.0, 0.01, 0.02])),
    )
    .unwrap();
    law.step(&mut state, &measurement(0, &seen(&px), Some(&d)))
        .unwrap();
    let snapshot = state.clone();

    let mut nan = seen(&px);
    nan[4] = Some([f64::NAN, 10.0]);
    let mut inf = seen(&px);
    inf[2] = Some([1.0, f64::INFINITY]);
    let short: Vec<Option<PixelPoint>> = seen(&px[..11]);
    let mut negative = d.clone();
    negative[1] = Some(-0.3);
    let mut zero = d.clone();
    zero[0] = Some(0.0);
    let mut nan_depth = d.clone();
    nan_depth[5] = Some(f64::NAN);
    let mut missing_depth = d.clone();
    missing_depth[6] = None;
    let all = seen(&px);
    let cases: Vec<(Observation, InputError)> = vec![
        (
            measurement(1, &nan, Some(&d)),
            InputError::NonFinitePoint { index: 4 },
        ),
        (
            measurement(1, &inf, Some(&d)),
            InputError::NonFinitePoint { index: 2 },
        ),
        (
            measurement(1, &short, Some(&d)),
            InputError::PointCount {
                expected: 12,
                got: 11,
            },
        ),
        (
            measurement(1, &all, Some(&negative)),
            InputError::InvalidDepth {
                index: 1,
                value: -0.3,
            },
        ),
        (
            measurement(1, &all, Some(&zero)),
            InputError::InvalidDepth {
                index: 0,
                value: 0.0,
            },
        ),
        (
            measurement(1, &all, Some(&d[..3])),
            InputError::DepthCount {
                expected: 12,
                got: 3,
            },
        ),
        (
            measurement(1, &all, Some(&missing_depth)),
            InputError::MissingDepths,
        ),
        (measurement(1, &all, None), InputError::MissingDepths),
        (
            measurement(0, &all, Some(&d)),
            InputError::DuplicateSequence(0),
        ),
    ];
    for (m, expected) in &cases {
        assert_eq!(law.step(&mut state, m).as_ref().err(), Some(expected));
        assert_eq!(state, snapshot, "state changed by {expected:?}");
    }
    match law.step(&mut state, &measurement(1, &seen(&px), Some(&nan_depth))) {
        Err(InputError::InvalidDepth { index: 5, value }) => assert!(value.is_nan()),
        other => panic!("{other:?}"),
    }
    assert_eq!(state, snapshot);
    let mut bad_goal = px.clone();
    bad_goal[0] = [f64::NAN, 0.0];
    assert_eq!(
        law.set_desired(&mut state, &bad_goal),
        Err(InputError::NonFinitePoint { index: 0 })
    );
    assert_eq!(
        law.set_desired(&mut state, &px[..5]),
        Err(InputError::PointCount {
            expected: 12,
            got: 5
        })
    );
    assert_eq!(state, snapshot);
    // And the state still works.
    assert!(
        law.step(
            &mut state,
            &Observation {
                sequence: 1,
                points: &seen(&px),
                depths: Some(&d),
                velocity: None,
            }
        )
        .is_ok()
    );
}

#[test]
fn invalid_configurations_are_refused() {
    let base = config(Law::KnownDepth, 0.5);
    for bad in [
        ServoConfig {
            period: 0.0,
            ..base
        },
        ServoConfig {
            period: -0.08,
            ..base
        },
        ServoConfig {
            period: f64::NAN,
            ..base
        },
        ServoConfig {
            sigma: f64::NAN,
            ..base
        },
        ServoConfig { sigma: 0.0, ..base },
        ServoConfig { sigma: 2.0, ..base },
        ServoConfig { sigma: 2.5, ..base },
        ServoConfig {
            sigma: f64::INFINITY,
            ..base
        },
        ServoConfig {
            hold_samples: 0,
            ..base
        },
        ServoConfig {
            law: Law::FixedDepth {
                depth: -1.0,
                at: EvaluatedAt::Current,
            },
            ..base
        },
        ServoConfig {
            limits: VelocityLimits {
                max_linear: 0.0,
                max_angular: 1.0,
            },
            ..base
        },
        ServoConfig {
            singularity: SingularityThresholds {
                slow: 100.0,
                halt: 50.0,
            },
            ..base
        },
        ServoConfig {
            convergence_tolerance: f64::NAN,
            ..base
        },
    ] {
        assert!(ServoLaw::new(bad).is_err(), "{bad:?}");
    }
    let law = ServoLaw::new(base).unwrap();
    assert!(
        ServoLaw::new(ServoConfig {
            sigma: 1.99,
            ..base
        })
        .is_ok()
    );
    assert!(ServoState::<NonlinearDepthAdaptation>::new(&law, 3, None).is_err());
    assert!(ServoState::<NonlinearDepthAdaptation>::new(&law, 257, None).is_err());
    let adaptive = ServoLaw::new(config(ADAPTIVE, 0.5)).unwrap();
    assert!(ServoState::<NonlinearDepthAdaptation>::new(&adaptive, 12, None).is_err());
    let e = NonlinearDepthAdaptation::new(adaptation(1e-5, 1.0), &[0.2; 5]).unwrap();
    assert!(ServoState::new(&adaptive, 12, Some(e)).is_err());
    let mut bad = adaptation(1e-5, 1.0);
    bad.z_max = bad.z_min;
    assert!(NonlinearDepthAdaptation::new(bad, &[0.2; 12]).is_err());
    assert!(NonlinearDepthAdaptation::new(adaptation(0.0, 1.0), &[0.2; 12]).is_err());
    assert!(
        NonlinearDepthAdaptation::new(adaptation(1e-5, 1.0), &[10.0; 12]).is_err(),
        "outside [z_min, z_max]"
    );
}

/// The frames of a small adaptive run: the object turned and pushed a little more each sample.
fn drifting_frames(steps: u64, lateral: f64) -> Vec<Vec<Option<PixelPoint>>> {
    (0..steps)
        .map(|k| {
            let k = k as f64;
            seen(&pixels(&displaced(
                &object(0.3),
                0.005 * k,
                [lateral * k, 0.0, 0.003 * k],
            )))
        })
        .collect()
}

/// A step's output is a function of the law, the state and the measurement only: another
/// session stepped in between with other inputs, or a copy of the state taken half way and
/// stepped on its own, gives the same outputs and the same state bit for bit. (A cache in
/// the law, or state shared between sessions, would break it.)
#[test]
fn a_step_depends_only_on_its_state_and_its_measurement() {
    let (law, mut alone) = adaptive_state(2.5e4);
    let (_, mut interleaved) = adaptive_state(2.5e4);
    let (_, mut other) = adaptive_state(1e3);
    let mine = drifting_frames(20, 0.001);
    let theirs = drifting_frames(20, -0.002);
    let mut copy = None;
    for (k, (frame, foreign)) in mine.iter().zip(&theirs).enumerate() {
        let k = k as u64;
        let expected = law.step(&mut alone, &measurement(k, frame, None));
        law.step(&mut other, &measurement(k, foreign, None))
            .unwrap();
        let got = law.step(&mut interleaved, &measurement(k, frame, None));
        assert_eq!(format!("{expected:?}"), format!("{got:?}"), "step {k}");
        if k == 9 {
            copy = Some(alone.clone());
        }
    }
    assert_eq!(alone, interleaved);
    let mut copy = copy.unwrap();
    for (k, frame) in mine.iter().enumerate().skip(10) {
        law.step(&mut copy, &measurement(k as u64, frame, None))
            .unwrap();
    }
    assert_eq!(copy, alone);
    assert_ne!(alone, other, "the other session really had other inputs");
}

/// One update of eq. (9) for one point, against the arithmetic done by hand.
#[test]
fn one_update_of_eq_9_matches_a_hand_computation() {
    let config = AdaptationConfig {
        gamma1: 1e-5,
        gamma2: 1e3,
        freeze_below: 1e-4,
        min_flow: 1e-6,
        z_min: 0.05,
        z_max: 10.0,
    };
    let mut estimator = NonlinearDepthAdaptation::new(config, &[0.5]).unwrap();
    let twist = CameraTwist {
        linear: nalgebra::Vector3::new(0.01, -0.02, 0.05),
        angular: nalgebra::Vector3::new(0.1, 0.2, -0.05),
    };
    // f = 800 px, T = 0.08 s, p = (40, -30) px, p~ = (5, -3) px, p(k+1) - p(k) = (1.5, -2).
    //   c = T (-f v_x + p_x v_z, -f v_y + p_y v_z)            = (-0.48, 1.16)
    //   B u_R, row x: (p_x p_y / f) w_x - (f + p_x^2 / f) w_y + p_y w_z
    //       = -1.5 * 0.1 - 802 * 0.2 + (-30)(-0.05)            = -159.05
    //   B u_R, row y: (f + p_y^2 / f) w_x - (p_x p_y / f) w_y - p_x w_z
    //       = 801.125 * 0.1 + 1.5 * 0.2 - 40 * (-0.05)          = 82.4125
    //   d = flow - T B u_R                                      = (14.224, -8.593)
    //   e = c theta - d, theta = 2                              = (-15.184, 10.913)
    //   p~^T c = -2.4 - 3.48                                    = -5.88
    //   gamma2 T c^T e = 1e3 * 0.08 * (7.28832 + 12.65908)      = 1595.792
    //   theta' = 2 + 1e-5 (-5.88 - 1595.792)                    = 1.98398328
    let outcome = estimator.update(&Transition {
        focal: 800.0,
        period: 0.08,
        points: &[[40.0, -30.0]],
        errors: &[[5.0, -3.0]],
        flow: Some(&[[1.5, -2.0]]),
        usable: &[true],
        after: &[[41.5, -32.0]],
        visible_after: &[true],
        twist: &twist,
    });
    assert_eq!(
        outcome,
        EstimatorOutcome::Updated {
            points: 1,
            prediction: true
        }
    );
    let theta = estimator.inverse_depths()[0];
    assert!((theta - 1.98398328).abs() < 1e-12, "theta {theta}");
    // Without the prediction term (after a gap) only p~^T c moves it: 2 - 5.88e-5.
    estimator.reset();
    estimator.update(&Transition {
        focal: 800.0,
        period: 0.08,
        points: &[[40.0, -30.0]],
        errors: &[[5.0, -3.0]],
        flow: None,
        usable: &[true],
        after: &[[41.5, -32.0]],
        visible_after: &[true],
        twist: &twist,
    });
    let theta = estimator.inverse_depths()[0];
    assert!((theta - (2.0 - 5.88e-5)).abs() < 1e-12, "theta {theta}");
}

/// The lagged law (the paper's experiment): at step k, after u(k), the update uses p(k),
/// p~(k), u(k) and p(k) - p(k-1). Checked against the estimator run on exactly those.
#[test]
fn the_lagged_law_updates_from_the_last_displacement_and_the_new_twist() {
    let lagged = Law::Adaptive {
        difference: Displacement::Lagged,
    };
    let law = ServoLaw::new(config(lagged, 0.2)).unwrap();
    let estimator = NonlinearDepthAdaptation::new(adaptation(1e-5, 2e4), &[0.2; 12]).unwrap();
    let mut reference = estimator.clone();
    let mut state = ServoState::new(&law, 12, Some(estimator)).unwrap();
    let goal = pixels(&displaced(&object(0.3), 0.1, [0.02, 0.0, 0.1]));
    law.set_desired(&mut state, &goal).unwrap();
    let frames = drifting_frames(2, 0.002);
    let first = law
        .step(&mut state, &measurement(0, &frames[0], None))
        .unwrap();
    assert_eq!(
        first.estimator,
        EstimatorOutcome::NotRun,
        "nothing to difference yet"
    );
    let second = law
        .step(&mut state, &measurement(1, &frames[1], None))
        .unwrap();
    assert!(matches!(
        second.estimator,
        EstimatorOutcome::Updated {
            points: 12,
            prediction: true
        }
    ));
    let p0 = image_plane(&to_plain(&frames[0]));
    let p1 = image_plane(&to_plain(&frames[1]));
    let pd = image_plane(&goal);
    let flow: Vec<ImagePoint> = p1
        .iter()
        .zip(&p0)
        .map(|(a, b)| [a[0] - b[0], a[1] - b[1]])
        .collect();
    reference.update(&Transition {
        focal: intrinsics().focal(),
        period: T,
        points: &p1,
        errors: &errors(&p1, &pd),
        flow: Some(&flow),
        usable: &[true; 12],
        after: &p1,
        visible_after: &[true; 12],
        twist: &second.twist,
    });
    assert_eq!(state.inverse_depths(), reference.inverse_depths());
    assert_ne!(
        state.inverse_depths(),
        &[5.0; 12][..],
        "the estimates moved"
    );
}

fn to_plain(frame: &[Option<PixelPoint>]) -> Vec<PixelPoint> {
    frame.iter().map(|p| p.unwrap()).collect()
}

/// Depths that the law does not use are still checked: nonsense is refused whatever the
/// law, and valid depths change nothing for a law that estimates or fixes them.
#[test]
fn depths_are_checked_by_every_law_and_used_only_by_known_depth() {
    let fixed = Law::FixedDepth {
        depth: 0.3,
        at: EvaluatedAt::Current,
    };
    let start = object(0.3);
    let goal = pixels(&displaced(&start, 0.1, [0.02, 0.0, 0.1]));
    let all = seen(&pixels(&start));
    let true_depths = depths_of(&start);
    let mut negative = true_depths.clone();
    negative[0] = Some(-1.0);
    let mut infinite = true_depths.clone();
    infinite[3] = Some(f64::INFINITY);
    for law_kind in [ADAPTIVE, fixed] {
        let law = ServoLaw::new(config(law_kind, 0.2)).unwrap();
        let estimator = (law_kind == ADAPTIVE)
            .then(|| NonlinearDepthAdaptation::new(adaptation(1e-5, 2e4), &[0.2; 12]).unwrap());
        let mut with = ServoState::new(&law, 12, estimator).unwrap();
        law.set_desired(&mut with, &goal).unwrap();
        let mut without = with.clone();
        let snapshot = with.clone();
        for (bad, expected) in [
            (
                &negative[..],
                InputError::InvalidDepth {
                    index: 0,
                    value: -1.0,
                },
            ),
            (
                &infinite[..],
                InputError::InvalidDepth {
                    index: 3,
                    value: f64::INFINITY,
                },
            ),
            (
                &true_depths[..5],
                InputError::DepthCount {
                    expected: 12,
                    got: 5,
                },
            ),
        ] {
            assert_eq!(
                law.step(&mut with, &measurement(0, &all, Some(bad))),
                Err(expected),
                "{law_kind:?}"
            );
            assert_eq!(with, snapshot, "{law_kind:?}: a refusal changed the state");
        }
        let a = law
            .step(&mut with, &measurement(0, &all, Some(&true_depths)))
            .unwrap();
        let b = law.step(&mut without, &measurement(0, &all, None)).unwrap();
        assert_eq!(a, b, "{law_kind:?}: valid depths are ignored");
    }
}

#[test]
fn reset_returns_to_the_initial_estimates() {
    let (law, mut state) = adaptive_state(2.5e4);
    let initial = state.inverse_depths().to_vec();
    for k in 0..5u64 {
        let px = pixels(&displaced(
            &object(0.3),
            0.01 * k as f64,
            [0.002 * k as f64, 0.0, 0.01 * k as f64],
        ));
        law.step(&mut state, &measurement(k, &seen(&px), None))
            .unwrap();
    }
    assert_ne!(state.inverse_depths(), &initial[..]);
    state.reset();
    assert_eq!(state.inverse_depths(), &initial[..]);
    assert_eq!(state.last_sequence(), None);
}

fn delayed_run(law_delay: f64) -> (f64, f64) {
    adaptive_run_with(1e6, 60, 0.7, law_delay)
}

#[test]
fn the_actuation_delay_is_credited_to_the_twists_that_acted() {
    let (before, compensated) = delayed_run(0.7 * T);
    let (_, uncompensated) = delayed_run(0.0);
    assert!(compensated < 0.01 * before, "{before} -> {compensated}");
    assert!(
        compensated < 0.1 * uncompensated,
        "compensated {compensated} vs not {uncompensated}"
    );
    assert!(
        ServoLaw::new(ServoConfig {
            actuation_delay: T,
            ..config(ADAPTIVE, 0.1)
        })
        .is_err(),
        "a delay of a whole period"
    );
    assert!(
        ServoLaw::new(ServoConfig {
            actuation_delay: -0.01,
            ..config(ADAPTIVE, 0.1)
        })
        .is_err()
    );
}

const SCHEDULE: AdaptiveGain = AdaptiveGain {
    at_zero: 1.2,
    at_infinity: 0.1,
    slope_at_zero: 0.02,
};

/// The adaptive gain's schedule: `lambda(0)`, `lambda(inf)` and `lambda'(0)` as configured
/// (the slope by central differences), falling, and inside `[at_infinity, at_zero]`.
#[test]
fn the_adaptive_gain_has_the_configured_ends_and_slope() {
    let g = SCHEDULE;
    assert_eq!(g.at(0.0), 1.2);
    assert!((g.at(1e6) - 0.1).abs() < 1e-12);
    let h = 1e-4;
    let slope = (g.at(h) - g.at(-h)) / (2.0 * h);
    assert!((slope + 0.02).abs() < 1e-8, "lambda'(0) = {slope}");
    let mut last = f64::INFINITY;
    for k in 0..2000 {
        let lambda = g.at(f64::from(k) * 0.5);
        assert!(
            lambda < last && (0.1..=1.2).contains(&lambda),
            "at {k}: {lambda}"
        );
        last = lambda;
    }
    let flat = AdaptiveGain {
        at_infinity: 0.7,
        at_zero: 0.7,
        slope_at_zero: 3.0,
    };
    assert_eq!(flat.at(0.0), 0.7);
    assert_eq!(flat.at(50.0), 0.7);
}

/// Both sides of the bound: a schedule that stays inside (0, 2) is taken, one that could
/// leave it is refused, as a fixed sigma is.
#[test]
fn an_adaptive_gain_outside_0_2_is_refused() {
    let with = |g: AdaptiveGain| {
        ServoLaw::new(ServoConfig {
            adaptive_gain: Some(g),
            ..config(Law::KnownDepth, 0.5)
        })
        .map(drop)
    };
    let ok = [
        SCHEDULE,
        AdaptiveGain {
            at_zero: 1.999,
            ..SCHEDULE
        },
        AdaptiveGain {
            at_infinity: 1e-12,
            ..SCHEDULE
        },
        AdaptiveGain {
            slope_at_zero: 0.0,
            ..SCHEDULE
        },
    ];
    for g in ok {
        assert_eq!(with(g), Ok(()), "{g:?}");
    }
    let refused = [
        AdaptiveGain {
            at_zero: 2.0,
            ..SCHEDULE
        },
        AdaptiveGain {
            at_zero: f64::NAN,
            ..SCHEDULE
        },
        AdaptiveGain {
            at_infinity: 0.0,
            ..SCHEDULE
        },
        AdaptiveGain {
            at_infinity: 1.3,
            ..SCHEDULE
        },
        AdaptiveGain {
            slope_at_zero: -0.01,
            ..SCHEDULE
        },
        AdaptiveGain {
            slope_at_zero: f64::INFINITY,
            ..SCHEDULE
        },
    ];
    for g in refused {
        assert!(
            matches!(with(g), Err(ConfigError::Gain(_))),
            "{g:?}: {:?}",
            with(g)
        );
    }
}

/// Proposition 1 with the adaptive gain, on the Euler model with the true depths: each step
/// is eq. (7) with that step's gain, `lambda(e(k))` from its RMS error, so V falls at every
/// step; and the run reaches the goal in fewer steps than the fixed gain `lambda(inf)`,
/// with a first twist no larger than the fixed gain `lambda(0)` would command.
#[test]
fn proposition_1_holds_step_by_step_with_the_adaptive_gain() {
    let start = object(0.5);
    let goal = displaced(&start, 0.3, [0.03, -0.02, 0.06]);
    let pd = image_plane(&pixels(&goal));
    let thetas: Vec<f64> = start.iter().map(|p| 1.0 / p[2]).collect();
    let depths: Vec<Option<f64>> = thetas.iter().map(|t| Some(1.0 / t)).collect();
    let run = |gain: Option<AdaptiveGain>, sigma: f64| {
        let law = ServoLaw::new(ServoConfig {
            adaptive_gain: gain,
            ..config(Law::KnownDepth, sigma)
        })
        .unwrap();
        let mut state =
            ServoState::<NonlinearDepthAdaptation>::new(&law, start.len(), None).unwrap();
        law.set_desired(&mut state, &pixels(&goal)).unwrap();
        let mut p = image_plane(&pixels(&start));
        // The part of p~ the law can act on (G_d G_d^+ p~): it goes to zero; on the Euler
        // model with the start's depths the rest of V need not.
        let projected = |p: &[ImagePoint]| projected_error(p, &thetas, &pd);
        let e0 = projected(&p);
        let mut first = None;
        for k in 0..400u64 {
            let v = lyapunov(&p, &pd);
            if projected(&p) < 1e-8 * e0 {
                return (k, first.unwrap());
            }
            let step = law
                .step(
                    &mut state,
                    &measurement(k, &seen(&to_pixels(&p)), Some(&depths)),
                )
                .unwrap();
            let lambda = gain.map_or(sigma, |g| g.at(step.error_rms));
            let predicted = (lambda * lambda - 2.0 * lambda) * projected_error(&p, &thetas, &pd);
            first.get_or_insert(step.twist.to_vector().norm());
            p = euler_step(&p, &thetas, &step.twist);
            let dv = lyapunov(&p, &pd) - v;
            assert!(
                (dv - predicted).abs() <= 1e-6 * v.max(1e-3),
                "step {k}: dV {dv} vs eq. (7) {predicted} with lambda {lambda}"
            );
            if -predicted > 1e-9 * v {
                assert!(dv < 0.0, "step {k}: V rose from {v} by {dv}");
            } else {
                assert!(
                    dv <= 1e-9 * v.max(1e-3),
                    "step {k}: V rose from {v} by {dv}"
                );
            }
        }
        panic!("not converged in 400 steps: {} of {e0}", projected(&p));
    };
    let (adaptive, adaptive_first) = run(Some(SCHEDULE), 0.5);
    let (slow, _) = run(None, SCHEDULE.at_infinity);
    let (_, fast_first) = run(None, SCHEDULE.at_zero);
    assert!(adaptive < slow / 2, "{adaptive} steps against {slow}");
    assert!(
        adaptive_first < fast_first,
        "{adaptive_first} vs {fast_first}"
    );
}
