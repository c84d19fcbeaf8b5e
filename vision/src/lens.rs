//! The lens the detector looks through. Under distortion a tag's straight edges bend, so
//! the corners are refined where they are straight again: in the ideal pinhole image of
//! the same intrinsics ("ideal pixels"), each sample read where the lens put it in the
//! real one. Detections come back in the real image's pixels, as the camera saw them.

use servo_law::{Distortion, Intrinsics};

/// A camera's intrinsics and distortion (OpenCV's radial-tangential model).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lens {
    intrinsics: Intrinsics,
    distortion: Distortion,
}

impl Lens {
    /// `None` for a lens that does not distort: then ideal and real pixels are the same.
    pub fn new(intrinsics: Intrinsics, distortion: Distortion) -> Option<Self> {
        (!distortion.is_none()).then_some(Self {
            intrinsics,
            distortion,
        })
    }

    /// The real pixel where the lens puts ideal pixel `p`.
    #[inline]
    pub fn real_of(&self, p: [f64; 2]) -> [f64; 2] {
        let k = &self.intrinsics;
        let n = [(p[0] - k.cx) / k.fx, (p[1] - k.cy) / k.fy];
        let d = self.distortion.distort(n);
        [k.fx * d[0] + k.cx, k.fy * d[1] + k.cy]
    }

    /// The ideal pixel of real pixel `p`, the search starting from ideal pixel `near`
    /// (a neighbour's); `None` where the lens cannot be undone.
    #[inline]
    pub fn ideal_near(&self, p: [f64; 2], near: [f64; 2]) -> Option<[f64; 2]> {
        let k = &self.intrinsics;
        let n = [(p[0] - k.cx) / k.fx, (p[1] - k.cy) / k.fy];
        let start = [(near[0] - k.cx) / k.fx, (near[1] - k.cy) / k.fy];
        let u = self.distortion.undistort_near(n, start)?;
        Some([k.fx * u[0] + k.cx, k.fy * u[1] + k.cy])
    }

    /// The ideal pixel of real pixel `p`.
    pub fn ideal_of(&self, p: [f64; 2]) -> Option<[f64; 2]> {
        self.ideal_near(p, p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lens() -> Lens {
        let k = Intrinsics::new(800.0, 780.0, 319.5, 239.5).unwrap();
        let d = Distortion {
            k1: -0.28,
            k2: 0.09,
            p1: 1e-3,
            p2: -5e-4,
            k3: 0.01,
        };
        Lens::new(k, d).unwrap()
    }

    #[test]
    fn ideal_and_real_pixels_are_each_others_inverse_across_the_image() {
        let lens = lens();
        for y in (0..480).step_by(37) {
            for x in (0..640).step_by(41) {
                let real = [f64::from(x), f64::from(y)];
                let ideal = lens.ideal_of(real).unwrap();
                let back = lens.real_of(ideal);
                assert!((back[0] - real[0]).hypot(back[1] - real[1]) < 1e-7);
                let near = lens
                    .ideal_near(real, [ideal[0] + 3.0, ideal[1] - 2.0])
                    .unwrap();
                assert!((near[0] - ideal[0]).hypot(near[1] - ideal[1]) < 1e-7);
            }
        }
    }

    #[test]
    fn the_lens_bends_the_corners_of_the_image_and_not_its_centre() {
        let lens = lens();
        let centre = lens.real_of([319.5, 239.5]);
        assert!((centre[0] - 319.5).abs() < 1e-12 && (centre[1] - 239.5).abs() < 1e-12);
        // Barrel distortion (k1 < 0) pulls the ideal image's corner inwards.
        let corner = lens.real_of([0.0, 0.0]);
        assert!(corner[0] > 10.0 && corner[1] > 10.0, "{corner:?}");
        let none = Intrinsics::new(800.0, 780.0, 319.5, 239.5).unwrap();
        assert!(Lens::new(none, Distortion::default()).is_none());
    }
}
