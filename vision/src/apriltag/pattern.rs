//! The whole tag fitted at once: the homography, the blur and the two grey levels that
//! best explain every pixel near an edge of the decoded tag's modules (its black border,
//! its bits, the white ring around it), by Gauss-Newton on the grey levels themselves.
//!
//! The model of a pixel centred at `u`: `a + b R(m)`, where `m` is `u` in module
//! coordinates of the tag (through the inverse homography), and `R` the tag's reflectance
//! (0 black, 1 white) blurred by a Gaussian of `sigma` pixels: the pixel's own area and the
//! lens. Near a module's sides the blur is taken across each side on its own (the modules
//! are many times wider than the blur). A tag's four outer edges carry a few dozen pixels'
//! worth of position; its inner edges carry many more, which is why this pass lands closer
//! than edge fitting alone (docs/vision.md has the figures).

use nalgebra::{SMatrix, SVector};

use super::decode::CORNERS;
use super::family::Family;
use super::view::View;
use crate::homography::Homography;
use crate::image::GrayImage;

/// 8 homography entries, the two grey levels, the blur.
const P: usize = 11;
type Normal = SMatrix<f64, P, P>;
type Vector = SVector<f64, P>;

const ITERATIONS: usize = 4;
/// Pixels a tag may be across before only every other row and column is used (the
/// precision is then far below what is needed, and the time halves per step).
const DENSE_UP_TO: f64 = 60.0;

/// Beyond this many blur widths from an edge, the edge's weight is nil.
const REACH: f64 = 6.0;
/// Pixels farther than this many blur widths from every edge are left out: what they say
/// of an edge's place is below the noise.
const BAND: f64 = 3.0;

/// The standard normal density at `x >= 0`, and its upper tail `Q(x) = 1 - Phi(x)`, from
/// one exponential (Zelen and Severo's approximation, 26.2.17 of Abramowitz and Stegun:
/// within 7.5e-8, ample for a blur model).
#[inline]
fn density_and_tail(x: f64) -> (f64, f64) {
    if x > REACH {
        return (0.0, 0.0);
    }
    let density = 0.398_942_280_401_432_7 * (-0.5 * x * x).exp();
    let t = 1.0 / (1.0 + 0.231_641_9 * x);
    let poly = t
        * (0.319_381_530
            + t * (-0.356_563_782
                + t * (1.781_477_937 + t * (-1.821_255_978 + t * 1.330_274_429))));
    (density, density * poly)
}

/// Weights of the module below, this one and the one above along one axis, at a fraction
/// `f` of the way across this module, for a blur of `s` modules; their derivatives in `f`;
/// and their derivatives in `s` times `s`, which a blur given in pixels (`s` in proportion
/// to it) takes as they are.
#[inline]
fn weights(f: f64, s: f64) -> ([f64; 3], [f64; 3], [f64; 3]) {
    let (a, b) = (f / s, (1.0 - f) / s);
    let (pa, low) = density_and_tail(a);
    let (pb, high) = density_and_tail(b);
    let dlow = -pa / s;
    let dhigh = pb / s;
    let slow = pa * a;
    let shigh = pb * b;
    (
        [low, 1.0 - low - high, high],
        [dlow, -dlow - dhigh, dhigh],
        [slow, -slow - shigh, shigh],
    )
}

/// What one pass over the pixels gives.
struct Pass {
    normal: Normal,
    rhs: Vector,
    sse: f64,
    pixels: usize,
}

/// The fit's unknowns: `g` maps normalised pixels to tag coordinates.
#[derive(Clone, Copy)]
struct Params {
    g: [f64; 8],
    dark: f64,
    contrast: f64,
    sigma: f64,
}

struct Problem<'a> {
    image: &'a GrayImage,
    /// Module reflectance, columns and rows -1 to 8.
    reflectance: [[f64; 10]; 10],
    centre: [f64; 2],
    scale: f64,
    /// The pixels looked at: a box around the tag, every `stride` pixels.
    box_: [usize; 4],
    stride: usize,
    /// Through a distorting lens, each of those pixels' ideal place, row by row.
    ideal: Option<Vec<[f64; 2]>>,
}

