//! The interaction matrix `G(p)` of eq. (1)-(2) and its normal equations.
//!
//! Each point contributes two rows. With `theta = 1/z`:
//!
//! ```text
//! row x: [ -f theta,  0,         p_x theta,  p_x p_y / f,    -(f + p_x^2 / f),  p_y ]
//! row y: [  0,        -f theta,  p_y theta,  f + p_y^2 / f,  -p_x p_y / f,      -p_x ]
//! ```
//!
//! The paper prints the fifth entry of row y as `+p_x p_y / f`; the motion of a projected point
//! gives `-p_x p_y / f` (docs/control-law.md, "Reading the paper"; the finite-difference test
//! below checks it).
//!
//! The control law never forms the `2n x 6` matrix: it accumulates `G^T G` and `G^T e`, which
//! are 6x6 and 6x1 whatever `n` is.

use nalgebra::{DMatrix, Matrix6, Vector6};

use crate::camera::ImagePoint;

/// The two rows of `G_i` (eq. 2) for one point at inverse depth `theta`.
#[inline]
pub fn point_rows(p: ImagePoint, theta: f64, f: f64) -> ([f64; 6], [f64; 6]) {
    let [px, py] = p;
    let inv_f = 1.0 / f;
    let pxy = px * py * inv_f;
    (
        [-f * theta, 0.0, px * theta, pxy, -(f + px * px * inv_f), py],
        [0.0, -f * theta, py * theta, f + py * py * inv_f, -pxy, -px],
    )
}

/// The rotational rows `B_i = [b_x^T; b_y^T]` of eq. (2): how point `i` moves under `u_R`.
#[inline]
pub fn rotational_flow(p: ImagePoint, f: f64, w: [f64; 3]) -> [f64; 2] {
    let [px, py] = p;
    let inv_f = 1.0 / f;
    let pxy = px * py * inv_f;
    [
        pxy * w[0] - (f + px * px * inv_f) * w[1] + py * w[2],
        (f + py * py * inv_f) * w[0] - pxy * w[1] - px * w[2],
    ]
}

/// `G^T G` and `G^T e` accumulated point by point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormalEquations {
    /// `G^T G` (symmetric).
    pub gram: Matrix6<f64>,
    /// `G^T e`.
    pub rhs: Vector6<f64>,
}

/// The accumulator behind [`NormalEquations`]: the upper triangle of `G^T G`, row by row.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NormalEquationsBuilder {
    upper: [f64; 21],
    rhs: [f64; 6],
}

impl NormalEquationsBuilder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds both rows of a point with its error `[e_x, e_y]`.
    ///
    /// Every row pair of eq. (2) has the shape `[a, 0, b, c, d, e]`, `[0, a, g, h, -c, j]`
    /// with `b e + g j = 0` (`a = -f theta`, `b e = p_x p_y theta = -g j`), also when the
    /// rows of the current and the desired points are averaged with one `theta`, as the
    /// MEAN interaction matrix does. The known zeros are skipped and the entries that
    /// repeat another are left to [`NormalEquationsBuilder::finish`]: 26 products for
    /// `G^T G` instead of 72.
    #[inline]
    pub fn add_point(&mut self, rows: &([f64; 6], [f64; 6]), err: [f64; 2]) {
        let ([a, zx, b, c, d, e], [zy, ay, g, h, i, j]) = *rows;
        debug_assert!(zx == 0.0 && zy == 0.0, "rows of eq. (2) have these zeros");
        debug_assert!(a == ay && i == -c, "rows of eq. (2) share these entries");
        let u = &mut self.upper;
        // Row 0: (0,0) .. (0,5); (0,1) is always 0.
        u[0] += a * a;
        u[2] += a * b;
        u[3] += a * c;
        u[4] += a * d;
        u[5] += a * e;
        // Row 1: (1,2) .. (1,5); (1,1) is (0,0) and (1,4) is -(0,3), bit for bit.
        u[7] += a * g;
        u[8] += a * h;
        u[10] += a * j;
        // Row 2: (2,2) .. (2,4); (2,5) is 0.
        u[11] += b * b + g * g;
        u[12] += b * c + g * h;
        u[13] += b * d + g * i;
        // Row 3: (3,3) .. (3,5).
        u[15] += c * c + h * h;
        u[16] += c * d + h * i;
        u[17] += c * e + h * j;
        // Row 4: (4,4), (4,5).
        u[18] += d * d + i * i;
        u[19] += d * e + i * j;
        // Row 5: (5,5).
        u[20] += e * e + j * j;
        let [ex, ey] = err;
        let r = &mut self.rhs;
        r[0] += a * ex;
        r[1] += a * ey;
        r[2] += b * ex + g * ey;
        r[3] += c * ex + h * ey;
        r[4] += d * ex + i * ey;
        r[5] += e * ex + j * ey;
    }

    /// The symmetric matrix and right-hand side.
    pub fn finish(&self) -> NormalEquations {
        let mut upper = self.upper;
        upper[6] = upper[0];
        upper[9] = -upper[3];
        upper[14] = 0.0;
        let mut gram = Matrix6::zeros();
        let mut k = 0;
        for row in 0..6 {
            for col in row..6 {
                gram[(row, col)] = upper[k];
                gram[(col, row)] = upper[k];
                k += 1;
            }
        }
        NormalEquations {
            gram,
            rhs: Vector6::from_column_slice(&self.rhs),
        }
    }
}

