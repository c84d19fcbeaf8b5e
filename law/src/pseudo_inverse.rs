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

use crate::axes::AxisMask;
use crate::interaction_matrix::NormalEquations;

/// The conditioning of `G_d` at one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Conditioning {
    /// 2-norm condition number of `G_d` (infinite when rank deficient).
    pub condition_number: f64,
    /// Smallest singular value of `G_d` (0 when rank deficient).
    pub min_singular_value: f64,
}

/// How precisely the eigenvalues are found: each to about `1e-6` of itself, six significant
/// digits of the condition number and of the smallest singular value, which is more than a
/// slowdown threshold or a user reads (docs/performance-log.md has what tighter costs).
///
/// An off-diagonal entry is treated as zero once `|a_pq| <= RELATIVE_TOLERANCE sqrt(a_pp a_qq)`.
/// The relative test (Demmel and Veselic) keeps small eigenvalues accurate to that relative
/// precision however large the others are, which is what a condition number needs.
const RELATIVE_TOLERANCE: f64 = 1e-6;
const TOLERANCE_SQUARED: f64 = RELATIVE_TOLERANCE * RELATIVE_TOLERANCE;

/// A coupling small against the gap between its two diagonal entries is also left alone:
/// rotating it away would move them by about `a_pq^2 / |a_pp - a_qq|`, which the test
/// `a_pq^2 <= GAP_TOLERANCE |a_pp - a_qq| min(|a_pp - a_qq|, a_pp, a_qq)` keeps below
/// `GAP_TOLERANCE` of the smaller entry (and `|a_pq|` below `1e-3` of the gap, where that
/// estimate holds). Well separated pairs stop a sweep earlier than under the relative test
/// alone; close pairs still go to it.
const GAP_TOLERANCE: f64 = 1e-6;

/// Eigenvalues of a symmetric positive semi-definite 6x6 matrix, unordered, by parallel-order
/// cyclic Jacobi rotations.
///
/// Jacobi is used because it is short, needs no allocation, and with a relative stopping test
/// it finds the small eigenvalues of a badly graded matrix (translation columns of `G` are in
/// px/m, rotation columns in px/rad) to high relative accuracy.
///
/// On x86-64 processors with AVX2 the same code is compiled a second time for AVX2 and
/// chosen at run time: the rounds keep 21 entries and their temporaries live, which
/// two-operand SSE2 can only do with many register copies per sweep. No fused multiply-add
/// is enabled, so both are the same operations in the same order and give the same bits (a
/// test checks it).
pub fn symmetric_eigenvalues(m: &Matrix6<f64>) -> [f64; 6] {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the processor has AVX2, checked just above.
        return unsafe { jacobi_avx2(m) };
    }
    jacobi(m)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn jacobi_avx2(m: &Matrix6<f64>) -> [f64; 6] {
    jacobi(m)
}

/// The cyclic Jacobi behind [`symmetric_eigenvalues`], inlined into each compiled version.
#[inline(always)]
fn jacobi(m: &Matrix6<f64>) -> [f64; 6] {
    let mut a = [0.0f64; 21];
    for p in 0..6 {
        for q in p..6 {
            a[packed(p, q)] = m[(p, q)];
        }
    }
    for _sweep in 0..MAX_SWEEPS {
        // The 15 pairs in five rounds of three disjoint pairs (a round-robin tournament),
        // written out so that every index is a constant: the 21 entries then stay in
        // registers instead of going through memory between rounds. The order matters: it
        // takes the couplings that dominate every `G^T G`, translation along y with rotation
        // about x (1, 3) and along x with rotation about y (0, 4), in the first two rounds,
        // and leaves for the last the two that are zero or about it, (0, 1) and (2, 5). It
        // needs the fewest rotating rounds of the orders searched (docs/performance-log.md).
        let rotated = round::<0, 2, 1, 3, 4, 5>(&mut a)
            | round::<0, 4, 1, 2, 3, 5>(&mut a)
            | round::<0, 3, 1, 5, 2, 4>(&mut a)
            | round::<0, 5, 1, 4, 2, 3>(&mut a)
            | round::<0, 1, 2, 5, 3, 4>(&mut a);
        if !rotated {
            break;
        }
    }
    std::array::from_fn(|i| a[packed(i, i)])
}

