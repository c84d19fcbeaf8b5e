//! Twists in the tool's and the base's frames, as a session configures them: against the
//! adjoint written out by hand as a 6x6 matrix, with the estimators shown to work in the
//! camera frame whatever frame the robot speaks in, the limits on the frame the twists go
//! to, and every tool pose and hand-eye transform that is not a pose refused.

mod common;

use common::*;
use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};
use proto::{Measurement, Pose, SessionConfig, Twist, TwistFrame};
use servo_law::proto_conversion::{self as conversion, Estimator};
use servo_law::*;

/// The camera 4 cm right of the flange and 12 cm out, looking a little aside.
fn hand_eye() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.04, -0.02, 0.12),
        UnitQuaternion::from_euler_angles(0.2, -0.15, 1.3),
    )
}

fn wire(p: &Isometry3<f64>) -> Pose {
    let q = p.rotation.quaternion();
    Pose {
        position: p.translation.vector.into(),
        orientation: [q.i, q.j, q.k, q.w],
    }
}

/// The tool, somewhere in the base frame, turned well away from it.
fn tool_pose(k: u64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.5, 0.1 * k as f64, 0.3),
        UnitQuaternion::from_euler_angles(2.5, 0.4 + 0.01 * k as f64, -1.0),
    )
}

/// A session of `law` whose twists go in `frame` and whose measured velocity comes in
/// `velocity`, without velocity limits unless `max_linear` says so.
fn session(
    law: serde_json::Value,
    frame: TwistFrame,
    velocity: TwistFrame,
    max_linear: f64,
) -> (ServoLaw, ServoState<Estimator>) {
    session_on(&hand_eye(), law, frame, velocity, max_linear)
}

/// The same, the camera at `hand_eye` on the tool.
fn session_on(
    hand_eye: &Isometry3<f64>,
    law: serde_json::Value,
    frame: TwistFrame,
    velocity: TwistFrame,
    max_linear: f64,
) -> (ServoLaw, ServoState<Estimator>) {
    let i = intrinsics();
    let config: SessionConfig = serde_json::from_value(serde_json::json!({
        "camera": {"fx": i.fx, "fy": i.fy, "cx": i.cx, "cy": i.cy},
        "points": 12,
        "sigma": 0.5,
        "law": law,
        "limits": {"max_linear": max_linear, "max_angular": 100.0},
        "hand_eye": wire(hand_eye),
        "twist_frame": frame,
        "velocity_frame": velocity,
        "convergence_tolerance": 0.0,
        "setpoint": pixels(&object(0.5)),
    }))
    .unwrap();
    conversion::law_and_state(&config).unwrap()
}

fn observer() -> serde_json::Value {
    serde_json::json!({"kind": "observer", "initial_depth": 0.8})
}

/// `Ad = [R, [p]x R; 0, R]` for the pose `(R, p)` of frame A in frame B: B's twist from
/// A's, as a 6x6 matrix.
fn adjoint_matrix(a_in_b: &Isometry3<f64>) -> Matrix6<f64> {
    let r: Matrix3<f64> = a_in_b.rotation.to_rotation_matrix().into_inner();
    let p = a_in_b.translation.vector;
    let mut ad = Matrix6::zeros();
    ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    ad.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(p.cross_matrix() * r));
    ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
    ad
}

/// The base's axes for both halves of a twist.
fn rotation_matrix(p: &Isometry3<f64>) -> Matrix6<f64> {
    let r: Matrix3<f64> = p.rotation.to_rotation_matrix().into_inner();
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
    m
}

fn vector(t: &Twist) -> Vector6<f64> {
    Vector6::new(
        t.linear[0],
        t.linear[1],
        t.linear[2],
        t.angular[0],
        t.angular[1],
        t.angular[2],
    )
}

fn wire_twist(u: &Vector6<f64>) -> Twist {
    Twist {
        linear: [u[0], u[1], u[2]],
        angular: [u[3], u[4], u[5]],
    }
}

fn measure(seq: u64, points: &[[f64; 3]]) -> Measurement {
    Measurement {
        seq,
        points: seen(&pixels(points)),
        depths: None,
        velocity: None,
        stamp_ns: None,
        depth_priors: None,
        tool_pose: None,
    }
}

