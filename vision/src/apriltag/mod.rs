//! AprilTag detection: an image in, each tag seen out, with its id and its four corners to
//! a fraction of a pixel.
//!
//! The pipeline, a module a stage:
//! 1. `threshold`: black, white and unknown by the local light (on the image halved, by
//!    default, which is four times less work and loses no tag of 20 px or more);
//! 2. `components`: connected regions, and the outline between each black region and
//!    each white one it touches;
//! 3. `quads`: four-sided outlines whose inside is dark, with proper corners;
//! 4. `decode`: each quad's bits against the family's codes ([`family`]), in any
//!    rotation, within a few bits;
//! 5. `refine` and `pattern`: the corners on the full image, first to its edges, then
//!    by fitting the whole decoded tag.
//!
//! Stages 4 and 5 look through the camera's lens when it distorts (`view`): where a tag's
//! edges are straight again.
//!
//! Corners come in one order whatever the tag's rotation in the image: its top-left,
//! top-right, bottom-right and bottom-left corner as printed (the outer corners of its black
//! border), which is clockwise on the image. Coordinates follow the pixel-centre convention
//! of [`crate::image`].

mod components;
mod decode;
pub mod family;
mod pattern;
mod quads;
mod refine;
mod tag36h11;
mod threshold;
mod view;

use std::borrow::Cow;

use crate::image::GrayImage;
use crate::lens::Lens;
pub use family::{Family, FamilyKind};
use view::View;

/// How the detector looks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorConfig {
    /// Find tags on the image halved (`2`) or as it is (`1`). Halving is four times less
    /// work for the stages before decoding; the corners are refined on the whole image
    /// either way.
    pub decimate: u8,
    /// Grey levels a 12 x 12 neighbourhood must span for an edge to be looked for in it.
    pub min_contrast: u8,
    /// Most bits a code may differ from its family's and be taken (36h11 codes differ in
    /// 11 or more, so up to 2 is safe from taking one tag for another).
    pub max_hamming: u32,
    /// Fewest grey levels between the bits and their threshold, on average (a code read
    /// this unclearly is not taken).
    pub min_margin: f64,
    /// Refine the corners by fitting the whole decoded tag (`pattern`); edge fitting
    /// alone otherwise.
    pub fit_pattern: bool,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            decimate: 2,
            min_contrast: 5,
            max_hamming: 2,
            min_margin: 15.0,
            fit_pattern: true,
        }
    }
}

/// A tag seen in an image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    pub id: u32,
    /// Top-left, top-right, bottom-right, bottom-left of the tag as printed, pixels.
    pub corners: [[f64; 2]; 4],
    /// Its centre (where its diagonals cross, which perspective keeps), pixels.
    pub centre: [f64; 2],
    /// How clearly its bits were read: the mean distance of their grey levels from their
    /// threshold, the worse of the white and black bits'.
    pub decision_margin: f64,
    /// Bits that differed from its code.
    pub hamming: u32,
}

/// A detector of one family's tags.
#[derive(Debug, Clone)]
pub struct Detector {
    family: Family,
    config: DetectorConfig,
    lens: Option<Lens>,
}

impl Detector {
    pub fn new(kind: FamilyKind, config: DetectorConfig) -> Self {
        Self {
            family: Family::new(kind),
            config,
            lens: None,
        }
    }

    /// The detector looking through `lens`: corners refined where the tag's edges are
    /// straight, reported where the camera saw them.
    pub fn with_lens(mut self, lens: Option<Lens>) -> Self {
        self.lens = lens;
        self
    }

    pub fn family(&self) -> &Family {
        &self.family
    }

    pub fn config(&self) -> &DetectorConfig {
        &self.config
    }

    /// Every tag of the family seen in `image`, at most one per place (where two quads
    /// overlap, the more clearly read), in no particular order.
    pub fn detect(&self, image: &GrayImage) -> Vec<Detection> {
        let cfg = &self.config;
        let halved = cfg.decimate >= 2 && image.width() >= 16 && image.height() >= 16;
        let work: Cow<'_, GrayImage> = if halved {
            Cow::Owned(image.half())
        } else {
            Cow::Borrowed(image)
        };
        let classes = threshold::classify(&work, cfg.min_contrast);
        let limits = quads::QuadLimits {
            min_points: 24,
            min_area: 36.0,
            max_line_mse: 1.0,
            max_abs_cos: 10f64.to_radians().cos(),
        };
        let mut found: Vec<Detection> = Vec::new();
        for mut outline in components::outlines(&classes, limits.min_points) {
            let Some(quad) = quads::fit(&mut outline, &limits) else {
                continue;
            };
            let mut corners = quad.corners;
            if halved {
                // A pixel of the halved image is centred at (2x + 0.5, 2y + 0.5).
                for c in &mut corners {
                    *c = [2.0 * c[0] + 0.5, 2.0 * c[1] + 0.5];
                }
            }
            if let Some(d) = self.decode(image, corners) {
                found.push(d);
            }
        }
        keep_best(found)
    }

    /// The tag in the quad with these corners (clockwise on the image), if it is one.
    fn decode(&self, image: &GrayImage, quad: [[f64; 2]; 4]) -> Option<Detection> {
        let cfg = &self.config;
        let view = View {
            image,
            lens: self.lens.as_ref(),
        };
        let mut ideal = [[0.0; 2]; 4];
        for (i, q) in ideal.iter_mut().zip(&quad) {
            *i = view.ideal_of(*q)?;
        }
        let on_edges = refine::edges(&view, &ideal).unwrap_or(ideal);
        let h = refine::homography(&on_edges)?;
        let read = decode::read(&view, &self.family, &h, cfg.max_hamming)?;
        if read.margin < cfg.min_margin {
            return None;
        }
        // The corner the family's code puts at the tag's top-left, and the rest after it.
        let r = usize::from(read.found.rotation);
        let corners: [[f64; 2]; 4] = std::array::from_fn(|k| on_edges[(k + 4 - r) % 4]);
        let corners = if cfg.fit_pattern {
            pattern::fit(
                &view,
                &self.family,
                read.found.id,
                &corners,
                read.dark,
                read.light,
            )
            .unwrap_or(corners)
        } else {
            corners
        };
        let centre = view.real_of(refine::homography(&corners)?.apply(0.0, 0.0)?);
        Some(Detection {
            id: read.found.id,
            corners: corners.map(|c| view.real_of(c)),
            centre,
            decision_margin: read.margin,
            hamming: read.found.hamming,
        })
    }
}

/// Where quads overlap (a tag found twice, or a false one inside a true one), the one read
/// most clearly: fewest wrong bits, then the larger margin.
fn keep_best(mut found: Vec<Detection>) -> Vec<Detection> {
    found.sort_by(|a, b| {
        a.hamming
            .cmp(&b.hamming)
            .then(b.decision_margin.total_cmp(&a.decision_margin))
    });
    let mut kept: Vec<Detection> = Vec::with_capacity(found.len());
    for d in found {
        let size = side(&d);
        let overlaps = kept.iter().any(|k| {
            let distance = (k.centre[0] - d.centre[0]).hypot(k.centre[1] - d.centre[1]);
            distance < 0.5 * size.min(side(k))
        });
        if !overlaps {
            kept.push(d);
        }
    }
    kept
}

/// A detection's mean side, pixels.
fn side(d: &Detection) -> f64 {
    (0..4)
        .map(|i| {
            let (a, b) = (d.corners[i], d.corners[(i + 1) % 4]);
            (a[0] - b[0]).hypot(a[1] - b[1])
        })
        .sum::<f64>()
        / 4.0
}