/// Where entry `(p, q)` of a symmetric 6x6 matrix is kept in its packed upper triangle.
const fn packed(p: usize, q: usize) -> usize {
    let (p, q) = if p <= q { (p, q) } else { (q, p) };
    // Rows 0..p hold 6 + 5 + ... + (7 - p) entries.
    6 * p - p * p.saturating_sub(1) / 2 + (q - p)
}

/// One rotation of a round.
#[derive(Clone, Copy)]
struct Rotation {
    cos: f64,
    sin: f64,
    /// `tan * a_pq`: how far the two diagonal entries move apart.
    shift: f64,
    /// The pair needed it (otherwise this is the identity).
    needed: bool,
}

/// The rotation that zeroes `a_pq`, or the identity when the stopping tests say it is zero.
#[inline(always)]
fn rotation(app: f64, aqq: f64, apq: f64) -> Rotation {
    let (apq2, d) = (apq * apq, aqq - app);
    let gap = d.abs();
    // `f64::min` also sorts out NaNs, at three instructions a call; a NaN here makes
    // `needed` true whichever operand is kept, and the rotation carries it on.
    let smaller = |x: f64, y: f64| if x < y { x } else { y };
    let needed = !(apq2 <= TOLERANCE_SQUARED * (app * aqq).abs()
        || apq2 <= GAP_TOLERANCE * gap * smaller(gap, smaller(app.abs(), aqq.abs())));
    // The smaller of the two angles that zero a_pq: with h = sqrt(d^2 + 4 a_pq^2) and
    // w = |d| + h, tan = 2 a_pq sgn(d) / w, cos = w / sqrt(2 h w), sin = 2 a_pq sgn(d) /
    // sqrt(2 h w). Two square roots and one division in a row, where the textbook form
    // chains five. Computed whether needed or not (a pair left alone may give NaN here,
    // which the select below discards), so that a round branches only on whether anything
    // in it rotates.
    let h = (d * d + 4.0 * apq2).sqrt();
    let w = gap + h;
    let inv = 1.0 / (2.0 * h * w).sqrt();
    let two_apq = 2.0 * apq * 1.0f64.copysign(d);
    // tan * a_pq, with 1 / w = 2 h inv^2.
    let shift = two_apq * apq * (2.0 * h) * inv * inv;
    if needed {
        Rotation {
            cos: w * inv,
            sin: two_apq * inv,
            shift,
            needed,
        }
    } else {
        Rotation {
            cos: 1.0,
            sin: 0.0,
            shift: 0.0,
            needed,
        }
    }
}

/// One round: the rotations of three disjoint pairs, whose angles are computed together (the
/// processor overlaps their square roots and divisions), applied as one similarity `J^T A J`.
/// Returns whether anything rotated.
#[inline(always)]
fn round<
    const P0: usize,
    const Q0: usize,
    const P1: usize,
    const Q1: usize,
    const P2: usize,
    const Q2: usize,
>(
    a: &mut [f64; 21],
) -> bool {
    let r0 = rotation(a[packed(P0, P0)], a[packed(Q0, Q0)], a[packed(P0, Q0)]);
    let r1 = rotation(a[packed(P1, P1)], a[packed(Q1, Q1)], a[packed(P1, Q1)]);
    let r2 = rotation(a[packed(P2, P2)], a[packed(Q2, Q2)], a[packed(P2, Q2)]);
    if !(r0.needed | r1.needed | r2.needed) {
        return false;
    }
    // Each 2x2 block between two pairs becomes R_a^T X R_b (all 24 products independent);
    // the identity leaves a block bit for bit as it was.
    between::<P0, Q0, P1, Q1>(a, &r0, &r1);
    between::<P0, Q0, P2, Q2>(a, &r0, &r2);
    between::<P1, Q1, P2, Q2>(a, &r1, &r2);
    // Each pair's own block is diagonalised exactly.
    within::<P0, Q0>(a, &r0);
    within::<P1, Q1>(a, &r1);
    within::<P2, Q2>(a, &r2);
    true
}

