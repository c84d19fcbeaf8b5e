//! The robust pseudo-inverse step of eq. (5): `G_d^+ e` from the normal equations, with the
//! conditioning of `G_d` measured every step.
//!
//! `G_d = T G` has full column rank in every useful configuration (Assumption 1), so
//! `G_d^+ = (G_d^T G_d)^{-1} G_d^T` and `G_d^+ e = (G^T G)^{-1} G^T e / T`. The eigenvalues of
//! the 6x6 Gram matrix `G^T G` are the squared singular values of `G`, which gives the 2-norm
//! condition number `sqrt(lambda_max / lambda_min)` and the smallest singular value of `G_d`
//! without an SVD of the `2n x 6` matrix.

// The kernels below index rows and columns as the mathematics does.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Matrix6, Vector6};

use crate::control::interaction_matrix::NormalEquations;

/// The conditioning of `G_d` at one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Conditioning {
    /// 2-norm condition number of `G_d` (infinite when rank deficient).
    pub condition_number: f64,
    /// Smallest singular value of `G_d` (0 when rank deficient).
    pub min_singular_value: f64,
}

/// The 15 pairs of a 6x6 matrix in five rounds of three disjoint pairs (a round-robin
/// tournament). Rotations in one round commute, so their angles are computed together, which
/// lets the processor overlap their square roots and divisions.
const ROUNDS: [[(usize, usize); 3]; 5] = [
    [(0, 1), (2, 5), (3, 4)],
    [(0, 2), (1, 3), (4, 5)],
    [(0, 3), (2, 4), (1, 5)],
    [(0, 4), (3, 5), (1, 2)],
    [(0, 5), (1, 4), (2, 3)],
];

/// An off-diagonal entry is treated as zero once `|a_pq| <= RELATIVE_TOLERANCE sqrt(a_pp a_qq)`.
/// The relative test (Demmel and Veselic) keeps small eigenvalues accurate to that relative
/// precision however large the others are, which is what a condition number needs.
const RELATIVE_TOLERANCE: f64 = 1e-10;
const TOLERANCE_SQUARED: f64 = RELATIVE_TOLERANCE * RELATIVE_TOLERANCE;

/// A coupling small against the gap between its two diagonal entries is also left alone:
/// rotating it away would move them by about `a_pq^2 / |a_pp - a_qq|`, which the test
/// `a_pq^2 <= GAP_TOLERANCE |a_pp - a_qq| min(|a_pp - a_qq|, a_pp, a_qq)` keeps below
/// `GAP_TOLERANCE` of the smaller entry (and `|a_pq|` below `1e-6` of the gap, where that
/// estimate holds). Well separated pairs stop one sweep earlier than under the relative
/// test alone; close pairs still go to it.
const GAP_TOLERANCE: f64 = 1e-12;

