//! The latest camera frame of each watched session, downscaled, for the dashboard
//! (`GET /v1/sessions/{id}/frame`). The frame threads keep one only while someone watches
//! the session, at most [`EVERY`] apart, at most [`WIDTH`] pixels wide; it is encoded (PNG)
//! only when asked for. A session's view goes with the session.

use std::sync::Arc;
use std::time::{Duration, Instant};

use dashmap::DashMap;
use servo_vision::GrayImage;

/// The least time between two kept frames of a session: a few frames a second at most.
pub const EVERY: Duration = Duration::from_millis(250);
/// The widest a kept frame is, px.
pub const WIDTH: usize = 320;

/// One kept frame.
#[derive(Debug)]
pub struct View {
    /// The `seq` of the frame it was.
    pub seq: u64,
    /// The frame's own size, px.
    pub frame_width: usize,
    pub frame_height: usize,
    /// The kept image, each pixel the mean of a square of the frame's.
    pub image: GrayImage,
    at: Instant,
}

#[derive(Debug, Default)]
pub struct FrameViews {
    views: DashMap<String, Arc<View>>,
}

impl FrameViews {
    /// Whether a frame taken `now` is due to be kept for session `id`.
    pub fn due(&self, id: &str, now: Instant) -> bool {
        self.views
            .get(id)
            .is_none_or(|v| now.duration_since(v.at) >= EVERY)
    }

    /// Keeps `frame` (of `seq`) as session `id`'s view.
    pub fn keep(&self, id: &str, seq: u64, frame: &GrayImage, now: Instant) {
        let view = View {
            seq,
            frame_width: frame.width(),
            frame_height: frame.height(),
            image: downscale(frame),
            at: now,
        };
        self.views.insert(id.to_string(), Arc::new(view));
    }

    pub fn get(&self, id: &str) -> Option<Arc<View>> {
        self.views.get(id).map(|v| v.value().clone())
    }

    pub fn forget(&self, id: &str) {
        self.views.remove(id);
    }
}

/// `frame` shrunk by the least whole factor that makes it at most [`WIDTH`] wide.
fn downscale(frame: &GrayImage) -> GrayImage {
    let factor = frame.width().div_ceil(WIDTH).max(1);
    let (w, h) = (frame.width() / factor, frame.height() / factor);
    let (w, h) = (w.max(1), h.max(1));
    let src = frame.pixels();
    let mut out = vec![0u8; w * h];
    let area = (factor * factor) as u32;
    for (y, row) in out.chunks_mut(w).enumerate() {
        for (x, px) in row.iter_mut().enumerate() {
            let mut sum = 0u32;
            for dy in 0..factor {
                let from = (y * factor + dy).min(frame.height() - 1) * frame.width();
                for dx in 0..factor {
                    sum += u32::from(src[from + (x * factor + dx).min(frame.width() - 1)]);
                }
            }
            *px = ((sum + area / 2) / area) as u8;
        }
    }
    GrayImage::from_pixels(w, h, out).unwrap_or_else(|_| GrayImage::filled(1, 1, 0))
}

/// `image` as a PNG file.
pub fn png(image: &GrayImage) -> Result<Vec<u8>, png::EncodingError> {
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, image.width() as u32, image.height() as u32);
    encoder.set_color(png::ColorType::Grayscale);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Fast);
    let mut writer = encoder.write_header()?;
    writer.write_image_data(image.pixels())?;
    writer.finish()?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_is_kept_smaller_by_a_whole_factor_each_pixel_a_mean() {
        // 640 x 480, a left half of 0 and a right half of 200: 320 x 240, the same halves.
        let mut pixels = vec![0u8; 640 * 480];
        for row in pixels.chunks_mut(640) {
            row[320..].fill(200);
        }
        let frame = GrayImage::from_pixels(640, 480, pixels).unwrap();
        let small = downscale(&frame);
        assert_eq!((small.width(), small.height()), (320, 240));
        assert_eq!(small.pixels()[159], 0);
        assert_eq!(small.pixels()[160], 200);
        // A frame already narrow enough is kept as it is.
        let narrow = GrayImage::filled(200, 100, 9);
        assert_eq!(downscale(&narrow).pixels(), narrow.pixels());
        // 1280 wide: by 4.
        assert_eq!(downscale(&GrayImage::filled(1280, 720, 1)).width(), 320);
    }

    #[test]
    fn a_session_keeps_at_most_one_frame_a_quarter_second() {
        let views = FrameViews::default();
        let t0 = Instant::now();
        assert!(views.due("a", t0));
        views.keep("a", 1, &GrayImage::filled(8, 8, 1), t0);
        assert!(!views.due("a", t0 + EVERY / 2));
        assert!(views.due("a", t0 + EVERY));
        assert!(views.due("b", t0));
        let png = png(&views.get("a").unwrap().image).unwrap();
        assert!(png.starts_with(b"\x89PNG"));
        views.forget("a");
        assert!(views.get("a").is_none());
    }
}