#[inline(always)]
fn between<const P: usize, const Q: usize, const PB: usize, const QB: usize>(
    a: &mut [f64; 21],
    ra: &Rotation,
    rb: &Rotation,
) {
    let (ca, sa, cb, sb) = (ra.cos, ra.sin, rb.cos, rb.sin);
    let (x00, x01) = (a[packed(P, PB)], a[packed(P, QB)]);
    let (x10, x11) = (a[packed(Q, PB)], a[packed(Q, QB)]);
    let (y00, y01) = (x00 * cb - x01 * sb, x00 * sb + x01 * cb);
    let (y10, y11) = (x10 * cb - x11 * sb, x10 * sb + x11 * cb);
    a[packed(P, PB)] = ca * y00 - sa * y10;
    a[packed(P, QB)] = ca * y01 - sa * y11;
    a[packed(Q, PB)] = sa * y00 + ca * y10;
    a[packed(Q, QB)] = sa * y01 + ca * y11;
}

#[inline(always)]
fn within<const P: usize, const Q: usize>(a: &mut [f64; 21], r: &Rotation) {
    if r.needed {
        a[packed(P, P)] -= r.shift;
        a[packed(Q, Q)] += r.shift;
        a[packed(P, Q)] = 0.0;
    }
}

/// Jacobi converges quadratically; a 6x6 matrix needs three or four sweeps. The cap only
/// guards against a matrix of NaNs, which validation keeps out.
const MAX_SWEEPS: usize = 16;

/// The conditioning of `G_d = T G` from the Gram matrix `G^T G`.
pub fn conditioning(gram: &Matrix6<f64>, period: f64) -> Conditioning {
    conditioning_on(gram, period, &AxisMask::ALL)
}