/// Eigenvalues of a symmetric positive semi-definite 6x6 matrix, ascending, by parallel-order
/// cyclic Jacobi rotations.
///
/// Jacobi is used because it is short, needs no allocation, and with a relative stopping test
/// it finds the small eigenvalues of a badly graded matrix (translation columns of `G` are in
/// px/m, rotation columns in px/rad) to high relative accuracy.
pub fn symmetric_eigenvalues(m: &Matrix6<f64>) -> [f64; 6] {
    let mut a = [[0.0f64; 6]; 6];
    for (j, column) in m.column_iter().enumerate() {
        for (i, value) in column.iter().enumerate() {
            a[i][j] = *value;
        }
    }
    for _sweep in 0..MAX_SWEEPS {
        let mut rotated = false;
        for round in &ROUNDS {
            // Angles first, from the matrix as it is before this round.
            // (cos, sin, tan * a_pq); the identity for a pair left alone.
            let mut rotations = [(1.0f64, 0.0f64, 0.0f64); 3];
            let mut any = false;
            for (r, &(p, q)) in rotations.iter_mut().zip(round) {
                let apq = a[p][q];
                let (app, aqq) = (a[p][p], a[q][q]);
                let (apq2, gap) = (apq * apq, (aqq - app).abs());
                if apq2 <= TOLERANCE_SQUARED * (app * aqq).abs()
                    || apq2 <= GAP_TOLERANCE * gap * gap.min(app.abs().min(aqq.abs()))
                {
                    continue;
                }
                // The smaller of the two angles that zero a_pq: with d = a_qq - a_pp,
                // h = sqrt(d^2 + 4 a_pq^2) and w = |d| + h, tan = 2 a_pq sgn(d) / w,
                // cos = w / sqrt(2 h w), sin = 2 a_pq sgn(d) / sqrt(2 h w). Two square roots
                // and one division in a row, where the textbook form chains five.
                let d = aqq - app;
                let h = (d * d + 4.0 * apq * apq).sqrt();
                let w = d.abs() + h;
                let inv = 1.0 / (2.0 * h * w).sqrt();
                let two_apq = 2.0 * apq * 1.0f64.copysign(d);
                // tan * a_pq, with 1 / w = 2 h inv^2.
                let shift = two_apq * apq * (2.0 * h) * inv * inv;
                *r = (w * inv, two_apq * inv, shift);
                any = true;
            }
            if !any {
                continue;
            }
            rotated = true;
            // The three rotations are disjoint, so the round is one similarity J^T A J: each
            // 2x2 block between two pairs becomes R_a^T X R_b (independent, all 24 products
            // at once), and each pair's own block is diagonalised exactly.
            for (x, y) in [(0, 1), (0, 2), (1, 2)] {
                let ((p, q), (pb, qb)) = (round[x], round[y]);
                let ((ca, sa, _), (cb, sb, _)) = (rotations[x], rotations[y]);
                let (x00, x01, x10, x11) = (a[p][pb], a[p][qb], a[q][pb], a[q][qb]);
                let (y00, y01) = (x00 * cb - x01 * sb, x00 * sb + x01 * cb);
                let (y10, y11) = (x10 * cb - x11 * sb, x10 * sb + x11 * cb);
                let (z00, z01) = (ca * y00 - sa * y10, ca * y01 - sa * y11);
                let (z10, z11) = (sa * y00 + ca * y10, sa * y01 + ca * y11);
                (a[p][pb], a[pb][p]) = (z00, z00);
                (a[p][qb], a[qb][p]) = (z01, z01);
                (a[q][pb], a[pb][q]) = (z10, z10);
                (a[q][qb], a[qb][q]) = (z11, z11);
            }
            for (&(_, s, shift), &(p, q)) in rotations.iter().zip(round) {
                if s != 0.0 {
                    a[p][p] -= shift;
                    a[q][q] += shift;
                    a[p][q] = 0.0;
                    a[q][p] = 0.0;
                }
            }
        }
        if !rotated {
            break;
        }
    }
    let mut eig = [a[0][0], a[1][1], a[2][2], a[3][3], a[4][4], a[5][5]];
    eig.sort_by(f64::total_cmp);
    eig
}

/// Jacobi converges quadratically; a 6x6 matrix needs three or four sweeps. The cap only
/// guards against a matrix of NaNs, which validation keeps out.
const MAX_SWEEPS: usize = 16;

/// The conditioning of `G_d = T G` from the Gram matrix `G^T G`.
pub fn conditioning(gram: &Matrix6<f64>, period: f64) -> Conditioning {
    let eig = symmetric_eigenvalues(gram);
    let (min, max) = (eig[0], eig[5]);
    // Rounding makes the eigenvalues of a rank-deficient Gram matrix tiny, of either sign;
    // anything at the level of rounding of the largest one is treated as zero.
    if max.is_nan() || max <= 0.0 || min <= max * 1e-15 {
        return Conditioning {
            condition_number: f64::INFINITY,
            min_singular_value: 0.0,
        };
    }
    Conditioning {
        condition_number: (max / min).sqrt(),
        min_singular_value: period * min.sqrt(),
    }
}

