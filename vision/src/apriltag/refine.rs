//! Corners to sub-pixel accuracy, in two passes over the full-resolution image.
//!
//! 1. Edges: along each side, where the grey level rises fastest across it (black border
//!    to white ring) at a few dozen points; a line through them per side; the corners are
//!    where those lines cross. This is what a quad found on a decimated image needs to
//!    land on its real edges (to about 0.1 px).
//! 2. The pattern ([`super::pattern`]): the whole tag, every edge of its decoded modules,
//!    fitted at once.

use super::decode::CORNERS;
use super::view::View;
use crate::homography::Homography;

/// How far across a side the edge is looked for, pixels, each way.
const SEARCH: f64 = 2.5;
const STEP: f64 = 0.25;

/// The corners (ideal pixels) moved onto the image's edges; `None` if a side shows no edge.
pub(super) fn edges(view: &View<'_>, corners: &[[f64; 2]; 4]) -> Option<[[f64; 2]; 4]> {
    let mut lines = [([0.0; 2], [0.0; 2]); 4];
    for s in 0..4 {
        let (a, b) = (corners[s], corners[(s + 1) % 4]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = dx.hypot(dy);
        if len < 4.0 {
            return None;
        }
        let d = [dx / len, dy / len];
        // Clockwise on the image: the outside (the white ring) is to the left of the way
        // round, which with y down is (d.y, -d.x).
        let normal = [d[1], -d[0]];
        let samples = ((len / 2.0) as usize).clamp(8, 64);
        let (mut w, mut sx, mut sy, mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        for k in 0..samples {
            // Away from the corners, where the other side's edge is.
            let t = 1.5 + (len - 3.0) * (k as f64 + 0.5) / samples as f64;
            let p = [a[0] + d[0] * t, a[1] + d[1] * t];
            let (mut mn, mut mg) = (0.0, 0.0);
            let mut n = -SEARCH;
            while n <= SEARCH {
                let at =
                    |o: f64| view.sample(p[0] + normal[0] * (n + o), p[1] + normal[1] * (n + o));
                if let (Some(inside), Some(outside)) = (at(-0.5), at(0.5)) {
                    let g = outside - inside;
                    if g > 0.0 {
                        mn += g * n;
                        mg += g;
                    }
                }
                n += STEP;
            }
            if mg <= 0.0 {
                continue;
            }
            let n = mn / mg;
            let (x, y) = (p[0] + normal[0] * n, p[1] + normal[1] * n);
            w += mg;
            sx += mg * x;
            sy += mg * y;
            sxx += mg * x * x;
            sxy += mg * x * y;
            syy += mg * y * y;
        }
        if w <= 0.0 {
            return None;
        }
        let (mx, my) = (sx / w, sy / w);
        let (cxx, cxy, cyy) = (sxx / w - mx * mx, sxy / w - mx * my, syy / w - my * my);
        // The line's direction: the principal axis of the points.
        let angle = 0.5 * (2.0 * cxy).atan2(cxx - cyy);
        lines[s] = ([mx, my], [angle.cos(), angle.sin()]);
    }
    let mut out = [[0.0; 2]; 4];
    for s in 0..4 {
        let ((p, d), (q, e)) = (lines[(s + 3) % 4], lines[s]);
        let det = d[0] * e[1] - d[1] * e[0];
        if det.abs() < 1e-6 {
            return None;
        }
        let t = ((q[0] - p[0]) * e[1] - (q[1] - p[1]) * e[0]) / det;
        out[s] = [p[0] + t * d[0], p[1] + t * d[1]];
    }
    Some(out)
}

/// The homography from tag coordinates to the image that takes the black square's corners
/// to `corners`.
pub(super) fn homography(corners: &[[f64; 2]; 4]) -> Option<Homography> {
    Homography::from_points(&CORNERS, corners)
}