/// The conditioning of `G_d` reduced to the free axes of `axes`, from normal equations
/// reduced by [`AxisMask::reduce`]: a dropped axis is decoupled, so Jacobi never rotates it
/// and its diagonal entry (the eigenvalue at its index) is left out.
pub fn conditioning_on(gram: &Matrix6<f64>, period: f64, axes: &AxisMask) -> Conditioning {
    let eig = symmetric_eigenvalues(gram);
    let (min, max) = eig
        .iter()
        .enumerate()
        .filter(|(j, _)| axes.free(*j))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (_, &v)| {
            (lo.min(v), hi.max(v))
        });
    // Rounding makes the eigenvalues of a rank-deficient Gram matrix tiny, of either sign;
    // anything at the level of rounding of the largest one is treated as zero.
    if eig.iter().any(|v| v.is_nan()) || max <= 0.0 || min <= max * 1e-15 {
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
/// A square-root-free Cholesky factorisation, `G^T G = L D L^T` with `L` unit lower
/// triangular, on packed triangles: each column costs one division where `L L^T` costs a
/// square root and a division in a row. The matrix is symmetric positive definite whenever
/// the conditioning check let the step through, and then this is as stable as `L L^T`.
pub fn pseudo_inverse_times(ne: &NormalEquations, period: f64) -> Option<Vector6<f64>> {
    // L below its unit diagonal and `d_k l_ik`, row by row (`strictly_lower`), so that the
    // inner products are plain dot products. One call per column with the column a
    // constant: every loop then has constant bounds and unrolls, and the 15 + 15 entries
    // stay in registers (two zeroed 6x6 arrays cost a `memset` call and spills every step).
    let mut f = Factors {
        l: [0.0; 15],
        ld: [0.0; 15],
        inv_d: [0.0; 6],
    };
    let g = &ne.gram;
    let positive = f.column::<0>(g)
        && f.column::<1>(g)
        && f.column::<2>(g)
        && f.column::<3>(g)
        && f.column::<4>(g)
        && f.column::<5>(g);
    if !positive {
        return None;
    }
    let Factors { l, inv_d, .. } = f;
    // L y = rhs, then L^T x = D^{-1} y.
    let mut y = [0.0f64; 6];
    for i in 0..6 {
        let mut v = ne.rhs[i];
        for k in 0..i {
            v -= l[strictly_lower(i, k)] * y[k];
        }
        y[i] = v;
    }
    let mut x = [0.0f64; 6];
    for i in (0..6).rev() {
        let mut v = y[i] * inv_d[i];
        for k in (i + 1)..6 {
            v -= l[strictly_lower(k, i)] * x[k];
        }
        x[i] = v;
    }
    Some(Vector6::from_column_slice(&x) / period)
}

/// `G^T G = L D L^T` as it is built, column by column.
struct Factors {
    l: [f64; 15],
    ld: [f64; 15],
    inv_d: [f64; 6],
}

impl Factors {
    /// Column `J` of `L` and `d_J`; false when the matrix is not positive definite.
    #[inline(always)]
    fn column<const J: usize>(&mut self, g: &Matrix6<f64>) -> bool {
        let mut d = g[(J, J)];
        for k in 0..J {
            d -= self.l[strictly_lower(J, k)] * self.ld[strictly_lower(J, k)];
        }
        if d.is_nan() || d <= 0.0 {
            return false;
        }
        let inv = 1.0 / d;
        self.inv_d[J] = inv;
        for i in (J + 1)..6 {
            let mut v = g[(i, J)];
            for k in 0..J {
                v -= self.l[strictly_lower(i, k)] * self.ld[strictly_lower(J, k)];
            }
            self.ld[strictly_lower(i, J)] = v;
            self.l[strictly_lower(i, J)] = v * inv;
        }
        true
    }
}

/// Where entry `(i, k)`, `k < i`, of a 6x6 lower triangle without its diagonal is kept.
#[inline(always)]
const fn strictly_lower(i: usize, k: usize) -> usize {
    i * (i - 1) / 2 + k
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::interaction_matrix::{NormalEquationsBuilder, interaction_matrix, point_rows};
    use nalgebra::DVector;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn eigenvalues_match_nalgebra(entries in proptest::collection::vec(-100.0f64..100.0, 36)) {
            let b = Matrix6::from_iterator(entries);
            let m = b.transpose() * b;
            let mut ours = symmetric_eigenvalues(&m);
            ours.sort_by(f64::total_cmp);
            let mut reference: Vec<f64> = m.symmetric_eigenvalues().iter().copied().collect();
            reference.sort_by(f64::total_cmp);
            // Each eigenvalue to the precision of the stopping tests: at most five couplings
            // left, each moving it by at most 1e-6 of itself; plus the rounding of the
            // reference, which is relative to the largest.
            let scale = reference[5].abs().max(1.0);
            for i in 0..6 {
                prop_assert!((ours[i] - reference[i]).abs() <= 5e-6 * reference[i].abs() + 1e-12 * scale,
                    "eigenvalue {i}: {} vs {}", ours[i], reference[i]);
            }
        }

        /// The AVX2 build of the Jacobi must not change a bit of what a session computes.
        #[cfg(target_arch = "x86_64")]
        #[test]
        fn the_avx2_jacobi_gives_the_portable_bits(
            pts in proptest::collection::vec((-300.0f64..300.0, -300.0f64..300.0, 0.1f64..10.0), 4..40),
        ) {
            if !std::arch::is_x86_feature_detected!("avx2") {
                return Ok(());
            }
            let mut ne = NormalEquationsBuilder::new();
            for &(x, y, theta) in &pts {
                ne.add_point(&point_rows([x, y], theta, 800.0), [0.0, 0.0]);
            }
            let gram = ne.finish().gram;
            // SAFETY: the processor has AVX2, assumed above.
            let fast = unsafe { jacobi_avx2(&gram) };
            let portable = jacobi(&gram);
            prop_assert_eq!(fast.map(f64::to_bits), portable.map(f64::to_bits));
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
            // Eigenvalues to 5e-6 of themselves: singular values to half that, the condition
            // number (a ratio of two) to 5e-6.
            prop_assert!((c.condition_number - smax / smin).abs() <= 5e-6 * smax / smin);
            prop_assert!((c.min_singular_value - smin).abs() <= 2.5e-6 * smin);
            let reference = svd.pseudo_inverse(1e-300).unwrap() * DVector::from_vec(e);
            let ours = pseudo_inverse_times(&ne, period).unwrap();
            for i in 0..6 {
                prop_assert!((ours[i] - reference[i]).abs() <= 1e-6 * (1.0 + reference.amax()));
            }
        }
    }

    #[test]
    fn the_packed_triangle_holds_each_entry_once() {
        let mut seen = [0; 21];
        for p in 0..6 {
            for q in 0..6 {
                assert_eq!(packed(p, q), packed(q, p));
                if p <= q {
                    seen[packed(p, q)] += 1;
                }
            }
        }
        assert_eq!(seen, [1; 21]);
    }

    #[test]
    fn a_nan_makes_the_condition_number_infinite() {
        let mut gram = Matrix6::identity();
        gram[(2, 3)] = f64::NAN;
        gram[(3, 2)] = f64::NAN;
        let c = conditioning(&gram, 0.08);
        assert_eq!(c.condition_number, f64::INFINITY);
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
