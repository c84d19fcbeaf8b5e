//! Plane-to-plane projective maps: the tag's own coordinates to the image and back.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// `(x, y) -> (u, v)`: `[u v 1]^T ~ H [x y 1]^T`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Homography(pub Matrix3<f64>);

impl Homography {
    /// The map that takes each `from[i]` to `to[i]`; `None` when three of either are on a
    /// line (no such map).
    pub fn from_points(from: &[[f64; 2]; 4], to: &[[f64; 2]; 4]) -> Option<Self> {
        let mut a = SMatrix::<f64, 8, 8>::zeros();
        let mut b = SVector::<f64, 8>::zeros();
        for i in 0..4 {
            let ([x, y], [u, v]) = (from[i], to[i]);
            let r = 2 * i;
            a.row_mut(r)
                .copy_from_slice(&[x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y]);
            a.row_mut(r + 1)
                .copy_from_slice(&[0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y]);
            b[r] = u;
            b[r + 1] = v;
        }
        let h = a.lu().solve(&b)?;
        if !h.iter().all(|v| v.is_finite()) {
            return None;
        }
        let m = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0);
        // Three points of either on a line make a map that flattens the plane.
        let scale = m.norm();
        (m.determinant().abs() > 1e-9 * scale * scale * scale).then_some(Self(m))
    }

    /// Where `(x, y)` goes; `None` at (or beyond) the horizon.
    #[inline]
    pub fn apply(&self, x: f64, y: f64) -> Option<[f64; 2]> {
        let p = self.0 * Vector3::new(x, y, 1.0);
        (p.z.abs() > 1e-12).then(|| [p.x / p.z, p.y / p.z])
    }

    pub fn inverse(&self) -> Option<Self> {
        let m = self.0.try_inverse()?;
        let s = m[(2, 2)];
        (s.abs() > 1e-15 && m.iter().all(|v| v.is_finite())).then(|| Self(m / s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn four_points_make_the_map_that_takes_them_and_its_inverse_takes_them_back() {
        let square = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]];
        let quad = [
            [100.0, 120.0],
            [180.5, 110.0],
            [190.0, 200.0],
            [95.0, 190.25],
        ];
        let h = Homography::from_points(&square, &quad).unwrap();
        let inv = h.inverse().unwrap();
        for (s, q) in square.iter().zip(&quad) {
            let p = h.apply(s[0], s[1]).unwrap();
            assert!((p[0] - q[0]).abs() < 1e-9 && (p[1] - q[1]).abs() < 1e-9);
            let back = inv.apply(q[0], q[1]).unwrap();
            assert!((back[0] - s[0]).abs() < 1e-12 && (back[1] - s[1]).abs() < 1e-12);
        }
        let line = [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [0.0, 1.0]];
        assert!(Homography::from_points(&square, &line).is_none());
    }
}