impl Problem<'_> {
    #[inline]
    fn r(&self, i: i64, j: i64) -> f64 {
        if !(-1..=8).contains(&i) || !(-1..=8).contains(&j) {
            return 1.0;
        }
        self.reflectance[(j + 1) as usize][(i + 1) as usize]
    }

    fn pass(&self, p: &Params) -> Pass {
        let mut out = Pass {
            normal: Normal::zeros(),
            rhs: Vector::zeros(),
            sse: 0.0,
            pixels: 0,
        };
        let g = &p.g;
        let [x0, x1, y0, y1] = self.box_;
        let px = self.image.pixels();
        let width = self.image.width();
        let mut row = [0.0; P];
        let mut y = y0;
        let mut k = 0;
        while y <= y1 {
            let mut x = x0;
            while x <= x1 {
                let u = match &self.ideal {
                    None => [x as f64, y as f64],
                    Some(ideal) => ideal[k],
                };
                k += 1;
                let n0 = (u[0] - self.centre[0]) / self.scale;
                let n1 = (u[1] - self.centre[1]) / self.scale;
                let w = g[6] * n0 + g[7] * n1 + 1.0;
                if w.abs() < 1e-9 {
                    x += self.stride;
                    continue;
                }
                let (tx, ty) = (
                    (g[0] * n0 + g[1] * n1 + g[2]) / w,
                    (g[3] * n0 + g[4] * n1 + g[5]) / w,
                );
                let (mx, my) = (4.0 * (tx + 1.0), 4.0 * (ty + 1.0));
                if !(-0.5..=8.5).contains(&mx) || !(-0.5..=8.5).contains(&my) {
                    x += self.stride;
                    continue;
                }
                // The blur in module units along each of the tag's axes, from the local
                // scale of the map.
                let k = 4.0 / (self.scale * w);
                let sx =
                    p.sigma * k * ((g[0] - tx * g[6]).powi(2) + (g[1] - tx * g[7]).powi(2)).sqrt();
                let sy =
                    p.sigma * k * ((g[3] - ty * g[6]).powi(2) + (g[4] - ty * g[7]).powi(2)).sqrt();
                let (i, j) = (mx.floor(), my.floor());
                let (fx, fy) = (mx - i, my - j);
                if fx.min(1.0 - fx) > BAND * sx && fy.min(1.0 - fy) > BAND * sy {
                    // Inside a module: nothing here says where an edge is.
                    x += self.stride;
                    continue;
                }
                let (wx, dwx, swx) = weights(fx, sx);
                let (wy, dwy, swy) = weights(fy, sy);
                let (i, j) = (i as i64, j as i64);
                let (mut r, mut drx, mut dry, mut ds) = (0.0, 0.0, 0.0, 0.0);
                for (b, jb) in (j - 1..=j + 1).enumerate() {
                    for (a, ia) in (i - 1..=i + 1).enumerate() {
                        let v = self.r(ia, jb);
                        if v == 0.0 {
                            continue;
                        }
                        r += wx[a] * wy[b] * v;
                        drx += dwx[a] * wy[b] * v;
                        dry += wx[a] * dwy[b] * v;
                        ds += (swx[a] * wy[b] + wx[a] * swy[b]) * v;
                    }
                }
                let e = f64::from(px[y * width + x]) - (p.dark + p.contrast * r);
                // d(module)/d(g): 4 d(t)/d(g).
                let (cx, cy) = (4.0 * p.contrast * drx / w, 4.0 * p.contrast * dry / w);
                let cw = -(cx * tx + cy * ty);
                row[0] = cx * n0;
                row[1] = cx * n1;
                row[2] = cx;
                row[3] = cy * n0;
                row[4] = cy * n1;
                row[5] = cy;
                row[6] = cw * n0;
                row[7] = cw * n1;
                row[8] = 1.0;
                row[9] = r;
                row[10] = p.contrast * ds / p.sigma;
                for a in 0..P {
                    out.rhs[a] += row[a] * e;
                    for b in a..P {
                        out.normal[(a, b)] += row[a] * row[b];
                    }
                }
                out.sse += e * e;
                out.pixels += 1;
                x += self.stride;
            }
            y += self.stride;
        }
        for a in 0..P {
            for b in 0..a {
                out.normal[(a, b)] = out.normal[(b, a)];
            }
        }
        out
    }
}

