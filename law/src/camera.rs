//! Camera intrinsics, lens distortion, and the change from pixels to the paper's
//! image-plane coordinates.
//!
//! The paper works with a single focal length `f`. Pixels with `fx != fy` are made square by
//! scaling the vertical axis by `fx / fy`, so that inside the law `f = fx` and every image
//! quantity (points, errors, `G`) is in pixels of the horizontal axis.
//!
//! Pixel coordinates put pixel centres at integers (OpenCV's and ROS `CameraInfo`'s
//! convention): the top-left pixel is centred at `(0, 0)`, and `cx`, `cy` are in the same
//! coordinates. The law works on undistorted pixels (those of an ideal pinhole camera with
//! the same intrinsics); [`Distortion`] turns a lens's pixels into those and back.

use crate::error::ConfigError;

/// A point in the paper's image-plane coordinates `[p_x, p_y]`, pixels, origin at the
/// principal point.
pub type ImagePoint = [f64; 2];

/// A point as the camera reports it: `[u, v]` pixels, origin at the top-left corner.
pub type PixelPoint = [f64; 2];

/// Pinhole intrinsics in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Checks that the focal lengths are positive and every value is finite.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64) -> Result<Self, ConfigError> {
        let intrinsics = Self { fx, fy, cx, cy };
        intrinsics.validate()?;
        Ok(intrinsics)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(self.fx.is_finite() && self.fx > 0.0 && self.fy.is_finite() && self.fy > 0.0) {
            return Err(ConfigError::Intrinsics(
                "fx and fy must be finite and positive",
            ));
        }
        if !(self.cx.is_finite() && self.cy.is_finite()) {
            return Err(ConfigError::Intrinsics("cx and cy must be finite"));
        }
        Ok(())
    }

    /// The paper's focal length `f`, in pixels.
    #[inline]
    pub fn focal(&self) -> f64 {
        self.fx
    }

    /// Pixels to image-plane coordinates: `p_x = u - cx`, `p_y = (v - cy) fx / fy`.
    #[inline]
    pub fn to_image_plane(&self, pixel: PixelPoint) -> ImagePoint {
        [
            pixel[0] - self.cx,
            (pixel[1] - self.cy) * (self.fx / self.fy),
        ]
    }

    /// The inverse of [`Intrinsics::to_image_plane`].
    #[inline]
    pub fn to_pixels(&self, point: ImagePoint) -> PixelPoint {
        [point[0] + self.cx, point[1] * (self.fy / self.fx) + self.cy]
    }

    /// An image-plane displacement expressed in pixels (the vertical axis scaled back).
    #[inline]
    pub fn displacement_to_pixels(&self, d: [f64; 2]) -> [f64; 2] {
        [d[0], d[1] * (self.fy / self.fx)]
    }

    /// Projects a point given in the camera frame (metres, z forward) to pixels.
    /// Returns `None` for a point on or behind the image plane of the camera centre.
    pub fn project(&self, x: [f64; 3]) -> Option<PixelPoint> {
        if x[2] <= 0.0 {
            return None;
        }
        Some([
            self.fx * x[0] / x[2] + self.cx,
            self.fy * x[1] / x[2] + self.cy,
        ])
    }
}

/// Lens distortion: OpenCV's radial-tangential model (ROS's `plumb_bob`), its five
/// coefficients in OpenCV's order. It maps a point's normalised coordinates
/// `(x, y) = ((u - cx) / fx, (v - cy) / fy)` on an ideal pinhole camera to where the lens
/// puts it:
///
/// `x' = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)`, and
/// `y' = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y`, `r^2 = x^2 + y^2`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Distortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
}

impl Distortion {
    pub fn validate(&self) -> Result<(), ConfigError> {
        let c = [self.k1, self.k2, self.p1, self.p2, self.k3];
        if c.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(ConfigError::Intrinsics(
                "the distortion coefficients must be finite",
            ))
        }
    }

    pub fn is_none(&self) -> bool {
        *self == Self::default()
    }

    /// Where the lens puts the normalised point `p`, and the 2 x 2 Jacobian of that map.
    #[inline]
    fn map(&self, [x, y]: [f64; 2]) -> ([f64; 2], [[f64; 2]; 2]) {
        let (r2, xy) = (x * x + y * y, x * y);
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let dradial = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3); // d radial / d r2
        let out = [
            x * radial + 2.0 * self.p1 * xy + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * xy,
        ];
        let jacobian = [
            [
                radial + 2.0 * x * x * dradial + 2.0 * self.p1 * y + 6.0 * self.p2 * x,
                2.0 * x * y * dradial + 2.0 * self.p1 * x + 2.0 * self.p2 * y,
            ],
            [
                2.0 * x * y * dradial + 2.0 * self.p1 * x + 2.0 * self.p2 * y,
                radial + 2.0 * y * y * dradial + 6.0 * self.p1 * y + 2.0 * self.p2 * x,
            ],
        ];
        (out, jacobian)
    }

    /// Where the lens puts the normalised point `p`.
    #[inline]
    pub fn distort(&self, p: [f64; 2]) -> [f64; 2] {
        self.map(p).0
    }

    /// The normalised point the lens put at `d`: Newton's method from `d` itself, to a
    /// millionth of a pixel at any focal length; `None` where it does not converge (far
    /// outside the image, where the model folds back on itself).
    pub fn undistort(&self, d: [f64; 2]) -> Option<[f64; 2]> {
        self.undistort_near(d, d)
    }

    /// [`Self::undistort`], the search starting at `start`: a neighbour's answer makes it
    /// a step or two, where a whole image is undone pixel by pixel.
    pub fn undistort_near(&self, d: [f64; 2], start: [f64; 2]) -> Option<[f64; 2]> {
        if self.is_none() {
            return Some(d);
        }
        let mut p = start;
        for _ in 0..20 {
            let (q, j) = self.map(p);
            let (ex, ey) = (q[0] - d[0], q[1] - d[1]);
            if ex.abs() < 1e-12 && ey.abs() < 1e-12 {
                return Some(p);
            }
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            if det.is_nan() || det.abs() <= 1e-12 {
                return None;
            }
            p = [
                p[0] - (j[1][1] * ex - j[0][1] * ey) / det,
                p[1] - (-j[1][0] * ex + j[0][0] * ey) / det,
            ];
        }
        let (q, _) = self.map(p);
        ((q[0] - d[0]).abs() < 1e-10 && (q[1] - d[1]).abs() < 1e-10).then_some(p)
    }
}

