//! What the robot is allowed to do with the twist: the axes it can move (the law solved in
//! the reduced space) and how fast the twist may change (acceleration and jerk limits),
//! against hand computations and in closed loops on the exact rigid motion of the camera.

mod common;

use common::*;
use nalgebra::{DMatrix, DVector, Vector3};
use servo_law::interaction_matrix::interaction_matrix;
use servo_law::*;

/// A SCARA's camera: x, y, z and the rotation about the optical axis.
const SCARA: AxisMask = AxisMask([true, true, true, false, false, true]);
/// A pan-tilt unit's: rotation about x and y only.
const PAN_TILT: AxisMask = AxisMask([false, false, false, true, true, false]);

const ACCELERATION: RateLimit = RateLimit {
    linear: 0.05,
    angular: 0.2,
};
const JERK: RateLimit = RateLimit {
    linear: 0.5,
    angular: 2.0,
};

/// The known-depth law at gain 0.5 on `axes`.
fn on_axes(axes: AxisMask) -> ServoConfig {
    ServoConfig {
        axes,
        ..config(Law::KnownDepth, 0.5)
    }
}

/// The known-depth law at gain 0.5 under `shaping`.
fn shaped_by(shaping: Option<MotionShaping>) -> ServoConfig {
    ServoConfig {
        shaping,
        ..config(Law::KnownDepth, 0.5)
    }
}

fn shaping(jerk: Option<RateLimit>) -> Option<MotionShaping> {
    Some(MotionShaping {
        acceleration: ACCELERATION,
        jerk,
    })
}

/// `-sigma G_r^+ p~` by QR of the kept columns of `G_d = T G`, with zeros on the dropped
/// axes; and the condition number and smallest singular value of that `G_r`.
fn reduced_reference(
    p: &[ImagePoint],
    thetas: &[f64],
    pd: &[ImagePoint],
    axes: &AxisMask,
    sigma: f64,
) -> ([f64; 6], f64, f64) {
    let g = interaction_matrix(p, thetas, intrinsics().focal()) * T;
    let kept: Vec<usize> = (0..6).filter(|&j| axes.free(j)).collect();
    let gr = DMatrix::from_fn(g.nrows(), kept.len(), |r, c| g[(r, kept[c])]);
    let e = DVector::from_iterator(2 * p.len(), errors(p, pd).iter().flat_map(|e| [e[0], e[1]]));
    let s = gr.clone().singular_values();
    let (max, min) = (s.max(), s.min());
    // Least squares by QR: nalgebra's SVD pseudo-inverse loses three digits here, where
    // `G_r` has two equal singular values.
    let qr = gr.qr();
    let ur = qr
        .r()
        .solve_upper_triangular(&(qr.q().transpose() * e))
        .unwrap()
        * (-sigma);
    let mut u = [0.0; 6];
    for (c, &j) in kept.iter().enumerate() {
        u[j] = ur[c];
    }
    (u, max / min, min)
}

#[test]
fn the_reduced_law_is_the_pseudo_inverse_of_the_kept_columns() {
    let start = object(0.6);
    let goal = displaced(&start, 0.2, [0.02, -0.01, 0.05]);
    let thetas: Vec<f64> = start.iter().map(|p| 1.0 / p[2]).collect();
    let (p, pd) = (image_plane(&pixels(&start)), image_plane(&pixels(&goal)));
    for axes in [
        AxisMask::ALL,
        SCARA,
        PAN_TILT,
        AxisMask([false, false, true, false, false, false]),
    ] {
        let out = first_step(on_axes(axes), &start, &goal);
        let (u, cond, min) = reduced_reference(&p, &thetas, &pd, &axes, 0.5);
        let got = out.twist.to_vector();
        for j in 0..6 {
            if axes.free(j) {
                assert!(
                    (got[j] - u[j]).abs() <= 1e-9 * (1.0 + u[j].abs()),
                    "{axes:?} axis {j}: {} vs {}",
                    got[j],
                    u[j]
                );
            } else {
                assert_eq!(got[j], 0.0, "{axes:?}: a dropped axis moves");
            }
        }
        let c = out.conditioning;
        assert!(
            (c.condition_number - cond).abs() <= 1e-5 * cond,
            "{axes:?}: condition number {} vs {cond}",
            c.condition_number
        );
        assert!(
            (c.min_singular_value - min).abs() <= 1e-5 * min,
            "{axes:?}: smallest singular value {} vs {min}",
            c.min_singular_value
        );
    }
    // The reduced law is not the full law clipped: the kept axes make up for the dropped.
    let full = first_step(config(Law::KnownDepth, 0.5), &start, &goal).twist;
    let scara = first_step(on_axes(SCARA), &start, &goal).twist;
    assert!((full.linear - scara.linear).norm() > 1e-3 * full.linear.norm());
}