/// The corners of tag `id` after the fit (ideal pixels), starting from `corners` (already
/// on the edges), with its black and white grey levels `dark` and `light`; `None` when the
/// fit does not explain the pixels better than the start, or wanders off it.
pub(super) fn fit(
    view: &View<'_>,
    family: &Family,
    id: u32,
    corners: &[[f64; 2]; 4],
    dark: f64,
    light: f64,
) -> Option<[[f64; 2]; 4]> {
    let h = Homography::from_points(&CORNERS, corners)?;
    let centre = [
        corners.iter().map(|c| c[0]).sum::<f64>() / 4.0,
        corners.iter().map(|c| c[1]).sum::<f64>() / 4.0,
    ];
    let scale = corners
        .iter()
        .map(|c| (c[0] - centre[0]).hypot(c[1] - centre[1]))
        .sum::<f64>()
        / 4.0;
    if scale < 4.0 {
        return None;
    }
    // G = H^-1 N^-1, with N the normalisation of pixels.
    let unnormalise =
        nalgebra::Matrix3::new(scale, 0.0, centre[0], 0.0, scale, centre[1], 0.0, 0.0, 1.0);
    let g = h.inverse()?.0 * unnormalise;
    let g = g / g[(2, 2)];
    let mut reflectance = [[0.0; 10]; 10];
    for (j, row) in reflectance.iter_mut().enumerate() {
        for (i, v) in row.iter_mut().enumerate() {
            *v = f64::from(u8::from(family.is_white(id, i as i32 - 1, j as i32 - 1)));
        }
    }
    let image = view.image;
    let box_ = ring_box(view, &h)?;
    let across = 2.0 * scale / std::f64::consts::SQRT_2;
    let stride = if across > DENSE_UP_TO { 2 } else { 1 };
    let problem = Problem {
        image,
        reflectance,
        centre,
        scale,
        ideal: match view.lens {
            None => None,
            Some(_) => Some(ideal_places(view, box_, stride)?),
        },
        box_,
        stride,
    };
    let mut params = Params {
        g: [
            g[(0, 0)],
            g[(0, 1)],
            g[(0, 2)],
            g[(1, 0)],
            g[(1, 1)],
            g[(1, 2)],
            g[(2, 0)],
            g[(2, 1)],
        ],
        dark,
        contrast: (light - dark).max(1.0),
        sigma: 0.6,
    };
    let mut start_sse = None;
    let mut best: Option<(f64, Params)> = None;
    for iteration in 0..=ITERATIONS {
        let pass = problem.pass(&params);
        if pass.pixels < 2 * P {
            return None;
        }
        let sse = pass.sse / pass.pixels as f64;
        start_sse.get_or_insert(sse);
        if best.is_none_or(|(b, _)| sse < b) {
            best = Some((sse, params));
        }
        if iteration == ITERATIONS {
            break;
        }
        let mut normal = pass.normal;
        for a in 0..P {
            normal[(a, a)] *= 1.0 + 1e-3;
        }
        let step = normal.cholesky()?.solve(&pass.rhs);
        for k in 0..8 {
            params.g[k] += step[k];
        }
        // A step that moves the tag by less than a thousandth of a pixel ends the fit.
        if step.rows(0, 8).amax() * scale < 1e-3 && iteration > 0 {
            let last = problem.pass(&params);
            let sse = last.sse / last.pixels.max(1) as f64;
            if best.is_none_or(|(b, _)| sse < b) {
                best = Some((sse, params));
            }
            break;
        }
        params.dark += step[8];
        params.contrast += step[9];
        params.sigma = (params.sigma + step[10]).clamp(0.2, 4.0);
    }
    let (sse, best) = best?;
    if sse >= start_sse? {
        return None;
    }
    let g = nalgebra::Matrix3::new(
        best.g[0], best.g[1], best.g[2], best.g[3], best.g[4], best.g[5], best.g[6], best.g[7], 1.0,
    );
    let to_pixels = Homography(unnormalise * g.try_inverse()?);
    let mut out = [[0.0; 2]; 4];
    for (o, c) in out.iter_mut().zip(&CORNERS) {
        *o = to_pixels.apply(c[0], c[1])?;
    }
    let moved = out
        .iter()
        .zip(corners)
        .map(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1]))
        .fold(0.0, f64::max);
    (moved < 1.5).then_some(out)
}