/// `G_d^+ e = (G^T G)^{-1} G^T e / T`, or `None` when the Gram matrix is not positive definite.
///
/// A plain Cholesky factorisation on fixed 6x6 arrays: the matrix is symmetric positive
/// definite whenever the conditioning check let the step through.
pub fn pseudo_inverse_times(ne: &NormalEquations, period: f64) -> Option<Vector6<f64>> {
    let mut l = [[0.0f64; 6]; 6];
    let mut inv_diag = [0.0f64; 6];
    for j in 0..6 {
        let mut diag = ne.gram[(j, j)];
        for k in 0..j {
            diag -= l[j][k] * l[j][k];
        }
        if diag.is_nan() || diag <= 0.0 {
            return None;
        }
        let ljj = diag.sqrt();
        l[j][j] = ljj;
        let inv = 1.0 / ljj;
        inv_diag[j] = inv;
        for i in (j + 1)..6 {
            let mut v = ne.gram[(i, j)];
            for k in 0..j {
                v -= l[i][k] * l[j][k];
            }
            l[i][j] = v * inv;
        }
    }
    // L y = rhs, then L^T x = y.
    let mut y = [0.0f64; 6];
    for i in 0..6 {
        let mut v = ne.rhs[i];
        for k in 0..i {
            v -= l[i][k] * y[k];
        }
        y[i] = v * inv_diag[i];
    }
    let mut x = [0.0f64; 6];
    for i in (0..6).rev() {
        let mut v = y[i];
        for k in (i + 1)..6 {
            v -= l[k][i] * x[k];
        }
        x[i] = v * inv_diag[i];
    }
    Some(Vector6::from_column_slice(&x) / period)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::interaction_matrix::{
        NormalEquationsBuilder, interaction_matrix, point_rows,
    };
    use nalgebra::DVector;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn eigenvalues_match_nalgebra(entries in proptest::collection::vec(-100.0f64..100.0, 36)) {
            let b = Matrix6::from_iterator(entries);
            let m = b.transpose() * b;
            let ours = symmetric_eigenvalues(&m);
            let mut reference: Vec<f64> = m.symmetric_eigenvalues().iter().copied().collect();
            reference.sort_by(f64::total_cmp);
            let scale = reference[5].abs().max(1.0);
            for i in 0..6 {
                prop_assert!((ours[i] - reference[i]).abs() <= 1e-10 * scale,
                    "eigenvalue {i}: {} vs {}", ours[i], reference[i]);
            }
        }

        #[test]
        fn solution_and_conditioning_match_the_svd(
            pts in proptest::collection::vec((-300.0f64..300.0, -300.0f64..300.0, 0.3f64..5.0, -40.0f64..40.0, -40.0f64..40.0), 4..24),
            period in 0.01f64..0.2,
        ) {
            let f = 700.0;
            let points: Vec<[f64; 2]> = pts.iter().map(|t| [t.0, t.1]).collect();
            let thetas: Vec<f64> = pts.iter().map(|t| t.2).collect();
            let e: Vec<f64> = pts.iter().flat_map(|t| [t.3, t.4]).collect();
            let mut ne = NormalEquationsBuilder::new();
            for (i, p) in points.iter().enumerate() {
                ne.add_point(&point_rows(*p, thetas[i], f), [e[2 * i], e[2 * i + 1]]);
            }
            let ne = ne.finish();
            let gd = interaction_matrix(&points, &thetas, f) * period;
            let svd = gd.clone().svd(true, true);
            let sv = &svd.singular_values;
            let (smax, smin) = (sv.max(), sv.min());
            prop_assume!(smax / smin < 1e6);
            let c = conditioning(&ne.gram, period);
            prop_assert!((c.condition_number - smax / smin).abs() <= 1e-9 * smax / smin);
            prop_assert!((c.min_singular_value - smin).abs() <= 1e-9 * smin);
            let reference = svd.pseudo_inverse(1e-300).unwrap() * DVector::from_vec(e);
            let ours = pseudo_inverse_times(&ne, period).unwrap();
            for i in 0..6 {
                prop_assert!((ours[i] - reference[i]).abs() <= 1e-6 * (1.0 + reference.amax()));
            }
        }
    }

    #[test]
    fn rank_deficiency_is_an_infinite_condition_number() {
        // Four copies of one point: rank 2.
        let mut ne = NormalEquationsBuilder::new();
        for _ in 0..4 {
            ne.add_point(&point_rows([10.0, 20.0], 2.0, 800.0), [1.0, 1.0]);
        }
        let c = conditioning(&ne.finish().gram, 0.08);
        assert!(pseudo_inverse_times(&ne.finish(), 0.08).is_none());
        assert_eq!(c.condition_number, f64::INFINITY);
        assert_eq!(c.min_singular_value, 0.0);
    }
}
