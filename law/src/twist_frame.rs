//! The frames a robot speaks in: the law works in the camera's optical frame, and a
//! session may send its twists, and take the robot's measured velocity, in the tool's
//! frame or the robot's base frame instead (docs/protocol.md, "Frames").
//!
//! A twist here is a frame's motion as robot interfaces give it: the linear velocity of
//! the frame's origin and the angular velocity, both in the frame's axes. Between the
//! camera and the tool, rigidly attached, it changes with the adjoint of the hand-eye
//! transform, which moves the reference point as well as the axes. A base-frame twist is
//! the tool's twist in the base's axes (a UR's `speedL`, MoveIt Servo in its planning
//! frame): a rotation by the tool's orientation, whatever the tool's position.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use proto::TwistFrame;

use crate::twist::CameraTwist;

/// A twist in a frame the robot names: its origin's velocity (m/s) and the angular
/// velocity (rad/s), both in that frame's axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTwist {
    pub frame: TwistFrame,
    pub linear: Vector3<f64>,
    pub angular: Vector3<f64>,
}

/// Frame B's twist when frame A, rigidly attached to it with its pose in B `a_in_b =
/// (R, p)`, moves with `(v_a, w_a)`: the adjoint, `w_b = R w_a`, `v_b = R v_a + p x w_b`
/// (B's origin is at `-p` from A's, so it moves at `v + w x (-p)`).
pub fn adjoint(
    a_in_b: &Isometry3<f64>,
    linear: &Vector3<f64>,
    angular: &Vector3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    let w = a_in_b.rotation * angular;
    let v = a_in_b.rotation * linear + a_in_b.translation.vector.cross(&w);
    (v, w)
}

/// How far a quaternion's norm may be from 1 and still be taken for a rotation (and
/// normalised): float32 round trips and hand-typed three-digit values pass, a scale does not.
pub const UNIT_TOLERANCE: f64 = 1e-3;

/// A pose from a position (m) and a quaternion `[x, y, z, w]`; `Err` with why it is not
/// one: a number not finite, or a quaternion that is not a rotation.
pub fn pose_of(position: [f64; 3], orientation: [f64; 4]) -> Result<Isometry3<f64>, &'static str> {
    if !position.iter().chain(&orientation).all(|c| c.is_finite()) {
        return Err("every number must be finite");
    }
    let [x, y, z, w] = orientation;
    let q = Quaternion::new(w, x, y, z);
    if (q.norm() - 1.0).abs() > UNIT_TOLERANCE {
        return Err("the orientation must be a unit quaternion [x, y, z, w]");
    }
    Ok(Isometry3::from_parts(
        Translation3::from(Vector3::from(position)),
        UnitQuaternion::new_normalize(q),
    ))
}

/// A session's frames, fixed for its life.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frames {
    /// The camera's pose in the tool's frame (the hand-eye calibration).
    hand_eye: Isometry3<f64>,
    /// The tool's pose in the camera's frame, its inverse.
    tool_in_camera: Isometry3<f64>,
    /// The frame of the twists the session sends.
    pub twist: TwistFrame,
    /// The frame of the velocity robots measure and send.
    pub velocity: TwistFrame,
}

impl Default for Frames {
    /// Everything in the camera frame, as the paper's law.
    fn default() -> Self {
        Self::new(
            Isometry3::identity(),
            TwistFrame::Camera,
            TwistFrame::Camera,
        )
    }
}

impl Frames {
    pub fn new(hand_eye: Isometry3<f64>, twist: TwistFrame, velocity: TwistFrame) -> Self {
        Self {
            hand_eye,
            tool_in_camera: hand_eye.inverse(),
            twist,
            velocity,
        }
    }

    pub fn hand_eye(&self) -> &Isometry3<f64> {
        &self.hand_eye
    }

    /// Whether a step needs the tool's orientation in the base frame.
    pub fn needs_tool_pose(&self) -> bool {
        self.twist == TwistFrame::Base || self.velocity == TwistFrame::Base
    }

    /// The point whose speed the velocity and acceleration limits bound, in camera
    /// coordinates: the origin of the frame the twists are sent in (the tool's for `tool`
    /// and `base`), so that the robot is never told to move faster than the limits.
    pub fn limited_point(&self) -> Vector3<f64> {
        match self.twist {
            TwistFrame::Camera => Vector3::zeros(),
            TwistFrame::Tool | TwistFrame::Base => self.tool_in_camera.translation.vector,
        }
    }