/// Moves camera-frame points by a constant twist for `dt`: the exact rigid motion.
fn fly(points: &mut [[f64; 3]], twist: &CameraTwist, dt: f64) {
    let (r, t) = twist.motion_over(dt);
    for x in points {
        let y = r * Vector3::from(*x) - t;
        *x = [y.x, y.y, y.z];
    }
}

/// What a closed loop did, step by step.
struct Run {
    twists: Vec<CameraTwist>,
    statuses: Vec<Status>,
    shaped: Vec<bool>,
    /// The first step with the RMS image error below 0.01 px.
    converged_at: Option<usize>,
    final_rms: f64,
}

/// The camera flying under `config`'s law (known depths) from `start` towards `goal`, for
/// at most `steps` steps.
fn closed_loop(config: ServoConfig, start: &[[f64; 3]], goal: &[[f64; 3]], steps: usize) -> Run {
    let law = ServoLaw::new(config).unwrap();
    let mut state = ServoState::<Estimator>::new(&law, start.len(), None).unwrap();
    law.set_desired(&mut state, &pixels(goal)).unwrap();
    let mut points = start.to_vec();
    let mut run = Run {
        twists: Vec::new(),
        statuses: Vec::new(),
        shaped: Vec::new(),
        converged_at: None,
        final_rms: f64::NAN,
    };
    for k in 0..steps {
        let (seen_now, depths) = (seen(&pixels(&points)), depths_of(&points));
        let out = law
            .step(&mut state, &measurement(k as u64, &seen_now, Some(&depths)))
            .unwrap();
        run.final_rms = out.error_rms;
        if out.error_rms < 0.01 {
            run.converged_at = Some(k);
            break;
        }
        fly(&mut points, &out.twist, T);
        run.twists.push(out.twist);
        run.statuses.push(out.status);
        run.shaped.push(out.shaped);
    }
    run
}

#[test]
fn a_task_the_free_axes_can_do_converges_and_one_they_cannot_does_not() {
    // The goal differs from the start by a translation and a rotation about the optical
    // axis: a SCARA's camera can reach it.
    let start = object(0.6);
    let goal = displaced(&start, 0.25, [0.03, -0.02, 0.04]);
    let scara = closed_loop(on_axes(SCARA), &start, &goal, 400);
    assert!(
        scara.converged_at.is_some(),
        "SCARA: {} px left",
        scara.final_rms
    );
    for u in &scara.twists {
        assert_eq!((u.angular.x, u.angular.y), (0.0, 0.0));
    }
    assert!(!scara.statuses.contains(&Status::Stalled));
    // A pan-tilt unit cannot translate: it settles where rotation alone takes it, short of
    // the goal, with its other axes still at rest, and stalls there.
    let pan_tilt = closed_loop(on_axes(PAN_TILT), &start, &goal, 400);
    assert!(pan_tilt.converged_at.is_none());
    assert!(pan_tilt.final_rms > 1.0, "{} px", pan_tilt.final_rms);
    // And says so: what is left is what its axes cannot remove.
    assert_eq!(pan_tilt.statuses.last(), Some(&Status::Stalled));
    for u in &pan_tilt.twists {
        assert_eq!((u.linear, u.angular.z), (Vector3::zeros(), 0.0));
    }
}

#[test]
fn no_free_axis_is_refused() {
    let refused = ServoLaw::new(ServoConfig {
        axes: AxisMask([false; 6]),
        ..config(Law::KnownDepth, 0.5)
    });
    assert!(matches!(refused, Err(ConfigError::Axes(_))), "{refused:?}");
}

