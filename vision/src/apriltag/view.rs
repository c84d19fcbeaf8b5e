//! The image as the refining stages ([`super::refine`], [`super::decode`],
//! [`super::pattern`]) look at it: in ideal pixels, where a tag's edges are straight and a
//! homography maps it, each read where the lens (if it distorts) put it in the real image.

use crate::image::GrayImage;
use crate::lens::Lens;

#[derive(Clone, Copy)]
pub(super) struct View<'a> {
    pub image: &'a GrayImage,
    pub lens: Option<&'a Lens>,
}

impl View<'_> {
    /// The grey level at ideal pixel `(x, y)`, interpolated; `None` off the image.
    #[inline]
    pub fn sample(&self, x: f64, y: f64) -> Option<f64> {
        match self.lens {
            None => self.image.sample(x, y),
            Some(lens) => {
                let [x, y] = lens.real_of([x, y]);
                self.image.sample(x, y)
            }
        }
    }

    /// The ideal pixel of real pixel `p`.
    pub fn ideal_of(&self, p: [f64; 2]) -> Option<[f64; 2]> {
        self.lens.map_or(Some(p), |l| l.ideal_of(p))
    }

    /// The real pixel of ideal pixel `p`.
    pub fn real_of(&self, p: [f64; 2]) -> [f64; 2] {
        self.lens.map_or(p, |l| l.real_of(p))
    }
}