/// The box of real pixels the white ring's outer edge encloses: `[x0, x1, y0, y1]`. Through
/// a lens the ring's sides bow, so their middles count too, and a pixel more all round.
fn ring_box(view: &View<'_>, h: &Homography) -> Option<[usize; 4]> {
    let ring = 1.25;
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let round = [
        [-ring, -ring],
        [0.0, -ring],
        [ring, -ring],
        [ring, 0.0],
        [ring, ring],
        [0.0, ring],
        [-ring, ring],
        [-ring, 0.0],
    ];
    for [tx, ty] in round {
        let p = view.real_of(h.apply(tx, ty)?);
        x0 = x0.min(p[0]);
        x1 = x1.max(p[0]);
        y0 = y0.min(p[1]);
        y1 = y1.max(p[1]);
    }
    let margin = if view.lens.is_some() { 1.0 } else { 0.0 };
    let (w, hgt) = (view.image.width() as f64, view.image.height() as f64);
    let clip = |v: f64, max: f64| v.clamp(0.0, max - 1.0) as usize;
    Some([
        clip((x0 - margin).floor(), w),
        clip((x1 + margin).ceil(), w),
        clip((y0 - margin).floor(), hgt),
        clip((y1 + margin).ceil(), hgt),
    ])
}

/// The ideal place of every `stride`-th pixel of `box_`, row by row, in the order
/// [`Problem::pass`] visits them; each search starts from its neighbour's answer.
fn ideal_places(view: &View<'_>, box_: [usize; 4], stride: usize) -> Option<Vec<[f64; 2]>> {
    let [x0, x1, y0, y1] = box_;
    let mut out = Vec::with_capacity(((x1 - x0) / stride + 1) * ((y1 - y0) / stride + 1));
    let lens = view.lens?;
    let mut row_start = lens.ideal_of([x0 as f64, y0 as f64])?;
    for y in (y0..=y1).step_by(stride) {
        let p = [x0 as f64, y as f64];
        row_start = lens.ideal_near(p, row_start)?;
        let mut near = row_start;
        for x in (x0..=x1).step_by(stride) {
            near = lens.ideal_near([x as f64, y as f64], near)?;
            out.push(near);
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_blur_weights_sum_to_one_and_their_derivatives_match_differences() {
        for (f, s) in [(0.02, 0.1), (0.5, 0.1), (0.97, 0.05), (0.3, 0.4)] {
            let (w, df, ds) = weights(f, s);
            assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            let h = 1e-6;
            let (wf, _, _) = weights(f + h, s);
            let (ws, _, _) = weights(f, s + h);
            for k in 0..3 {
                assert!(
                    ((wf[k] - w[k]) / h - df[k]).abs() < 1e-4,
                    "d/df {k} at {f} {s}"
                );
                assert!(
                    ((ws[k] - w[k]) / h * s - ds[k]).abs() < 1e-4,
                    "s d/ds {k} at {f} {s}"
                );
            }
        }
        let (_, q0) = density_and_tail(0.0);
        let (d1, q1) = density_and_tail(1.0);
        assert!((q0 - 0.5).abs() < 1e-7 && (q1 - 0.158_655_254).abs() < 1e-7);
        assert!((d1 - 0.241_970_725).abs() < 1e-9);
    }
}