/// The change of a twist from the one before, per second, in its two parts.
fn rates(a: &CameraTwist, b: &CameraTwist) -> (f64, f64) {
    (
        (b.linear - a.linear).norm() / T,
        (b.angular - a.angular).norm() / T,
    )
}

fn within(rate: (f64, f64), limit: RateLimit) -> bool {
    rate.0 <= limit.linear * (1.0 + 1e-9) && rate.1 <= limit.angular * (1.0 + 1e-9)
}

/// A start far enough from its goal that the law's first twist is large.
fn far() -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let start = object(0.6);
    (start.clone(), displaced(&start, 0.3, [0.04, -0.03, 0.08]))
}

#[test]
fn from_rest_the_twist_ramps_within_the_acceleration_limit_and_still_converges() {
    let (start, goal) = far();
    let free = closed_loop(config(Law::KnownDepth, 0.5), &start, &goal, 400);
    let shaped = closed_loop(shaped_by(shaping(None)), &start, &goal, 400);
    // Without limits the first twist jumps past what the limit allows; with them every
    // change, the first from rest included, is within it.
    assert!(!within(
        rates(&CameraTwist::ZERO, &free.twists[0]),
        ACCELERATION
    ));
    let mut last = CameraTwist::ZERO;
    for (k, u) in shaped.twists.iter().enumerate() {
        assert!(within(rates(&last, u), ACCELERATION), "step {k}");
        last = *u;
    }
    // The first twist points where the law's does, at the most the limit allows.
    let (u0, f0) = (shaped.twists[0].to_vector(), free.twists[0].to_vector());
    assert!(u0.normalize().dot(&f0.normalize()) > 1.0 - 1e-12);
    let (v, w) = rates(&CameraTwist::ZERO, &shaped.twists[0]);
    assert!(
        (v - ACCELERATION.linear).abs() < 1e-9 || (w - ACCELERATION.angular).abs() < 1e-9,
        "{v} m/s^2, {w} rad/s^2"
    );
    assert!(shaped.shaped[0]);
    // It converges, later than without limits, and by then the limits no longer bite.
    let (n_free, n_shaped) = (free.converged_at.unwrap(), shaped.converged_at.unwrap());
    assert!(n_shaped > n_free, "{n_shaped} vs {n_free} steps");
    assert!(!shaped.shaped.last().unwrap());
}

#[test]
fn a_jerk_limit_bounds_the_change_of_acceleration() {
    let (start, goal) = far();
    let run = closed_loop(shaped_by(shaping(Some(JERK))), &start, &goal, 600);
    assert!(run.converged_at.is_some(), "{} px left", run.final_rms);
    let (mut last, mut accel) = (CameraTwist::ZERO, CameraTwist::ZERO);
    let mut jerk_bit = false;
    for (k, u) in run.twists.iter().enumerate() {
        assert!(within(rates(&last, u), ACCELERATION), "step {k}");
        let a = CameraTwist {
            linear: (u.linear - last.linear) / T,
            angular: (u.angular - last.angular) / T,
        };
        assert!(within(rates(&accel, &a), JERK), "step {k}: jerk");
        jerk_bit |= !within(
            rates(&accel, &a),
            RateLimit {
                linear: JERK.linear * 0.999,
                angular: JERK.angular * 0.999,
            },
        );
        (last, accel) = (*u, a);
    }
    assert!(
        jerk_bit,
        "the jerk limit never bit: the test proves nothing"
    );
}

#[test]
fn with_twists_sent_to_the_tool_the_ramp_bounds_the_tools_acceleration() {
    // The camera 25 cm off the flange's axis: the turn the task needs swings the tool.
    let hand_eye = nalgebra::Isometry3::translation(0.25, 0.0, 0.1);
    let frames = Frames::new(hand_eye, proto::TwistFrame::Tool, proto::TwistFrame::Tool);
    let lever = hand_eye.inverse().translation.vector;
    let (start, goal) = far();
    let at_tool = |u: &CameraTwist| u.at(&lever);
    let tool = closed_loop(
        ServoConfig {
            frames,
            ..shaped_by(shaping(None))
        },
        &start,
        &goal,
        600,
    );
    let camera = closed_loop(shaped_by(shaping(None)), &start, &goal, 600);
    assert!(tool.converged_at.is_some(), "{} px left", tool.final_rms);
    let mut last = CameraTwist::ZERO;
    for (k, u) in tool.twists.iter().enumerate() {
        assert!(
            within(rates(&at_tool(&last), &at_tool(u)), ACCELERATION),
            "step {k}: the tool's origin"
        );
        last = *u;
    }
    // Shaped at the camera's origin instead, the tool's origin accelerates past the limit.
    let mut last = CameraTwist::ZERO;
    let worst = camera
        .twists
        .iter()
        .map(|u| {
            let r = rates(&at_tool(&last), &at_tool(u)).0;
            last = *u;
            r
        })
        .fold(0.0, f64::max);
    assert!(worst > 1.2 * ACCELERATION.linear, "{worst} m/s^2");
}

