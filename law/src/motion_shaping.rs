//! Motion shaping: acceleration and jerk limits on the commanded twist, so that a robot
//! starts, stops and turns smoothly instead of jumping to each new twist of eq. (5).
//!
//! Each computed twist `u*` is reached from the last commanded one `u(k-1)` at a bounded
//! rate: the change `u(k) - u(k-1)` over the twist's period `T_e` (`T` times the hold count)
//! is scaled as a whole, as the velocity limits scale the twist, so that its linear and
//! angular parts stay within `a_max T_e`. With a jerk limit the acceleration
//! `a(k) = (u(k) - u(k-1)) / T_e` itself moves towards the one wanted by at most `j_max T_e`
//! a step, and is held to `sqrt(2 j_max |u* - u(k-1)|)`, the most from which it can fall to
//! zero by the time the twist arrives (the discrete ramp may still overshoot `u*` by about
//! `j_max T_e^2`).
//!
//! The linear parts are measured at one point, the origin of the frame the twists are sent
//! in ([`crate::twist_frame::Frames::limited_point`]), as the velocity limits are.
//!
//! The laws and the observer are given the twist so shaped, which is the one the robot
//! moves with. docs/control-law.md ("Motion shaping") says what this does to Proposition 1.

use nalgebra::Vector3;

use crate::error::ConfigError;
use crate::twist::CameraTwist;

/// A bound on the linear (m/s^2 or m/s^3) and angular (rad/s^2 or rad/s^3) part of a rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateLimit {
    pub linear: f64,
    pub angular: f64,
}

impl RateLimit {
    fn valid(&self) -> bool {
        self.linear.is_finite()
            && self.linear > 0.0
            && self.angular.is_finite()
            && self.angular > 0.0
    }

    /// The factor in `[0, 1]` that brings the rate `(v, w)` within `scale` times the limit.
    #[inline(always)]
    fn factor(&self, v: &Vector3<f64>, w: &Vector3<f64>, scale: f64) -> f64 {
        let mut s: f64 = 1.0;
        let (nv, nw) = (v.norm(), w.norm());
        if nv > self.linear * scale {
            s = s.min(self.linear * scale / nv);
        }
        if nw > self.angular * scale {
            s = s.min(self.angular * scale / nw);
        }
        s
    }
}

/// The limits on how the commanded twist may change.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionShaping {
    /// m/s^2 and rad/s^2.
    pub acceleration: RateLimit,
    /// m/s^3 and rad/s^3; `None` for an acceleration that may jump.
    pub jerk: Option<RateLimit>,
}

/// The last commanded twist and the acceleration that led to it: what the next one is
/// shaped from.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Commanded {
    pub twist: CameraTwist,
    /// `(u(k) - u(k-1)) / T_e`, as a twist of rates (m/s^2, rad/s^2).
    pub acceleration: CameraTwist,
}

impl Commanded {
    /// The robot at rest.
    pub const REST: Commanded = Commanded {
        twist: CameraTwist::ZERO,
        acceleration: CameraTwist::ZERO,
    };
}

impl MotionShaping {
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !self.acceleration.valid() {
            return Err(ConfigError::Limits(
                "limits.acceleration: linear and angular must be finite and positive",
            ));
        }
        if self.jerk.is_some_and(|j| !j.valid()) {
            return Err(ConfigError::Limits(
                "limits.jerk: linear and angular must be finite and positive",
            ));
        }
        Ok(())
    }

    /// The twist to command for the wanted `target`, over a twist period of `period` seconds,
    /// from `last`; `last` becomes it. Linear rates are those of the point `at` (camera
    /// coordinates). Returns the twist, and whether the limits held it back from `target`.
    #[inline]
    pub fn shape(
        &self,
        target: &CameraTwist,
        last: &mut Commanded,
        period: f64,
        at: &Vector3<f64>,
    ) -> (CameraTwist, bool) {
        let dv = target.linear - last.twist.linear;
        let dw = target.angular - last.twist.angular;
        // The change of the limited point's velocity.
        let dv_at = dv + dw.cross(at);
        // The acceleration that would reach the target in one period, within the limits.
        let mut s = self.acceleration.factor(&dv_at, &dw, period);
        let mut t = 1.0;
        let acceleration = if let Some(jerk) = &self.jerk {
            // No faster than it can still fall to zero on arrival: |a| <= sqrt(2 j |du|),
            // that is |du / T| <= sqrt(2 j |du|) scaled by s.
            let brake = |j: f64, du: f64| {
                let a = du / period;
                if a > 0.0 {
                    ((2.0 * j * du).sqrt() / a).min(1.0)
                } else {
                    1.0
                }
            };
            s = s
                .min(brake(jerk.linear, dv_at.norm()))
                .min(brake(jerk.angular, dw.norm()));
            let wanted_v = dv * (s / period);
            let wanted_w = dw * (s / period);
            let jv = wanted_v - last.acceleration.linear;
            let jw = wanted_w - last.acceleration.angular;
            // A convex combination of two accelerations within the limits is within them.
            t = jerk.factor(&(jv + jw.cross(at)), &jw, period);
            CameraTwist {
                linear: last.acceleration.linear + jv * t,
                angular: last.acceleration.angular + jw * t,
            }
        } else {
            CameraTwist {
                linear: dv * (s / period),
                angular: dw * (s / period),
            }
        };
        let limited = s < 1.0 || t < 1.0;
        let twist = if limited {
            CameraTwist {
                linear: last.twist.linear + acceleration.linear * period,
                angular: last.twist.angular + acceleration.angular * period,
            }
        } else {
            *target
        };
        *last = Commanded {
            twist,
            acceleration,
        };
        (twist, limited)
    }
}
