//! The arm's own controller: a twist (the camera's, the flange's, or the flange's in the
//! base's axes) becomes joint velocities through the hand-eye transform and the Jacobian
//! (damped least squares near singularities), limited as a whole to the joint velocity
//! limits, and integrated at 1 kHz with the joint position limits. The flange is the tool.

use nalgebra::{Isometry3, Vector3, Vector6};
use proto::TwistFrame;

use crate::puma560::{self, Joints, Q_MAX, Q_MIN};

/// What one joint-velocity command did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    pub qd: Vector6<f64>,
    /// The joint velocity was scaled down to the limits.
    pub velocity_limited: bool,
    /// Damping was active (near a singularity).
    pub damped: bool,
}

#[derive(Debug, Clone)]
pub struct Arm {
    pub q: Joints,
    /// The camera in the flange frame.
    pub hand_eye: Isometry3<f64>,
    pub damping_threshold: f64,
    pub damping: f64,
    /// Integration steps that stopped a joint at a position limit.
    pub position_limit_hits: u64,
}

impl Arm {
    pub fn camera_pose(&self) -> Isometry3<f64> {
        puma560::fkine(&self.q) * self.hand_eye
    }

    /// The flange's (the tool's) pose in the base frame.
    pub fn tool_pose(&self) -> Isometry3<f64> {
        puma560::fkine(&self.q)
    }

    /// Joint velocities that move the camera with `linear`, `angular` (camera frame).
    pub fn command(&self, linear: Vector3<f64>, angular: Vector3<f64>) -> Command {
        self.command_in(TwistFrame::Camera, linear, angular)
    }

    /// Joint velocities for the twist `linear`, `angular` given in `frame`.
    pub fn command_in(
        &self,
        frame: TwistFrame,
        linear: Vector3<f64>,
        angular: Vector3<f64>,
    ) -> Command {
        let flange = puma560::fkine(&self.q);
        // The Jacobian's twist: the flange origin's velocity and the angular velocity, in
        // the base's axes (the `base` frame's twist).
        let (v_flange, w) = match frame {
            TwistFrame::Base => (linear, angular),
            TwistFrame::Tool => (flange.rotation * linear, flange.rotation * angular),
            TwistFrame::Camera => {
                let camera = flange * self.hand_eye;
                let w = camera.rotation * angular;
                let v_camera = camera.rotation * linear;
                // The flange origin moves as the camera origin less the lever arm's rotation.
                let arm = camera.translation.vector - flange.translation.vector;
                (v_camera - w.cross(&arm), w)
            }
        };
        let x = Vector6::new(v_flange.x, v_flange.y, v_flange.z, w.x, w.y, w.z);
        let svd = puma560::jacobian(&self.q).svd(true, true);
        let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
            return Command {
                qd: Vector6::zeros(),
                velocity_limited: false,
                damped: true,
            };
        };
        let sigma_min = svd.singular_values.min();
        // Maciejewski-Klein damping: zero above the threshold, growing to `damping` at 0.
        let lambda2 = if sigma_min < self.damping_threshold {
            (1.0 - (sigma_min / self.damping_threshold).powi(2)) * self.damping * self.damping
        } else {
            0.0
        };
        let ux = u.transpose() * x;
        let mut y = Vector6::zeros();
        for i in 0..6 {
            let s = svd.singular_values[i];
            let denominator = s * s + lambda2;
            y[i] = if denominator > 0.0 {
                s / denominator * ux[i]
            } else {
                0.0
            };
        }
        let qd = v_t.transpose() * y;
        let (qd, velocity_limited) = puma560::limit_velocity(&qd);
        Command {
            qd,
            velocity_limited,
            damped: lambda2 > 0.0,
        }
    }

    /// The camera twist (camera frame) that joint velocities `qd` give at the present joint
    /// angles: what a real arm knows from its encoders, through its Jacobian.
    pub fn camera_twist(&self, qd: &Vector6<f64>) -> (Vector3<f64>, Vector3<f64>) {
        self.twist_in(TwistFrame::Camera, qd)
    }

    /// The twist in `frame` that joint velocities `qd` give at the present joint angles.
    pub fn twist_in(&self, frame: TwistFrame, qd: &Vector6<f64>) -> (Vector3<f64>, Vector3<f64>) {
        let flange = puma560::fkine(&self.q);
        let camera = flange * self.hand_eye;
        let x = puma560::jacobian(&self.q) * qd;
        let (v_flange, w) = (
            Vector3::new(x[0], x[1], x[2]),
            Vector3::new(x[3], x[4], x[5]),
        );
        match frame {
            TwistFrame::Base => return (v_flange, w),
            TwistFrame::Tool => {
                return (
                    flange.rotation.inverse() * v_flange,
                    flange.rotation.inverse() * w,
                );
            }
            TwistFrame::Camera => {}
        }
        let arm = camera.translation.vector - flange.translation.vector;
        let v_camera = v_flange + w.cross(&arm);
        (
            camera.rotation.inverse() * v_camera,
            camera.rotation.inverse() * w,
        )
    }

    /// Integrates `qd` for `dt`, stopping any joint at its position limit.
    pub fn integrate(&mut self, qd: &Vector6<f64>, dt: f64) {
        let mut hit = false;
        for i in 0..6 {
            let next = self.q[i] + qd[i] * dt;
            self.q[i] = next.clamp(Q_MIN[i], Q_MAX[i]);
            hit |= self.q[i] != next;
        }
        if hit {
            self.position_limit_hits += 1;
        }
    }
}