/// Steps of [`moving_fast`] before the twist is large.
const WARM_UP: u64 = 8;

/// The known-depth law under `shaping`, `WARM_UP` steps from [`far`]'s start towards its
/// goal: the law, its state, where the points are and the twist now commanded.
fn moving_fast(
    shaping: Option<MotionShaping>,
) -> (ServoLaw, ServoState<Estimator>, Vec<[f64; 3]>, CameraTwist) {
    let (start, goal) = far();
    let law = ServoLaw::new(shaped_by(shaping)).unwrap();
    let mut state = ServoState::<Estimator>::new(&law, start.len(), None).unwrap();
    law.set_desired(&mut state, &pixels(&goal)).unwrap();
    let mut points = start;
    let mut moving = CameraTwist::ZERO;
    for k in 0..WARM_UP {
        let (now, depths) = (seen(&pixels(&points)), depths_of(&points));
        moving = law
            .step(&mut state, &measurement(k, &now, Some(&depths)))
            .unwrap()
            .twist;
        fly(&mut points, &moving, T);
    }
    (law, state, points, moving)
}

/// Steps towards the goal until the twist is large, then `event` changes the state or the
/// measurement; returns the twists from that step on.
fn after_event(
    shaping: Option<MotionShaping>,
    event: impl Fn(&ServoLaw, &mut ServoState<Estimator>, &mut Vec<Option<PixelPoint>>),
) -> (CameraTwist, Vec<(CameraTwist, Status)>) {
    let (law, mut state, mut points, moving) = moving_fast(shaping);
    let mut after = Vec::new();
    for k in WARM_UP..WARM_UP + 40 {
        let (mut now, depths) = (seen(&pixels(&points)), depths_of(&points));
        if k == WARM_UP {
            event(&law, &mut state, &mut now);
        }
        let out = law
            .step(&mut state, &measurement(k, &now, Some(&depths)))
            .unwrap();
        fly(&mut points, &out.twist, T);
        after.push((out.twist, out.status));
    }
    (moving, after)
}

#[test]
fn a_lost_target_ramps_down_to_rest_and_stops_at_once_without_limits() {
    let lose = |_: &ServoLaw, _: &mut ServoState<Estimator>, now: &mut Vec<Option<PixelPoint>>| {
        now.iter_mut().skip(2).for_each(|p| *p = None);
    };
    // Moving fast, then only two points in view from then on.
    let (law, mut state, mut points, mut last) = moving_fast(shaping(None));
    assert!(!last.is_zero());
    let mut steps_to_rest = None;
    for k in WARM_UP..60u64 {
        let (mut now, depths) = (seen(&pixels(&points)), depths_of(&points));
        lose(&law, &mut state, &mut now);
        let out = law
            .step(&mut state, &measurement(k, &now, Some(&depths)))
            .unwrap();
        assert_eq!(out.status, Status::TooFewPoints);
        assert!(within(rates(&last, &out.twist), ACCELERATION), "step {k}");
        // It only slows down, along the line to rest.
        assert!(out.twist.to_vector().norm() < last.to_vector().norm() || last.is_zero());
        if out.twist.is_zero() {
            steps_to_rest.get_or_insert(k - WARM_UP);
        }
        fly(&mut points, &out.twist, T);
        last = out.twist;
    }
    let (v, w) = (last.linear.norm(), last.angular.norm());
    assert_eq!((v, w), (0.0, 0.0));
    assert!(steps_to_rest.unwrap() >= 1, "{steps_to_rest:?}");
    // Without limits the first lost step is at rest already.
    let (_, after) = after_event(None, lose);
    assert_eq!(after[0], (CameraTwist::ZERO, Status::TooFewPoints));
}

