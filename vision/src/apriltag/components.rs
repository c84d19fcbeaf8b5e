//! Connected regions of one class (black: 4-connected; white: 8-connected, as a digital
//! image's two classes must be for their boundaries to be closed curves), and the boundary
//! points between a black region and a white one, grouped by the pair: each group is the
//! outline of one candidate shape (a tag's black border against the white around it).

use std::collections::HashMap;

use super::threshold::{BLACK, UNKNOWN, WHITE};
use crate::image::GrayImage;

/// Union-find over pixel indices, with union by size and path halving.
struct Regions {
    parent: Vec<u32>,
    size: Vec<u32>,
}

impl Regions {
    fn new(n: usize) -> Self {
        Self {
            parent: (0..n as u32).collect(),
            size: vec![1; n],
        }
    }

    #[inline]
    fn find(&mut self, mut i: u32) -> u32 {
        while self.parent[i as usize] != i {
            let p = self.parent[i as usize];
            self.parent[i as usize] = self.parent[p as usize];
            i = p;
        }
        i
    }

    #[inline]
    fn union(&mut self, a: u32, b: u32) {
        let (mut ra, mut rb) = (self.find(a), self.find(b));
        if ra == rb {
            return;
        }
        if self.size[ra as usize] < self.size[rb as usize] {
            std::mem::swap(&mut ra, &mut rb);
        }
        self.parent[rb as usize] = ra;
        self.size[ra as usize] += self.size[rb as usize];
    }
}

/// A point on the boundary between a black pixel and a white one: half-way between their
/// centres, and the direction from the black one to the white one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct EdgePoint {
    pub x: f32,
    pub y: f32,
    pub gx: f32,
    pub gy: f32,
}

/// Regions smaller than this many pixels are noise, not part of a tag.
const MIN_REGION: u32 = 25;

/// The outlines between black and white regions of at least [`MIN_REGION`] pixels each,
/// one per pair of regions, each with at least `min_points` points.
pub(super) fn outlines(classes: &GrayImage, min_points: usize) -> Vec<Vec<EdgePoint>> {
    let (w, h) = (classes.width(), classes.height());
    let c = classes.pixels();
    let mut regions = Regions::new(w * h);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let v = c[i];
            if v == UNKNOWN {
                continue;
            }
            if x > 0 && c[i - 1] == v {
                regions.union(i as u32, (i - 1) as u32);
            }
            if y > 0 {
                if c[i - w] == v {
                    regions.union(i as u32, (i - w) as u32);
                }
                if v == WHITE {
                    if x > 0 && c[i - w - 1] == v {
                        regions.union(i as u32, (i - w - 1) as u32);
                    }
                    if x + 1 < w && c[i - w + 1] == v {
                        regions.union(i as u32, (i - w + 1) as u32);
                    }
                }
            }
        }
    }
    // Each pair's points, in a bin of its own; `index` finds a pair's bin.
    let mut index: HashMap<u64, usize> = HashMap::new();
    let mut bins: Vec<Vec<EdgePoint>> = Vec::new();
    let mut last: Option<(u64, usize)> = None;
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let v0 = c[i];
            if v0 == UNKNOWN {
                continue;
            }
            let r0 = regions.find(i as u32);
            if regions.size[r0 as usize] < MIN_REGION {
                continue;
            }
            for (dx, dy) in [(1i32, 0i32), (0, 1), (1, 1), (-1, 1)] {
                let (nx, ny) = (x as i32 + dx, y as i32 + dy);
                if nx < 0 || nx as usize >= w || ny as usize >= h {
                    continue;
                }
                let j = ny as usize * w + nx as usize;
                let v1 = c[j];
                if v1 == UNKNOWN || v1 == v0 {
                    continue;
                }
                let r1 = regions.find(j as u32);
                if regions.size[r1 as usize] < MIN_REGION {
                    continue;
                }
                let key = if r0 < r1 {
                    (u64::from(r0) << 32) | u64::from(r1)
                } else {
                    (u64::from(r1) << 32) | u64::from(r0)
                };
                // From the black pixel to the white one.
                let s = if v0 == BLACK { 1.0 } else { -1.0 };
                let p = EdgePoint {
                    x: x as f32 + 0.5 * dx as f32,
                    y: y as f32 + 0.5 * dy as f32,
                    gx: s * dx as f32,
                    gy: s * dy as f32,
                };
                // Neighbouring boundary points are mostly of one pair: skip the map then.
                let bin = match last {
                    Some((k, b)) if k == key => b,
                    _ => {
                        let b = *index.entry(key).or_insert_with(|| {
                            bins.push(Vec::new());
                            bins.len() - 1
                        });
                        last = Some((key, b));
                        b
                    }
                };
                bins[bin].push(p);
            }
        }
    }
    bins.retain(|b| b.len() >= min_points);
    bins
}
