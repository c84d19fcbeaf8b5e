//! The camera velocity twist `u = [u_T; u_R]` (camera frame, m/s and rad/s) and the limits
//! applied to it.

use nalgebra::{Matrix3, Vector3, Vector6};

/// A camera velocity twist, expressed in the camera frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CameraTwist {
    /// `u_T`, m/s.
    pub linear: Vector3<f64>,
    /// `u_R`, rad/s.
    pub angular: Vector3<f64>,
}

impl CameraTwist {
    pub const ZERO: CameraTwist = CameraTwist {
        linear: Vector3::new(0.0, 0.0, 0.0),
        angular: Vector3::new(0.0, 0.0, 0.0),
    };

    pub fn from_vector(u: &Vector6<f64>) -> Self {
        Self {
            linear: Vector3::new(u[0], u[1], u[2]),
            angular: Vector3::new(u[3], u[4], u[5]),
        }
    }

    pub fn to_vector(&self) -> Vector6<f64> {
        Vector6::new(
            self.linear.x,
            self.linear.y,
            self.linear.z,
            self.angular.x,
            self.angular.y,
            self.angular.z,
        )
    }

    pub fn scaled(&self, s: f64) -> Self {
        Self {
            linear: self.linear * s,
            angular: self.angular * s,
        }
    }

    /// The rigid motion of a static point's camera coordinates when the camera moves with
    /// this twist, held constant, for `period` seconds: `X(T) = R X(0) - t`.
    ///
    /// From `X' = -v - w x X`: `R = exp(-[w] T)` and `t = T J(-w T) v`, with `J` the left
    /// Jacobian of SO(3), `J(phi) = I + (1 - cos a)/a^2 [phi] + (a - sin a)/a^3 [phi]^2`,
    /// `a = |phi|` (its Taylor series below 1e-4 rad).
    pub fn motion_over(&self, period: f64) -> (Matrix3<f64>, Vector3<f64>) {
        let phi = -self.angular * period;
        let a2 = phi.norm_squared();
        let k = phi.cross_matrix();
        let k2 = k * k;
        let (sinc, one_minus_cos, a_minus_sin) = if a2 < 1e-8 {
            // sin a / a, (1 - cos a) / a^2, (a - sin a) / a^3.
            (1.0 - a2 / 6.0, 0.5 - a2 / 24.0, 1.0 / 6.0 - a2 / 120.0)
        } else {
            let a = a2.sqrt();
            (a.sin() / a, (1.0 - a.cos()) / a2, (a - a.sin()) / (a2 * a))
        };
        let rotation = Matrix3::identity() + k * sinc + k2 * one_minus_cos;
        let jacobian = Matrix3::identity() + k * one_minus_cos + k2 * a_minus_sin;
        (rotation, jacobian * self.linear * period)
    }

    /// The same motion described at `point` (camera coordinates): that point's velocity,
    /// `v + w x point`, with the same angular velocity.
    #[inline(always)]
    pub fn at(&self, point: &Vector3<f64>) -> Self {
        Self {
            linear: self.linear + self.angular.cross(point),
            angular: self.angular,
        }
    }

    pub fn is_zero(&self) -> bool {
        self.linear
            .iter()
            .chain(self.angular.iter())
            .all(|c| *c == 0.0)
    }
}

/// Maximum camera speeds. The twist is scaled as a whole so its direction is kept.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityLimits {
    /// m/s, positive; `f64::INFINITY` for none.
    pub max_linear: f64,
    /// rad/s, positive; `f64::INFINITY` for none.
    pub max_angular: f64,
}

impl VelocityLimits {
    pub const NONE: VelocityLimits = VelocityLimits {
        max_linear: f64::INFINITY,
        max_angular: f64::INFINITY,
    };

    /// The factor in `(0, 1]` that brings `twist` within the limits.
    pub fn scale_for(&self, twist: &CameraTwist) -> f64 {
        let v = twist.linear.norm();
        let w = twist.angular.norm();
        let mut s: f64 = 1.0;
        if v > self.max_linear {
            s = s.min(self.max_linear / v);
        }
        if w > self.max_angular {
            s = s.min(self.max_angular / w);
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_brings_both_parts_within_limits() {
        let limits = VelocityLimits {
            max_linear: 0.1,
            max_angular: 0.2,
        };
        let t = CameraTwist {
            linear: Vector3::new(0.3, 0.0, 0.4),
            angular: Vector3::new(0.0, 0.1, 0.0),
        };
        let s = limits.scale_for(&t);
        assert!((s - 0.2).abs() < 1e-15, "linear norm 0.5 -> 0.1");
        let t = CameraTwist {
            linear: Vector3::new(0.01, 0.0, 0.0),
            angular: Vector3::new(0.0, 0.8, 0.6),
        };
        assert!(
            (limits.scale_for(&t) - 0.2).abs() < 1e-15,
            "angular norm 1 -> 0.2"
        );
        assert_eq!(VelocityLimits::NONE.scale_for(&t), 1.0);
    }
}
