//! The camera axes a robot can move: a SCARA or a pan-tilt unit cannot move all six. The law
//! is solved in the reduced space of the axes it may use, with the columns of `G` for the
//! others dropped (not the full twist computed and then clipped, which would leave the error
//! that the dropped axes were to remove uncorrected by the others).
//!
//! With `G_r` the kept columns, `u_r = -sigma G_r^+ p~` and the dropped components are zero.
//! `G_r^T G_r` and `G_r^T p~` are the kept rows and columns of `G^T G` and `G^T p~`; the
//! normal equations keep their 6x6 shape with each dropped axis decoupled (a unit diagonal,
//! zero right-hand side), so the solve gives exactly zero there and the kept block's
//! solution, and the conditioning is measured on the kept block's eigenvalues.

use crate::error::ConfigError;
use crate::interaction_matrix::NormalEquations;

/// Which of the six twist components, `[v_x, v_y, v_z, w_x, w_y, w_z]` in the camera frame,
/// the law may command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AxisMask(pub [bool; 6]);

impl AxisMask {
    pub const ALL: AxisMask = AxisMask([true; 6]);

    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.0.iter().any(|&a| a) {
            Ok(())
        } else {
            Err(ConfigError::Axes("at least one axis must be free"))
        }
    }

    pub fn is_all(&self) -> bool {
        *self == Self::ALL
    }

    /// Whether axis `j` (0..6) may move.
    #[inline(always)]
    pub fn free(&self, j: usize) -> bool {
        self.0[j]
    }

    /// The normal equations of the reduced problem, in the 6x6 shape: each dropped axis's
    /// row and column zeroed, its diagonal 1 and its right-hand side 0.
    #[inline(always)]
    pub fn reduce(&self, ne: &mut NormalEquations) {
        for j in 0..6 {
            if !self.0[j] {
                for k in 0..6 {
                    ne.gram[(j, k)] = 0.0;
                    ne.gram[(k, j)] = 0.0;
                }
                ne.gram[(j, j)] = 1.0;
                ne.rhs[j] = 0.0;
            }
        }
    }
}

impl Default for AxisMask {
    fn default() -> Self {
        Self::ALL
    }
}