/// The object as the camera sees it after moving with `u` (camera frame) for `T`.
fn moved(points: &[[f64; 3]], u: &Vector6<f64>) -> Vec<[f64; 3]> {
    let (r, t) = CameraTwist::from_vector(u).motion_over(T);
    points
        .iter()
        .map(|p| (r * Vector3::from(*p) - t).into())
        .collect()
}

/// The start: the goal turned, shifted and further away.
fn start() -> Vec<[f64; 3]> {
    displaced(&object(0.5), 0.3, [0.03, -0.02, 0.15])
}

#[test]
fn tool_and_base_twists_are_the_camera_twist_through_the_adjoint() {
    let ad = adjoint_matrix(&hand_eye());
    let mut sessions: Vec<_> = TwistFrame::ALL
        .iter()
        .map(|&f| (f, session(observer(), f, f, 100.0)))
        .collect();
    let mut points = start();
    for k in 0..20 {
        let tool = tool_pose(k);
        let mut m = measure(k, &points);
        m.tool_pose = Some(wire(&tool));
        let results: Vec<_> = sessions
            .iter_mut()
            .map(|(f, (law, state))| {
                let (out, sent) = conversion::step(law, state, &m, false).unwrap();
                let r = conversion::result_of("s", &out, &sent, state);
                assert_eq!(r.frame, *f);
                (r, state.inverse_depths().to_vec())
            })
            .collect();
        let camera = vector(&results[0].0.twist);
        let tool_twist = vector(&results[1].0.twist);
        let base_twist = vector(&results[2].0.twist);
        assert!(camera.norm() > 1e-6, "step {k}: the camera moves");
        assert!(
            close(&tool_twist, &(ad * camera), 1e-12),
            "step {k}: {tool_twist} against {}",
            ad * camera
        );
        assert!(
            close(&base_twist, &(rotation_matrix(&tool) * ad * camera), 1e-12),
            "step {k}"
        );
        // The estimators saw the same camera motion in every session.
        assert_eq!(
            results[1].1, results[0].1,
            "step {k}: tool session's depths"
        );
        assert_eq!(
            results[2].1, results[0].1,
            "step {k}: base session's depths"
        );
        points = moved(&points, &camera);
    }
}

#[test]
fn a_measured_velocity_in_any_frame_gives_the_estimators_the_same_camera_motion() {
    let ad = adjoint_matrix(&hand_eye());
    let mut sessions: Vec<_> = TwistFrame::ALL
        .iter()
        .map(|&f| session(observer(), TwistFrame::Camera, f, 100.0))
        .collect();
    let mut points = start();
    // The robot moves a little slower than it is told (its own controller), and says so.
    let mut measured = Vector6::zeros();
    for k in 0..20 {
        let tool = tool_pose(k);
        let in_frame = [
            measured,
            ad * measured,
            rotation_matrix(&tool) * ad * measured,
        ];
        let mut outputs = Vec::new();
        for ((law, state), v) in sessions.iter_mut().zip(in_frame) {
            let mut m = measure(k, &points);
            m.tool_pose = Some(wire(&tool));
            m.velocity = (k > 0).then(|| wire_twist(&v));
            let (out, _) = conversion::step(law, state, &m, false).unwrap();
            outputs.push((out.twist, state.inverse_depths().to_vec()));
        }
        for (twist, thetas) in &outputs[1..] {
            assert!(close(&twist.to_vector(), &outputs[0].0.to_vector(), 1e-9));
            for (a, b) in thetas.iter().zip(&outputs[0].1) {
                assert!((a - b).abs() <= 1e-9 * b.abs(), "step {k}: {a} against {b}");
            }
        }
        measured = outputs[0].0.to_vector() * 0.9;
        points = moved(&points, &measured);
    }
    // And the depths were learned from that motion: nearer the truth than where they began.
    let (_, state) = &sessions[0];
    let (z, truth) = (1.0 / state.inverse_depths()[0], points[0][2]);
    assert!(
        (z - truth).abs() < 0.5 * (0.8 - truth).abs(),
        "{z} against {truth}"
    );
}