    /// The camera twist `u` in the session's twist frame; `tool` is the tool's pose in the
    /// base frame, read for `base` only (the caller has checked it is there).
    pub fn from_camera(&self, u: &CameraTwist, tool: Option<&Isometry3<f64>>) -> FrameTwist {
        let (linear, angular) = match self.twist {
            TwistFrame::Camera => (u.linear, u.angular),
            TwistFrame::Tool => adjoint(&self.hand_eye, &u.linear, &u.angular),
            TwistFrame::Base => {
                let (v, w) = adjoint(&self.hand_eye, &u.linear, &u.angular);
                let r = tool.map_or(UnitQuaternion::identity(), |t| t.rotation);
                (r * v, r * w)
            }
        };
        FrameTwist {
            frame: self.twist,
            linear,
            angular,
        }
    }

    /// A measured velocity, given in the session's velocity frame, as the camera's twist.
    pub fn to_camera(
        &self,
        linear: &Vector3<f64>,
        angular: &Vector3<f64>,
        tool: Option<&Isometry3<f64>>,
    ) -> CameraTwist {
        let (linear, angular) = match self.velocity {
            TwistFrame::Camera => (*linear, *angular),
            TwistFrame::Tool => adjoint(&self.tool_in_camera, linear, angular),
            TwistFrame::Base => {
                let r = tool
                    .map_or(UnitQuaternion::identity(), |t| t.rotation)
                    .inverse();
                adjoint(&self.tool_in_camera, &(r * linear), &(r * angular))
            }
        };
        CameraTwist { linear, angular }
    }
}

#[cfg(test)]
mod tests {
    use std::f64::consts::FRAC_PI_2;

    use nalgebra::Vector3;

    use super::*;

    fn v(x: f64, y: f64, z: f64) -> Vector3<f64> {
        Vector3::new(x, y, z)
    }

    fn close(a: &Vector3<f64>, b: &Vector3<f64>) -> bool {
        (a - b).norm() < 1e-12
    }