/// A pose as the wire gives it: position, then the quaternion `[x, y, z, w]`.
pub fn wire_pose(p: &Isometry3<f64>) -> proto::Pose {
    let q = p.rotation.quaternion();
    proto::Pose {
        position: p.translation.vector.into(),
        orientation: [q.i, q.j, q.k, q.w],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn arm(hand_eye: Isometry3<f64>) -> Arm {
        Arm {
            q: [0.1, 0.8, -3.0, 0.2, 0.7, 0.1],
            hand_eye,
            damping_threshold: 0.04,
            damping: 0.04,
            position_limit_hits: 0,
        }
    }

    /// Integrates a constant camera twist for `t` at 1 kHz.
    fn drive(arm: &mut Arm, linear: Vector3<f64>, angular: Vector3<f64>, t: f64) {
        for _ in 0..(t * 1000.0).round() as usize {
            let c = arm.command(linear, angular);
            arm.integrate(&c.qd, 1e-3);
        }
    }

    #[test]
    fn a_pure_camera_translation_moves_the_camera_by_that_translation() {
        let hand_eye = Isometry3::from_parts(
            Translation3::new(0.02, -0.01, 0.05),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3),
        );
        let mut a = arm(hand_eye);
        let before = a.camera_pose();
        let v = Vector3::new(0.02, -0.01, 0.03);
        drive(&mut a, v, Vector3::zeros(), 0.5);
        let after = a.camera_pose();
        let moved = before.inverse() * after;
        assert!(
            (moved.translation.vector - v * 0.5).norm() < 1e-6,
            "moved {:?}",
            moved.translation.vector
        );
        assert!(
            moved.rotation.angle() < 1e-6,
            "no rotation, got {}",
            moved.rotation.angle()
        );
        // And a rotation about the optical axis turns the camera in place (to the accuracy of
        // 1 kHz Euler integration, a few 1e-6 over 0.1 rad).
        let before = a.camera_pose();
        drive(&mut a, Vector3::zeros(), Vector3::new(0.0, 0.0, 0.2), 0.5);
        let moved = before.inverse() * a.camera_pose();
        assert!(moved.translation.vector.norm() < 1e-5);
        let turned = moved.rotation.scaled_axis();
        assert!(
            (turned - Vector3::new(0.0, 0.0, 0.1)).norm() < 1e-5,
            "turned {turned:?}"
        );
    }

    #[test]
    fn the_measured_camera_twist_is_the_commanded_one_within_the_limits() {
        let hand_eye = Isometry3::from_parts(
            Translation3::new(0.02, -0.01, 0.05),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3),
        );
        let a = arm(hand_eye);
        let (v, w) = (
            Vector3::new(0.01, -0.02, 0.015),
            Vector3::new(0.05, 0.02, -0.1),
        );
        let c = a.command(v, w);
        assert!(!c.velocity_limited && !c.damped);
        let (mv, mw) = a.camera_twist(&c.qd);
        assert!(
            (mv - v).norm() < 1e-9 && (mw - w).norm() < 1e-9,
            "{mv:?} {mw:?}"
        );
        // Past the joint limits the arm moves slower than asked, and the measurement says so.
        let c = a.command(v * 100.0, w * 100.0);
        assert!(c.velocity_limited);
        let (mv, _) = a.camera_twist(&c.qd);
        assert!(mv.norm() < 0.99 * (v * 100.0).norm());
    }

    #[test]
    fn a_tool_or_base_twist_from_the_laws_adjoint_moves_the_arm_as_the_camera_twist() {
        let hand_eye = Isometry3::from_parts(
            Translation3::new(0.02, -0.01, 0.05),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3),
        );
        let a = arm(hand_eye);
        let u = servo_law::CameraTwist {
            linear: Vector3::new(0.01, -0.02, 0.015),
            angular: Vector3::new(0.05, 0.02, -0.1),
        };
        let by_camera = a.command(u.linear, u.angular);
        for frame in TwistFrame::ALL {
            let frames = servo_law::Frames::new(hand_eye, frame, frame);
            let t = frames.from_camera(&u, Some(&a.tool_pose()));
            let c = a.command_in(frame, t.linear, t.angular);
            assert!((c.qd - by_camera.qd).norm() < 1e-9, "{frame:?}");
            let (v, w) = a.twist_in(frame, &c.qd);
            assert!(
                (v - t.linear).norm() < 1e-9 && (w - t.angular).norm() < 1e-9,
                "{frame:?}: measured in its own frame"
            );
        }
    }

    #[test]
    fn joint_velocity_limits_hold_and_the_wrist_singularity_is_damped() {
        let a = arm(Isometry3::identity());
        let c = a.command(Vector3::new(3.0, 0.0, 0.0), Vector3::new(0.0, 4.0, 0.0));
        assert!(c.velocity_limited);
        for i in 0..6 {
            assert!(c.qd[i].abs() <= puma560::QD_MAX[i] * (1.0 + 1e-12));
        }
        let mut wrist = arm(Isometry3::identity());
        wrist.q[4] = 0.0;
        let c = wrist.command(Vector3::new(0.0, 0.01, 0.0), Vector3::new(0.05, 0.0, 0.0));
        assert!(c.damped);
        assert!(c.qd.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn position_limits_stop_the_joint() {
        let mut a = arm(Isometry3::identity());
        a.q[1] = puma560::Q_MAX[1] - 1e-4;
        a.integrate(&Vector6::new(0.0, 1.0, 0.0, 0.0, 0.0, 0.0), 1e-3);
        assert_eq!(a.q[1], puma560::Q_MAX[1]);
        assert_eq!(a.position_limit_hits, 1);
    }
}
