//! The control law alone in a closed loop with an ideal camera: a rigid object of 12 points,
//! a camera that moves exactly with each twist for one period, the adaptive law of eq. (9)
//! (or, with `observer`, the depth observer) starting from 0.2 m for every depth. Prints
//! one line per second and a summary.
//!
//! `cargo run --release -p servo-server --example servo_loop [observer] [gamma1 gamma2 sigma]`

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use servo_law::*;

fn main() {
    let observer = std::env::args().nth(1).as_deref() == Some("observer");
    let args: Vec<f64> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let gamma1 = args.first().copied().unwrap_or(1e-5);
    let gamma2 = args.get(1).copied().unwrap_or(2e5);
    let sigma = args.get(2).copied().unwrap_or(0.1);
    let period = 0.08;
    let k = Intrinsics::new(800.0, 800.0, 320.0, 240.0).expect("valid intrinsics");
    let kind = if observer {
        Law::Observer
    } else {
        Law::Adaptive {
            difference: Displacement::Forward,
        }
    };
    let law = ServoLaw::new(ServoConfig {
        period,
        sigma,
        singularity: SingularityThresholds {
            slow: 1e4,
            halt: 1e6,
        },
        // As a session does: the observer's noise is what convergence allows for.
        pixel_noise: if observer {
            ObserverConfig::default().pixel_noise
        } else {
            0.0
        },
        ..ServoConfig::new(k, kind)
    })
    .expect("valid configuration");
    let adaptation = AdaptationConfig {
        gamma1,
        gamma2,
        freeze_below: 1e-4,
        z_max: 5.0,
        ..AdaptationConfig::default()
    };
    let n = 12;
    let estimator = if observer {
        let o = DepthObserver::new(ObserverConfig::default(), &vec![0.2; n], &vec![0.2; n]);
        Estimator::Observer(o.expect("valid observer"))
    } else {
        let a = NonlinearDepthAdaptation::new(adaptation, &vec![0.2; n]).expect("valid gains");
        Estimator::Adaptation(a)
    };
    let mut state = ServoState::new(&law, n, Some(estimator)).expect("valid state");

    // The object, in the world frame; the goal pose looks at it from 0.3 m.
    let object: Vec<Point3<f64>> = (0..n)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / n as f64;
            let r = if i % 2 == 0 { 0.06 } else { 0.04 };
            Point3::new(r * a.cos(), r * a.sin(), 0.04 * ((i % 3) as f64 - 1.0))
        })
        .collect();
    let goal = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, -0.3),
        UnitQuaternion::identity(),
    );
    let mut camera = goal
        * Isometry3::from_parts(
            Translation3::new(0.04, -0.03, -0.08),
            UnitQuaternion::from_euler_angles(0.15, -0.1, 0.4),
        );
    let see = |pose: &Isometry3<f64>| -> Vec<Option<PixelPoint>> {
        object
            .iter()
            .map(|x| {
                let c = pose.inverse_transform_point(x);
                k.project([c.x, c.y, c.z])
            })
            .collect()
    };
    let depths = |pose: &Isometry3<f64>| -> Vec<f64> {
        object
            .iter()
            .map(|x| pose.inverse_transform_point(x).z)
            .collect()
    };
    let desired: Vec<PixelPoint> = see(&goal)
        .into_iter()
        .map(|p| p.expect("goal sees all"))
        .collect();
    law.set_desired(&mut state, &desired)
        .expect("valid set-point");
    let mut converged_at = None;
    for step in 0..(30.0 / period) as u64 {
        let m = see(&camera);
        let out = law
            .step(
                &mut state,
                &Observation {
                    sequence: step,
                    points: &m,
                    depths: None,
                    velocity: None,
                },
            )
            .expect("valid measurement");
        let truth = depths(&camera);
        let depth_error = (0..n)
            .map(|i| (state.depth(i).unwrap_or(f64::NAN) - truth[i]).abs() / truth[i])
            .sum::<f64>()
            / n as f64;
        if out.status == Status::Converged && converged_at.is_none() {
            converged_at = Some(step as f64 * period);
        }
        if step % 25 == 0 {
            println!(
                "t {:5.2} s  rms {:8.3} px  depth err {:5.1} %  |v| {:.4} m/s  |w| {:.4} rad/s  cond {:7.1}  {:?}",
                step as f64 * period,
                out.error_rms,
                100.0 * depth_error,
                out.twist.linear.norm(),
                out.twist.angular.norm(),
                out.conditioning.condition_number,
                out.status
            );
        }
        // The camera moves with the twist (camera frame) for one period, exactly.
        let v = out.twist.linear * period;
        let w = out.twist.angular * period;
        let delta = Isometry3::new(Vector3::new(v.x, v.y, v.z), Vector3::new(w.x, w.y, w.z));
        camera *= delta;
    }
    match converged_at {
        Some(t) => println!("converged (rms < 0.5 px) at {t:.2} s"),
        None => println!("did not converge in 30 s"),
    }
}