    /// The camera 0.1 m along the tool's z, turned 90 degrees about it (camera x along
    /// tool y, camera y along tool -x).
    fn turned_and_offset() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.1),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), FRAC_PI_2),
        )
    }

    #[test]
    fn the_tool_twist_is_the_adjoint_worked_by_hand() {
        let frames = Frames::new(turned_and_offset(), TwistFrame::Tool, TwistFrame::Tool);
        // The camera moves along its x at 0.2 m/s: the tool along its y, nothing else.
        let u = CameraTwist {
            linear: v(0.2, 0.0, 0.0),
            angular: v(0.0, 0.0, 0.0),
        };
        let t = frames.from_camera(&u, None);
        assert!(close(&t.linear, &v(0.0, 0.2, 0.0)), "{t:?}");
        assert!(close(&t.angular, &Vector3::zeros()));
        // The camera turns about its y at 1 rad/s: the tool turns about its -x, and its
        // origin, 0.1 m behind the camera on the axis of the turn's lever, swings:
        // w = (-1, 0, 0); v = p x w = (0, 0, 0.1) x (-1, 0, 0) = (0, -0.1, 0).
        let u = CameraTwist {
            linear: Vector3::zeros(),
            angular: v(0.0, 1.0, 0.0),
        };
        let t = frames.from_camera(&u, None);
        assert!(close(&t.angular, &v(-1.0, 0.0, 0.0)), "{t:?}");
        assert!(close(&t.linear, &v(0.0, -0.1, 0.0)), "{t:?}");
        // Turning about the optical axis, which is the tool's z: no lever, no swing.
        let u = CameraTwist {
            linear: Vector3::zeros(),
            angular: v(0.0, 0.0, 0.5),
        };
        let t = frames.from_camera(&u, None);
        assert!(close(&t.angular, &v(0.0, 0.0, 0.5)) && close(&t.linear, &Vector3::zeros()));
    }

    #[test]
    fn a_base_twist_is_the_tool_twist_in_the_base_axes() {
        let frames = Frames::new(turned_and_offset(), TwistFrame::Base, TwistFrame::Base);
        // The tool pointing down (turned 180 degrees about the base's x), somewhere.
        let tool = Isometry3::from_parts(
            Translation3::new(0.5, 0.2, 0.4),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
        let u = CameraTwist {
            linear: v(0.2, 0.0, 0.0),
            angular: v(0.0, 1.0, 0.0),
        };
        let t = frames.from_camera(&u, Some(&tool));
        // In the tool: v = (0, 0.2 - 0.1, 0), w = (-1, 0, 0); about x by 180: y and z flip.
        assert!(close(&t.linear, &v(0.0, -0.1, 0.0)), "{t:?}");
        assert!(close(&t.angular, &v(-1.0, 0.0, 0.0)), "{t:?}");
        assert_eq!(t.frame, TwistFrame::Base);
        // The position does not enter.
        let elsewhere = Isometry3::from_parts(Translation3::new(-3.0, 9.0, 1.0), tool.rotation);
        assert_eq!(frames.from_camera(&u, Some(&elsewhere)), t);
    }

    #[test]
    fn the_adjoint_moves_the_tool_as_the_camera_moves() {
        // Integrate both frames for a short time with their twists: the camera stays at
        // the hand-eye pose from the tool, to first order in dt.
        let hand_eye = Isometry3::from_parts(
            Translation3::new(0.03, -0.05, 0.12),
            UnitQuaternion::from_euler_angles(0.3, -0.7, 1.1),
        );
        let frames = Frames::new(hand_eye, TwistFrame::Tool, TwistFrame::Tool);
        let u = CameraTwist {
            linear: v(0.05, -0.02, 0.08),
            angular: v(0.4, 0.3, -0.6),
        };
        let t = frames.from_camera(&u, None);
        let dt = 1e-6;
        let step = |linear: Vector3<f64>, angular: Vector3<f64>| {
            Isometry3::from_parts(
                Translation3::from(linear * dt),
                UnitQuaternion::from_scaled_axis(angular * dt),
            )
        };
        let tool = Isometry3::identity() * step(t.linear, t.angular);
        let camera = hand_eye * step(u.linear, u.angular);
        let drift = (tool * hand_eye).inverse() * camera;
        assert!(drift.translation.vector.norm() < 1e-11, "{drift:?}");
        assert!(drift.rotation.angle() < 1e-11, "{drift:?}");
    }

    #[test]
    fn a_measured_velocity_comes_back_to_the_camera() {
        let tool = Isometry3::from_parts(
            Translation3::new(0.1, 0.0, 0.3),
            UnitQuaternion::from_euler_angles(-0.2, 0.9, 2.0),
        );
        let u = CameraTwist {
            linear: v(0.01, 0.02, -0.03),
            angular: v(-0.1, 0.05, 0.2),
        };
        for frame in TwistFrame::ALL {
            let frames = Frames::new(turned_and_offset(), frame, frame);
            let t = frames.from_camera(&u, Some(&tool));
            let back = frames.to_camera(&t.linear, &t.angular, Some(&tool));
            assert!(
                close(&back.linear, &u.linear) && close(&back.angular, &u.angular),
                "{frame:?}: {back:?}"
            );
        }
    }

    #[test]
    fn the_limited_point_is_the_tool_origin_unless_twists_are_the_cameras() {
        let camera = Frames::new(turned_and_offset(), TwistFrame::Camera, TwistFrame::Camera);
        assert_eq!(camera.limited_point(), Vector3::zeros());
        let tool = Frames::new(turned_and_offset(), TwistFrame::Tool, TwistFrame::Camera);
        // The tool's origin is 0.1 m behind the camera on its optical axis.
        assert!(close(&tool.limited_point(), &v(0.0, 0.0, -0.1)));
    }

    #[test]
    fn a_pose_must_be_finite_and_turn_by_a_unit_quaternion() {
        let p = pose_of([0.1, 0.2, 0.3], [0.0, 0.0, 0.0, 1.0]).unwrap();
        assert_eq!(p.translation.vector, v(0.1, 0.2, 0.3));
        // Three digits are near enough, and normalised.
        let q = pose_of([0.0; 3], [0.0, 0.707, 0.0, 0.707]).unwrap();
        assert!((q.rotation.angle() - FRAC_PI_2).abs() < 1e-12);
        assert!(pose_of([0.0; 3], [0.0, 0.0, 0.0, 0.0]).is_err());
        assert!(pose_of([0.0; 3], [0.0, 0.0, 0.0, 1.01]).is_err());
        assert!(pose_of([f64::NAN, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]).is_err());
        assert!(pose_of([0.0; 3], [0.0, f64::INFINITY, 0.0, 1.0]).is_err());
    }
}