/// The full `2n x 6` matrix `G(p)` for the given points and inverse depths. Allocates; for
/// tests, tools and reports, not for the control step.
pub fn interaction_matrix(points: &[ImagePoint], thetas: &[f64], f: f64) -> DMatrix<f64> {
    assert_eq!(points.len(), thetas.len(), "one inverse depth per point");
    let mut g = DMatrix::zeros(2 * points.len(), 6);
    for (i, (p, theta)) in points.iter().zip(thetas).enumerate() {
        let (rx, ry) = point_rows(*p, *theta, f);
        for j in 0..6 {
            g[(2 * i, j)] = rx[j];
            g[(2 * i + 1, j)] = ry[j];
        }
    }
    g
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DVector, Vector3};
    use proptest::prelude::*;

    /// The camera moves with twist `(v, w)` (camera frame) for time `h`; a static point seen
    /// from it moves as `x' = x - h (v + w x x)` to first order. The exact rigid motion (the
    /// exponential) is used so that the finite difference has only truncation error.
    fn move_point(x: Vector3<f64>, v: Vector3<f64>, w: Vector3<f64>, h: f64) -> Vector3<f64> {
        // Relative motion of the point: x_dot = -v - w x x, integrated exactly over h.
        let rot = nalgebra::Rotation3::new(-w * h);
        let angle = (w * h).norm();
        // Translation part of exp of the twist (-v, -w) over h (left Jacobian of SO(3)).
        let jl = if angle < 1e-12 {
            nalgebra::Matrix3::identity()
        } else {
            let k = (-w * h) / angle;
            let kx = k.cross_matrix();
            nalgebra::Matrix3::identity()
                + kx * ((1.0 - angle.cos()) / angle)
                + kx * kx * ((angle - angle.sin()) / angle)
        };
        rot * x + jl * (-v * h)
    }

    fn project(f: f64, x: Vector3<f64>) -> [f64; 2] {
        [f * x.x / x.z, f * x.y / x.z]
    }

    proptest! {
        #[test]
        fn matches_finite_differences_of_the_projection(
            x in -0.4f64..0.4, y in -0.4f64..0.4, z in 0.2f64..3.0, f in 300.0f64..1500.0,
        ) {
            let point = Vector3::new(x, y, z);
            let p = project(f, point);
            let (rx, ry) = point_rows(p, 1.0 / z, f);
            let h = 1e-6;
            for column in 0..6 {
                let mut twist = [0.0; 6];
                twist[column] = 1.0;
                let v = Vector3::new(twist[0], twist[1], twist[2]);
                let w = Vector3::new(twist[3], twist[4], twist[5]);
                let plus = project(f, move_point(point, v, w, h));
                let minus = project(f, move_point(point, v, w, -h));
                let numeric = [(plus[0] - minus[0]) / (2.0 * h), (plus[1] - minus[1]) / (2.0 * h)];
                let scale = 1.0 + numeric[0].abs().max(numeric[1].abs());
                prop_assert!((numeric[0] - rx[column]).abs() < 1e-5 * scale,
                    "row x, column {column}: analytic {} numeric {}", rx[column], numeric[0]);
                prop_assert!((numeric[1] - ry[column]).abs() < 1e-5 * scale,
                    "row y, column {column}: analytic {} numeric {}", ry[column], numeric[1]);
            }
        }

        #[test]
        fn normal_equations_equal_the_dense_products(
            pts in proptest::collection::vec((-300.0f64..300.0, -300.0f64..300.0, 0.1f64..10.0, -50.0f64..50.0, -50.0f64..50.0), 4..40),
        ) {
            let f = 800.0;
            let points: Vec<ImagePoint> = pts.iter().map(|t| [t.0, t.1]).collect();
            let thetas: Vec<f64> = pts.iter().map(|t| t.2).collect();
            let errors: Vec<f64> = pts.iter().flat_map(|t| [t.3, t.4]).collect();
            let mut ne = NormalEquationsBuilder::new();
            for (i, p) in points.iter().enumerate() {
                ne.add_point(&point_rows(*p, thetas[i], f), [errors[2 * i], errors[2 * i + 1]]);
            }
            let ne = ne.finish();
            let g = interaction_matrix(&points, &thetas, f);
            let gram = g.transpose() * &g;
            let rhs = g.transpose() * DVector::from_vec(errors);
            for i in 0..6 {
                prop_assert!((ne.rhs[i] - rhs[i]).abs() <= 1e-9 * (1.0 + rhs[i].abs()));
                for j in 0..6 {
                    prop_assert!((ne.gram[(i, j)] - gram[(i, j)]).abs() <= 1e-9 * (1.0 + gram[(i, j)].abs()));
                }
            }
        }
    }

    #[test]
    fn rotational_flow_is_the_rotational_block() {
        let (p, f, w) = ([37.0, -81.0], 640.0, [0.3, -0.7, 0.2]);
        let (rx, ry) = point_rows(p, 2.5, f);
        let flow = rotational_flow(p, f, w);
        let expect_x: f64 = (0..3).map(|j| rx[3 + j] * w[j]).sum();
        let expect_y: f64 = (0..3).map(|j| ry[3 + j] * w[j]).sum();
        assert!((flow[0] - expect_x).abs() < 1e-9 && (flow[1] - expect_y).abs() < 1e-9);
    }
}