#[test]
fn a_new_setpoint_and_a_reset_ramp_from_the_twist_commanded() {
    let (start, _) = far();
    // Back to where it started: the law now wants the opposite way.
    let back = pixels(&start);
    let new_setpoint = move |law: &ServoLaw, state: &mut ServoState<Estimator>, _: &mut _| {
        law.set_desired(state, &back).unwrap();
    };
    let reset = |_: &ServoLaw, state: &mut ServoState<Estimator>, _: &mut _| state.reset();
    let at_rest = |_: &ServoLaw, state: &mut ServoState<Estimator>, _: &mut _| {
        state.assume_at_rest();
    };
    for (name, shaped) in [
        ("set-point", after_event(shaping(None), new_setpoint)),
        ("reset", after_event(shaping(None), reset)),
    ] {
        let (moving, after) = shaped;
        let mut last = moving;
        for (k, (u, _)) in after.iter().enumerate() {
            assert!(within(rates(&last, u), ACCELERATION), "{name}, step {k}");
            last = *u;
        }
    }
    // The robot stopped (it went silent): the ramp starts again from rest.
    let (moving, after) = after_event(shaping(None), at_rest);
    assert!(!moving.is_zero());
    assert!(within(rates(&CameraTwist::ZERO, &after[0].0), ACCELERATION));
    assert!(!within(
        rates(&moving, &after[0].0),
        RateLimit {
            linear: 1e-6,
            angular: 1e-6,
        }
    ));
    // Without limits the new set-point's first twist jumps.
    let back = pixels(&start);
    let (moving, after) = after_event(None, move |law, state, _| {
        law.set_desired(state, &back).unwrap();
    });
    assert!(!within(rates(&moving, &after[0].0), ACCELERATION));
}

#[test]
fn the_observer_learns_depths_from_the_twist_commanded_after_shaping() {
    let (start, goal) = far();
    let true_depths: Vec<f64> = start.iter().map(|p| p[2]).collect();
    let initial: Vec<f64> = true_depths.iter().map(|z| z * 1.5).collect();
    let std: Vec<f64> = initial.iter().map(|z| z * 0.5).collect();
    let law = ServoLaw::new(ServoConfig {
        shaping: shaping(Some(JERK)),
        ..config(Law::Observer, 0.5)
    })
    .unwrap();
    let estimator =
        Estimator::Observer(DepthObserver::new(ObserverConfig::default(), &initial, &std).unwrap());
    let mut state = ServoState::new(&law, start.len(), Some(estimator)).unwrap();
    law.set_desired(&mut state, &pixels(&goal)).unwrap();
    let mut points = start.clone();
    let mut rms = f64::INFINITY;
    for k in 0..600u64 {
        let now = seen(&pixels(&points));
        let out = law.step(&mut state, &measurement(k, &now, None)).unwrap();
        rms = out.error_rms;
        if rms < 0.01 {
            break;
        }
        fly(&mut points, &out.twist, T);
    }
    assert!(rms < 0.01, "{rms} px left");
    for (i, p) in points.iter().enumerate() {
        let z = state.depth(i).unwrap();
        assert!(
            (z - p[2]).abs() < 0.01 * p[2],
            "point {i}: {z} m vs {} m",
            p[2]
        );
    }
}

#[test]
fn limits_that_are_not_finite_and_positive_are_refused() {
    let with = |s: MotionShaping| ServoLaw::new(shaped_by(Some(s))).map(drop);
    assert_eq!(with(shaping(Some(JERK)).unwrap()), Ok(()));
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let rate = |linear| RateLimit {
            linear,
            angular: 1.0,
        };
        for s in [
            MotionShaping {
                acceleration: rate(bad),
                jerk: None,
            },
            MotionShaping {
                acceleration: ACCELERATION,
                jerk: Some(rate(bad)),
            },
            MotionShaping {
                acceleration: RateLimit {
                    linear: 1.0,
                    angular: bad,
                },
                jerk: None,
            },
        ] {
            assert!(matches!(with(s), Err(ConfigError::Limits(_))), "{s:?}");
        }
    }
}