#[test]
fn the_limits_bound_the_speed_of_the_frame_the_twists_are_sent_in() {
    // A large turn about the optical axis, with the camera 30 cm off the tool's axis: the
    // camera backs off a little, the tool's origin swings.
    let hand_eye = Isometry3::translation(0.3, 0.0, 0.1);
    let goal = object(0.5);
    let turned = displaced(&goal, 0.6, [0.0, 0.0, 0.0]);
    let max = 0.01;
    let m = measure(0, &turned);
    let lever = hand_eye.inverse().translation.vector;
    let step = |frame| {
        let (law, mut state) = session_on(
            &hand_eye,
            serde_json::json!({"kind": "known_depth"}),
            frame,
            frame,
            max,
        );
        let m = Measurement {
            depths: Some(depths_of(&turned)),
            ..m.clone()
        };
        conversion::step(&law, &mut state, &m, false).unwrap()
    };
    let (camera_out, camera_sent) = step(TwistFrame::Camera);
    let (tool_out, tool_sent) = step(TwistFrame::Tool);
    // Limited in the tool's frame: the tool's origin at the limit, and the camera's twist
    // a scaled copy of the camera session's.
    assert!(tool_out.saturated);
    assert!(
        (tool_sent.linear.norm() - max).abs() < 1e-12,
        "{tool_sent:?}"
    );
    let ratio = tool_out.twist.angular.norm() / camera_out.twist.angular.norm();
    assert!(close(
        &tool_out.twist.to_vector(),
        &(camera_out.twist.to_vector() * ratio),
        1e-9
    ));
    // The camera session keeps its own origin within the limit, and its tool origin,
    // which it does not bound, goes faster.
    assert!(camera_sent.linear.norm() <= max + 1e-12);
    let camera_at_tool = camera_out.twist.at(&lever).linear.norm();
    assert!(camera_at_tool > 1.5 * max, "{camera_at_tool}");
}

#[test]
fn a_base_session_refuses_a_tool_pose_that_is_missing_or_not_a_pose() {
    let (law, mut state) = session(observer(), TwistFrame::Base, TwistFrame::Base, 100.0);
    let good = Measurement {
        tool_pose: Some(wire(&tool_pose(0))),
        ..measure(0, &start())
    };
    conversion::step(&law, &mut state, &good, false).unwrap();
    let before = state.clone();
    let pose = |position: [f64; 3], orientation: [f64; 4]| Measurement {
        seq: 1,
        tool_pose: Some(Pose {
            position,
            orientation,
        }),
        ..good.clone()
    };
    let cases = [
        (
            Measurement {
                seq: 1,
                tool_pose: None,
                ..good.clone()
            },
            InputError::MissingToolPose,
        ),
        (
            pose([0.0; 3], [0.0; 4]),
            InputError::InvalidToolPose("the orientation must be a unit quaternion [x, y, z, w]"),
        ),
        (
            pose([0.0; 3], [0.0, 0.0, 0.0, 1.1]),
            InputError::InvalidToolPose("the orientation must be a unit quaternion [x, y, z, w]"),
        ),
        (
            pose([f64::NAN, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]),
            InputError::InvalidToolPose("every number must be finite"),
        ),
    ];
    for (m, expected) in cases {
        assert_eq!(
            conversion::step(&law, &mut state, &m, false),
            Err(LawError::Input(expected.clone()))
        );
        assert_eq!(state, before, "{expected:?} changed the state");
    }
    assert!(
        LawError::Input(InputError::MissingToolPose)
            .to_string()
            .contains("tool_pose")
    );
    // A session in the tool or camera frame does not read it.
    let (law, mut state) = session(observer(), TwistFrame::Tool, TwistFrame::Tool, 100.0);
    conversion::step(&law, &mut state, &pose([0.0; 3], [0.0; 4]), false).unwrap();
}

#[test]
fn a_hand_eye_transform_must_be_a_pose() {
    let i = intrinsics();
    for orientation in [[0.0, 0.0, 0.0, 2.0], [0.0; 4], [0.5, 0.5, 0.5, 0.4]] {
        let config: SessionConfig = serde_json::from_value(serde_json::json!({
            "camera": {"fx": i.fx, "fy": i.fy, "cx": i.cx, "cy": i.cy},
            "points": 4,
            "hand_eye": {"position": [0, 0, 0.1], "orientation": orientation},
            "twist_frame": "tool",
        }))
        .unwrap();
        let e = conversion::law_and_state(&config).unwrap_err();
        assert!(
            matches!(e, LawError::Config(ConfigError::HandEye(_))),
            "{e}"
        );
        assert!(
            e.to_string().contains("hand_eye") && e.to_string().contains("unit quaternion"),
            "{e}"
        );
    }
}
