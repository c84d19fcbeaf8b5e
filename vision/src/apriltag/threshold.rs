//! The image in three classes, black, white and unknown, by a threshold that follows the
//! local light: each 4 x 4 tile's darkest and brightest pixels, spread to the 3 x 3 tiles
//! around it, put the threshold at their midpoint. Where the two differ by less than
//! `min_contrast` nothing can be told (uniform regions, which hold no edge): unknown.

use crate::image::GrayImage;

pub(super) const BLACK: u8 = 0;
pub(super) const WHITE: u8 = 255;
pub(super) const UNKNOWN: u8 = 127;

const TILE: usize = 4;

/// The classes of `image`'s pixels, in an image of the same size.
pub(super) fn classify(image: &GrayImage, min_contrast: u8) -> GrayImage {
    let (w, h) = (image.width(), image.height());
    let (tw, th) = (w / TILE, h / TILE);
    let mut out = GrayImage::filled(w, h, UNKNOWN);
    if tw == 0 || th == 0 {
        return out;
    }
    let px = image.pixels();
    let (mut lo, mut hi) = (vec![255u8; tw * th], vec![0u8; tw * th]);
    for ty in 0..th {
        for tx in 0..tw {
            let (mut a, mut b) = (255u8, 0u8);
            for y in ty * TILE..(ty + 1) * TILE {
                for &v in &px[y * w + tx * TILE..y * w + (tx + 1) * TILE] {
                    a = a.min(v);
                    b = b.max(v);
                }
            }
            lo[ty * tw + tx] = a;
            hi[ty * tw + tx] = b;
        }
    }
    // Spread over the neighbouring tiles: an edge near a tile's side is judged by both.
    let (mut lo3, mut hi3) = (lo.clone(), hi.clone());
    for ty in 0..th {
        for tx in 0..tw {
            let (mut a, mut b) = (255u8, 0u8);
            for ny in ty.saturating_sub(1)..(ty + 2).min(th) {
                for nx in tx.saturating_sub(1)..(tx + 2).min(tw) {
                    a = a.min(lo[ny * tw + nx]);
                    b = b.max(hi[ny * tw + nx]);
                }
            }
            lo3[ty * tw + tx] = a;
            hi3[ty * tw + tx] = b;
        }
    }
    let classes = out.pixels_mut();
    for y in 0..h {
        // Pixels past the last whole tile take the last tile's threshold.
        let ty = (y / TILE).min(th - 1);
        for x in 0..w {
            let t = ty * tw + (x / TILE).min(tw - 1);
            let (a, b) = (lo3[t], hi3[t]);
            if b - a < min_contrast {
                continue;
            }
            let mid = u16::from(a) + u16::from(b - a) / 2;
            classes[y * w + x] = if u16::from(px[y * w + x]) > mid {
                WHITE
            } else {
                BLACK
            };
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_edge_splits_into_black_and_white_and_a_flat_area_is_unknown() {
        let mut img = GrayImage::filled(32, 32, 200);
        for y in 0..32 {
            for x in 0..12 {
                img.set(x, y, 40);
            }
        }
        let c = classify(&img, 5);
        assert_eq!(c.get(10, 16), BLACK);
        assert_eq!(c.get(13, 16), WHITE);
        assert_eq!(c.get(30, 16), UNKNOWN, "far from the edge nothing changes");
    }
}
