//! `stalled`: short of the goal, the law acting on almost none of the image error for
//! `STALL_STEPS` steps in a row. A set-point whose error lies outside the range of `G` (a
//! wrong equilibrium, built by hand) stalls after exactly that many steps; a run that
//! converges, a camera at its goal under noise and a task the free axes can do never do.

mod common;

use common::*;
use nalgebra::DVector;
use servo_law::interaction_matrix::interaction_matrix;
use servo_law::*;

/// A set-point `p_d = p - v` with `v`, of `rms` px RMS, orthogonal to the range of `G(p)`:
/// `G^+ p~ = 0`, so the known-depth law commands nothing though the error is not zero.
fn wrong_equilibrium(start: &[[f64; 3]], rms: f64) -> Vec<PixelPoint> {
    let p = image_plane(&pixels(start));
    let thetas: Vec<f64> = start.iter().map(|x| 1.0 / x[2]).collect();
    let g = interaction_matrix(&p, &thetas, intrinsics().focal());
    let w = DVector::from_fn(2 * p.len(), |i, _| ((i * 7919) % 13) as f64 - 6.0);
    let pinv = g.clone().svd(true, true).pseudo_inverse(1e-12).unwrap();
    let mut v = &w - &g * (pinv * &w);
    v *= rms * (p.len() as f64).sqrt() / v.norm();
    let residual = g.transpose() * &v;
    assert!(residual.norm() < 1e-6 * g.norm() * v.norm(), "{residual}");
    let desired: Vec<ImagePoint> = p
        .iter()
        .enumerate()
        .map(|(i, q)| [q[0] - v[2 * i], q[1] - v[2 * i + 1]])
        .collect();
    to_pixels(&desired)
}

/// The statuses of `steps` steps of a still camera seeing `start`, with a deterministic
/// jitter of up to `noise` px on every coordinate.
fn statuses(
    config: ServoConfig,
    start: &[[f64; 3]],
    goal: &[PixelPoint],
    noise: f64,
    steps: u64,
) -> Vec<Status> {
    let law = ServoLaw::new(config).unwrap();
    let mut state = ServoState::<Estimator>::new(&law, start.len(), None).unwrap();
    law.set_desired(&mut state, goal).unwrap();
    let depths = depths_of(start);
    (0..steps)
        .map(|k| {
            let seen: Vec<Option<PixelPoint>> = pixels(start)
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    let n = noise * (((k as usize * 31 + i * 17) % 11) as f64 / 5.0 - 1.0);
                    Some([p[0] + n, p[1] - n])
                })
                .collect();
            law.step(&mut state, &measurement(k, &seen, Some(&depths)))
                .unwrap()
                .status
        })
        .collect()
}

#[test]
fn an_error_outside_the_range_of_g_stalls_after_stall_steps() {
    let start = object(0.5);
    let goal = wrong_equilibrium(&start, 2.0);
    let s = statuses(config(Law::KnownDepth, 0.5), &start, &goal, 0.0, 40);
    let n = STALL_STEPS as usize;
    assert!(s[..n - 1].iter().all(|s| *s == Status::Tracking), "{s:?}");
    assert!(s[n - 1..].iter().all(|s| *s == Status::Stalled), "{s:?}");
    // A new set-point starts the count again.
    let law = ServoLaw::new(config(Law::KnownDepth, 0.5)).unwrap();
    let mut state = ServoState::<Estimator>::new(&law, start.len(), None).unwrap();
    law.set_desired(&mut state, &goal).unwrap();
    let (seen_now, depths) = (seen(&pixels(&start)), depths_of(&start));
    let mut last = Status::Tracking;
    for k in 0..u64::from(STALL_STEPS) {
        last = law
            .step(&mut state, &measurement(k, &seen_now, Some(&depths)))
            .unwrap()
            .status;
    }
    assert_eq!(last, Status::Stalled);
    law.set_desired(&mut state, &goal).unwrap();
    let after = law
        .step(&mut state, &measurement(99, &seen_now, Some(&depths)))
        .unwrap();
    assert_eq!(after.status, Status::Tracking);
}

#[test]
fn a_law_that_moves_the_error_never_stalls() {
    let start = object(0.5);
    // Most of the error in the range of G (a reachable goal), still camera: every step
    // acts on the error, however long it is not removed.
    let goal = pixels(&displaced(&start, 0.1, [0.01, 0.0, 0.02]));
    let s = statuses(config(Law::KnownDepth, 0.5), &start, &goal, 0.0, 60);
    assert!(s.iter().all(|s| *s == Status::Tracking), "{s:?}");
    // At the goal, up to 0.8 px of jitter and no allowance for it: not converged, not
    // stalled.
    let at_goal = pixels(&start);
    let s = statuses(config(Law::KnownDepth, 0.5), &start, &at_goal, 0.8, 60);
    assert!(!s.contains(&Status::Stalled), "{s:?}");
    assert!(s.contains(&Status::Tracking), "{s:?}");
}
