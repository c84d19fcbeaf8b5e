//! Reading a quad's bits: the tag's homography from its corners, the light model of its
//! black border and of the white ring around it (each a plane `a x + b y + c` over the tag,
//! so that a light gradient across it does not flip bits), and each bit against the mean of
//! the two models where it lies.

use super::family::{Family, Match};
use super::view::View;
use crate::homography::Homography;

/// Tag coordinates of the black square's corners, in our order: top-left, top-right,
/// bottom-right, bottom-left of the tag as printed (clockwise on the image).
pub(super) const CORNERS: [[f64; 2]; 4] = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]];

/// A least-squares plane of grey levels over tag coordinates.
#[derive(Default)]
struct LightModel {
    // Normal equations of [x y 1] . [a b c] = v.
    ata: [[f64; 3]; 3],
    atb: [f64; 3],
    n: usize,
}

impl LightModel {
    fn add(&mut self, x: f64, y: f64, v: f64) {
        let r = [x, y, 1.0];
        for i in 0..3 {
            for j in 0..3 {
                self.ata[i][j] += r[i] * r[j];
            }
            self.atb[i] += r[i] * v;
        }
        self.n += 1;
    }

    /// `[a, b, c]`, or the plain mean where the samples do not span a plane.
    fn solve(&self) -> Option<[f64; 3]> {
        if self.n == 0 {
            return None;
        }
        let m = nalgebra::Matrix3::from_fn(|i, j| self.ata[i][j]);
        let b = nalgebra::Vector3::from_column_slice(&self.atb);
        match m.lu().solve(&b) {
            Some(s) if s.iter().all(|v| v.is_finite()) => Some([s[0], s[1], s[2]]),
            _ => Some([0.0, 0.0, self.atb[2] / self.n as f64]),
        }
    }
}

/// What was read of a quad.
#[derive(Debug, Clone, Copy)]
pub(super) struct Read {
    pub found: Match,
    /// The mean distance of the bits' grey levels from their threshold, the worse of the
    /// white bits' and the black bits': how clearly the code was read.
    pub margin: f64,
    /// The black border's and the white ring's grey levels at the tag's centre.
    pub dark: f64,
    pub light: f64,
}

/// The tag coordinate (`-1` to `1` across the black square) of module `m`'s centre.
fn module_centre(m: f64, grid: f64) -> f64 {
    2.0 * (m + 0.5) / grid - 1.0
}

/// Reads the code of the quad whose homography from tag coordinates is `h`.
pub(super) fn read(
    view: &View<'_>,
    family: &Family,
    h: &Homography,
    max_hamming: u32,
) -> Option<Read> {
    let grid = f64::from(family.grid);
    let (mut white, mut black) = (LightModel::default(), LightModel::default());
    // Along each side, the black border's modules and the white ring's beside them.
    for k in 0..family.grid {
        let along = module_centre(f64::from(k), grid);
        for (inner, outer) in [(0.0, -1.0), (grid - 1.0, grid)] {
            let (bi, wo) = (module_centre(inner, grid), module_centre(outer, grid));
            for (x, y, is_white) in [
                (along, bi, false),
                (along, wo, true),
                (bi, along, false),
                (wo, along, true),
            ] {
                if let Some(v) = h.apply(x, y).and_then(|p| view.sample(p[0], p[1])) {
                    let model = if is_white { &mut white } else { &mut black };
                    model.add(x, y, v);
                }
            }
        }
    }
    let (w, b) = (white.solve()?, black.solve()?);
    let mut code = 0u64;
    let (mut white_score, mut black_score, mut whites, mut blacks) = (0.0, 0.0, 0, 0);
    for &(bx, by) in &family.bits {
        let (x, y) = (
            module_centre(f64::from(bx), grid),
            module_centre(f64::from(by), grid),
        );
        let p = h.apply(x, y)?;
        let v = view.sample(p[0], p[1])?;
        let threshold = 0.5 * (w[0] * x + w[1] * y + w[2] + b[0] * x + b[1] * y + b[2]);
        code <<= 1;
        if v > threshold {
            code |= 1;
            white_score += v - threshold;
            whites += 1;
        } else {
            black_score += threshold - v;
            blacks += 1;
        }
    }
    let found = family.decode(code, max_hamming)?;
    let margin =
        (white_score / f64::from(whites.max(1))).min(black_score / f64::from(blacks.max(1)));
    Some(Read {
        found,
        margin,
        dark: b[2],
        light: w[2],
    })
}
