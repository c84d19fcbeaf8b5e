//! A quadrilateral fitted to an outline: the outline's points in order around it, the four
//! points where a line fits worst (its corners), and the four lines between them, whose
//! intersections are the quad's corners. Outlines that are not four straight sides with
//! proper corners are dropped here, before anything is decoded.

use super::components::EdgePoint;

/// Limits of what passes for a tag's outline.
#[derive(Debug, Clone, Copy)]
pub(super) struct QuadLimits {
    /// Fewest outline points (the perimeter, in boundary steps).
    pub min_points: usize,
    /// Smallest area, square pixels (of the image the outline is in).
    pub min_area: f64,
    /// Largest mean square distance of a side's points from its line, square pixels.
    pub max_line_mse: f64,
    /// The cosine of the sharpest and the flattest corner allowed (10 degrees either way).
    pub max_abs_cos: f64,
}

/// A quad, its corners in order around it (clockwise on the image, whose y axis points
/// down), and whether it is dark inside (a tag's border) or light inside.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Quad {
    pub corners: [[f64; 2]; 4],
}

/// Sums over a run of points that a line's fit needs.
#[derive(Debug, Clone, Copy, Default)]
struct Moments {
    w: f64,
    x: f64,
    y: f64,
    xx: f64,
    xy: f64,
    yy: f64,
}

impl Moments {
    fn add(&mut self, p: &EdgePoint) {
        let (x, y) = (f64::from(p.x), f64::from(p.y));
        self.w += 1.0;
        self.x += x;
        self.y += y;
        self.xx += x * x;
        self.xy += x * y;
        self.yy += y * y;
    }

    fn minus(&self, o: &Moments) -> Moments {
        Moments {
            w: self.w - o.w,
            x: self.x - o.x,
            y: self.y - o.y,
            xx: self.xx - o.xx,
            xy: self.xy - o.xy,
            yy: self.yy - o.yy,
        }
    }

    fn plus(&self, o: &Moments) -> Moments {
        Moments {
            w: self.w + o.w,
            x: self.x + o.x,
            y: self.y + o.y,
            xx: self.xx + o.xx,
            xy: self.xy + o.xy,
            yy: self.yy + o.yy,
        }
    }

    /// The best line through the points: a point on it, its direction, and the mean square
    /// distance of the points from it.
    fn line(&self) -> Option<([f64; 2], [f64; 2], f64)> {
        if self.w < 2.0 {
            return None;
        }
        let (mx, my) = (self.x / self.w, self.y / self.w);
        let cxx = self.xx / self.w - mx * mx;
        let cxy = self.xy / self.w - mx * my;
        let cyy = self.yy / self.w - my * my;
        // Eigenvalues of the 2 x 2 covariance: the smaller is the mean square distance.
        let half_trace = 0.5 * (cxx + cyy);
        let det = cxx * cyy - cxy * cxy;
        let disc = (half_trace * half_trace - det).max(0.0).sqrt();
        let (large, small) = (half_trace + disc, (half_trace - disc).max(0.0));
        // The direction: the eigenvector of the larger eigenvalue.
        let dir = if cxy.abs() > 1e-12 {
            [large - cyy, cxy]
        } else if cxx >= cyy {
            [1.0, 0.0]
        } else {
            [0.0, 1.0]
        };
        let n = (dir[0] * dir[0] + dir[1] * dir[1]).sqrt();
        (n > 0.0).then(|| ([mx, my], [dir[0] / n, dir[1] / n], small))
    }
}

/// Where two lines (point, direction) cross.
fn intersect(a: ([f64; 2], [f64; 2]), b: ([f64; 2], [f64; 2])) -> Option<[f64; 2]> {
    let ((p, d), (q, e)) = (a, b);
    let det = d[0] * e[1] - d[1] * e[0];
    if det.abs() < 1e-9 {
        return None;
    }
    let t = ((q[0] - p[0]) * e[1] - (q[1] - p[1]) * e[0]) / det;
    Some([p[0] + t * d[0], p[1] + t * d[1]])
}