impl Intrinsics {
    /// A pixel of the lens's image as the ideal pinhole camera of the same intrinsics sees
    /// it; `None` where the distortion cannot be undone.
    pub fn undistort_pixel(&self, d: &Distortion, pixel: PixelPoint) -> Option<PixelPoint> {
        let n = [
            (pixel[0] - self.cx) / self.fx,
            (pixel[1] - self.cy) / self.fy,
        ];
        let p = d.undistort(n)?;
        Some([self.fx * p[0] + self.cx, self.fy * p[1] + self.cy])
    }

    /// A point of the camera frame (metres, z forward) where the lens puts it, pixels.
    pub fn project_distorted(&self, d: &Distortion, x: [f64; 3]) -> Option<PixelPoint> {
        if x[2] <= 0.0 {
            return None;
        }
        let p = d.distort([x[0] / x[2], x[1] / x[2]]);
        Some([self.fx * p[0] + self.cx, self.fy * p[1] + self.cy])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A strong wide-angle lens, as a calibration of one gives.
    const WIDE: Distortion = Distortion {
        k1: -0.28,
        k2: 0.09,
        p1: 1.2e-3,
        p2: -8e-4,
        k3: -0.012,
    };

    #[test]
    fn undistorting_inverts_distorting_across_the_image() {
        let k = Intrinsics::new(600.0, 610.0, 319.5, 239.5).unwrap();
        for v in (0..=480).step_by(40) {
            for u in (0..=640).step_by(40) {
                let ideal = [f64::from(u), f64::from(v)];
                let n = [(ideal[0] - k.cx) / k.fx, (ideal[1] - k.cy) / k.fy];
                let d = WIDE.distort(n);
                let seen = [k.fx * d[0] + k.cx, k.fy * d[1] + k.cy];
                let back = k.undistort_pixel(&WIDE, seen).unwrap();
                assert!((back[0] - ideal[0]).abs() < 1e-6 && (back[1] - ideal[1]).abs() < 1e-6);
            }
        }
        let none = Distortion::default();
        assert_eq!(none.undistort([0.3, -0.2]), Some([0.3, -0.2]));
        assert!(
            Distortion {
                k1: f64::NAN,
                ..none
            }
            .validate()
            .is_err()
        );
    }

    #[test]
    fn the_jacobian_of_the_distortion_matches_differences() {
        let h = 1e-7;
        for p in [[0.1, -0.2], [0.4, 0.3], [-0.5, 0.05]] {
            let (q, j) = WIDE.map(p);
            for axis in 0..2 {
                let mut s = p;
                s[axis] += h;
                let (qs, _) = WIDE.map(s);
                for out in 0..2 {
                    let fd = (qs[out] - q[out]) / h;
                    assert!((fd - j[out][axis]).abs() < 1e-5, "{p:?} d{out}/d{axis}");
                }
            }
        }
    }

    #[test]
    fn image_plane_round_trip_and_square_pixels() {
        let k = Intrinsics::new(800.0, 760.0, 320.0, 240.0).unwrap();
        let px = [123.25, 401.5];
        let p = k.to_image_plane(px);
        assert_eq!(p[0], 123.25 - 320.0);
        assert!((p[1] - (401.5 - 240.0) * 800.0 / 760.0).abs() < 1e-12);
        let back = k.to_pixels(p);
        assert!((back[0] - px[0]).abs() < 1e-12 && (back[1] - px[1]).abs() < 1e-12);
        // A 3-D point projects to f*x/z, f*y/z in image-plane coordinates with f = fx.
        let x = [0.1, -0.05, 0.5];
        let p = k.to_image_plane(k.project(x).unwrap());
        assert!((p[0] - 800.0 * 0.2).abs() < 1e-9);
        assert!((p[1] - 800.0 * -0.1).abs() < 1e-9);
    }

    #[test]
    fn rejects_bad_intrinsics_and_points_behind() {
        assert!(Intrinsics::new(0.0, 1.0, 0.0, 0.0).is_err());
        assert!(Intrinsics::new(1.0, -1.0, 0.0, 0.0).is_err());
        assert!(Intrinsics::new(1.0, 1.0, f64::NAN, 0.0).is_err());
        assert!(Intrinsics::new(f64::INFINITY, 1.0, 0.0, 0.0).is_err());
        let k = Intrinsics::new(500.0, 500.0, 0.0, 0.0).unwrap();
        assert!(k.project([0.0, 0.0, -1.0]).is_none());
        assert!(k.project([0.0, 0.0, 0.0]).is_none());
    }
}
