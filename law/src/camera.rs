//! Camera intrinsics and the change from pixels to the paper's image-plane coordinates.
//!
//! The paper works with a single focal length `f`. Pixels with `fx != fy` are made square by
//! scaling the vertical axis by `fx / fy`, so that inside the law `f = fx` and every image
//! quantity (points, errors, `G`) is in pixels of the horizontal axis.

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

#[cfg(test)]
mod tests {
    use super::*;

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