/// The quad `points` outline, if they are one whose inside is dark (a tag's border).
pub(super) fn fit(points: &mut [EdgePoint], limits: &QuadLimits) -> Option<Quad> {
    let n = points.len();
    if n < limits.min_points {
        return None;
    }
    let (mut x0, mut x1, mut y0, mut y1) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
    for p in points.iter() {
        x0 = x0.min(p.x);
        x1 = x1.max(p.x);
        y0 = y0.min(p.y);
        y1 = y1.max(p.y);
    }
    // The bounding box's centre, nudged so that no point sits exactly on it.
    let cx = 0.5 * (x0 + x1) + 0.051_18;
    let cy = 0.5 * (y0 + y1) - 0.028_58;
    // Dark inside: the gradients (black to white) point away from the centre.
    let outward: f32 = points
        .iter()
        .map(|p| (p.x - cx) * p.gx + (p.y - cy) * p.gy)
        .sum();
    if outward <= 0.0 {
        return None;
    }
    // In order around the centre, clockwise on the image.
    points.sort_by(|a, b| {
        let aa = (a.y - cy).atan2(a.x - cx);
        let ab = (b.y - cy).atan2(b.x - cx);
        aa.total_cmp(&ab)
    });
    // Running sums, so that a line through any run of points costs O(1).
    let mut sums = Vec::with_capacity(n + 1);
    sums.push(Moments::default());
    for p in points.iter() {
        let mut m = *sums.last().unwrap_or(&Moments::default());
        m.add(p);
        sums.push(m);
    }
    let total = sums[n];
    // Points i..=j, going round past the end.
    let run = |i: usize, j: usize| -> Moments {
        if i <= j {
            sums[j + 1].minus(&sums[i])
        } else {
            total.minus(&sums[i]).plus(&sums[j + 1])
        }
    };
    // How badly a line fits around each point: high at corners.
    let k = (n / 12).clamp(2, 20);
    let errors: Vec<f64> = (0..n)
        .map(|i| {
            let m = run((i + n - k) % n, (i + k) % n);
            m.line().map_or(f64::MAX, |(_, _, mse)| mse * m.w)
        })
        .collect();
    let mut peaks: Vec<usize> = (0..n)
        .filter(|&i| errors[i] > errors[(i + n - 1) % n] && errors[i] >= errors[(i + 1) % n])
        .collect();
    if peaks.len() < 4 {
        return None;
    }
    peaks.sort_by(|&a, &b| errors[b].total_cmp(&errors[a]));
    peaks.truncate(10);
    peaks.sort_unstable();
    // The four corners whose sides fit best.
    let mut best: Option<(f64, [usize; 4])> = None;
    let m = peaks.len();
    for a in 0..m {
        for b in a + 1..m {
            for c in b + 1..m {
                for d in c + 1..m {
                    let idx = [peaks[a], peaks[b], peaks[c], peaks[d]];
                    let mut err = 0.0;
                    let mut ok = true;
                    for s in 0..4 {
                        let (i, j) = (idx[s], idx[(s + 1) % 4]);
                        let side = run(i, (j + n - 1) % n);
                        match side.line() {
                            Some((_, _, mse)) if mse <= limits.max_line_mse => err += mse * side.w,
                            _ => {
                                ok = false;
                                break;
                            }
                        }
                    }
                    if ok && best.is_none_or(|(e, _)| err < e) {
                        best = Some((err, idx));
                    }
                }
            }
        }
    }
    let (_, idx) = best?;
    let mut lines = [([0.0; 2], [0.0; 2]); 4];
    for s in 0..4 {
        let (i, j) = (idx[s], idx[(s + 1) % 4]);
        // A side without the points nearest its corners, which belong to both sides.
        let len = (j + n - i) % n;
        let trim = (len / 10).min(3);
        let side = run((i + trim) % n, (j + n - 1 - trim) % n);
        let (p, d, _) = side.line()?;
        lines[s] = (p, d);
    }
    let mut corners = [[0.0; 2]; 4];
    for s in 0..4 {
        corners[s] = intersect(lines[(s + 3) % 4], lines[s])?;
    }
    check(&corners, limits).then_some(Quad { corners })
}

/// Convex, large enough, with no corner too sharp or too flat.
fn check(c: &[[f64; 2]; 4], limits: &QuadLimits) -> bool {
    let mut area = 0.0;
    for i in 0..4 {
        let (p, q) = (c[i], c[(i + 1) % 4]);
        area += p[0] * q[1] - q[0] * p[1];
    }
    // Clockwise on an image whose y axis points down is a positive area.
    if 0.5 * area < limits.min_area {
        return false;
    }
    for i in 0..4 {
        let (prev, p, next) = (c[(i + 3) % 4], c[i], c[(i + 1) % 4]);
        let (a, b) = (
            [prev[0] - p[0], prev[1] - p[1]],
            [next[0] - p[0], next[1] - p[1]],
        );
        let cross = a[0] * b[1] - a[1] * b[0];
        let (na, nb) = (a[0].hypot(a[1]), b[0].hypot(b[1]));
        if na < 1e-9 || nb < 1e-9 || cross > 0.0 {
            return false;
        }
        let cos = (a[0] * b[0] + a[1] * b[1]) / (na * nb);
        if cos.abs() > limits.max_abs_cos {
            return false;
        }
    }
    true
}
