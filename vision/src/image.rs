//! Grey images, as the detector reads them: 8 bits a pixel, row by row. Colour frames are
//! turned grey on the way in (ITU-R BT.601 luma, the weights every camera driver uses).
//!
//! Pixel convention: pixel `(x, y)` is the area `[x - 0.5, x + 0.5] x [y - 0.5, y + 0.5]`,
//! so its centre has integer coordinates (OpenCV's and ROS `CameraInfo`'s convention). Every
//! coordinate this crate reports follows it.

use crate::error::ImageError;

/// How raw pixel bytes are laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelFormat {
    /// One byte a pixel, grey.
    Mono8,
    /// Three bytes a pixel: red, green, blue.
    Rgb8,
    /// Three bytes a pixel: blue, green, red.
    Bgr8,
}

impl PixelFormat {
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Mono8 => 1,
            PixelFormat::Rgb8 | PixelFormat::Bgr8 => 3,
        }
    }

    /// The format's name as ROS `sensor_msgs/Image` and our wire spell it.
    pub fn name(self) -> &'static str {
        match self {
            PixelFormat::Mono8 => "mono8",
            PixelFormat::Rgb8 => "rgb8",
            PixelFormat::Bgr8 => "bgr8",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "mono8" => Some(PixelFormat::Mono8),
            "rgb8" => Some(PixelFormat::Rgb8),
            "bgr8" => Some(PixelFormat::Bgr8),
            _ => None,
        }
    }
}

/// A grey image that owns its pixels.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GrayImage {
    width: usize,
    height: usize,
    pixels: Vec<u8>,
}

/// The most pixels an image may have (8192 x 8192): a bound on what a frame can make the
/// service allocate.
pub const MAX_PIXELS: usize = 8192 * 8192;

impl GrayImage {
    /// An image of `width` x `height` pixels, all `value`.
    pub fn filled(width: usize, height: usize, value: u8) -> Self {
        Self {
            width,
            height,
            pixels: vec![value; width * height],
        }
    }

    /// The image whose rows are `pixels`, `width` bytes each.
    pub fn from_pixels(width: usize, height: usize, pixels: Vec<u8>) -> Result<Self, ImageError> {
        check_size(width, height)?;
        if pixels.len() != width * height {
            return Err(ImageError::Size {
                expected: width * height,
                got: pixels.len(),
            });
        }
        Ok(Self {
            width,
            height,
            pixels,
        })
    }

    /// Raw pixels in `format`, rows of `stride` bytes (at least `width` pixels' worth; the
    /// rest of each row is padding), turned grey.
    pub fn from_raw(
        width: usize,
        height: usize,
        format: PixelFormat,
        stride: usize,
        bytes: &[u8],
    ) -> Result<Self, ImageError> {
        check_size(width, height)?;
        let row = width * format.bytes_per_pixel();
        if stride < row {
            return Err(ImageError::Stride { stride, row });
        }
        let expected = if height == 0 {
            0
        } else {
            stride * (height - 1) + row
        };
        // A last row without its padding is accepted, as ROS drivers send it either way.
        if bytes.len() != expected && bytes.len() != stride * height {
            return Err(ImageError::Size {
                expected: stride * height,
                got: bytes.len(),
            });
        }
        let mut pixels = Vec::with_capacity(width * height);
        for y in 0..height {
            let line = &bytes[y * stride..y * stride + row];
            match format {
                PixelFormat::Mono8 => pixels.extend_from_slice(line),
                PixelFormat::Rgb8 => {
                    pixels.extend(line.chunks_exact(3).map(|p| luma(p[0], p[1], p[2])))
                }
                PixelFormat::Bgr8 => {
                    pixels.extend(line.chunks_exact(3).map(|p| luma(p[2], p[1], p[0])))
                }
            }
        }
        Ok(Self {
            width,
            height,
            pixels,
        })
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    /// The pixels, row by row.
    pub fn pixels(&self) -> &[u8] {
        &self.pixels
    }

    pub fn pixels_mut(&mut self) -> &mut [u8] {
        &mut self.pixels
    }

    #[inline]
    pub fn get(&self, x: usize, y: usize) -> u8 {
        self.pixels[y * self.width + x]
    }

    #[inline]
    pub fn set(&mut self, x: usize, y: usize, value: u8) {
        self.pixels[y * self.width + x] = value;
    }

    /// The grey level at `(x, y)` (pixel centres at integers), interpolated bilinearly;
    /// `None` outside the image.
    #[inline]
    pub fn sample(&self, x: f64, y: f64) -> Option<f64> {
        if !(x >= 0.0 && y >= 0.0) {
            return None;
        }
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        if x0 + 1 >= self.width || y0 + 1 >= self.height {
            return None;
        }
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let i = y0 * self.width + x0;
        let p = &self.pixels;
        let top = f64::from(p[i]) * (1.0 - fx) + f64::from(p[i + 1]) * fx;
        let bottom =
            f64::from(p[i + self.width]) * (1.0 - fx) + f64::from(p[i + self.width + 1]) * fx;
        Some(top * (1.0 - fy) + bottom * fy)
    }

    /// Every other pixel of every other row, each the mean of its 2 x 2 block: half the size.
    /// A pixel `(x, y)` of the result is centred at `(2x + 0.5, 2y + 0.5)` of this one.
    pub fn half(&self) -> GrayImage {
        let (w, h) = (self.width / 2, self.height / 2);
        let mut pixels = Vec::with_capacity(w * h);
        for y in 0..h {
            let (a, b) = (
                &self.pixels[2 * y * self.width..],
                &self.pixels[(2 * y + 1) * self.width..],
            );
            for x in 0..w {
                let s = u16::from(a[2 * x])
                    + u16::from(a[2 * x + 1])
                    + u16::from(b[2 * x])
                    + u16::from(b[2 * x + 1]);
                pixels.push(((s + 2) / 4) as u8);
            }
        }
        GrayImage {
            width: w,
            height: h,
            pixels,
        }
    }
}

fn check_size(width: usize, height: usize) -> Result<(), ImageError> {
    if width == 0 || height == 0 || width.saturating_mul(height) > MAX_PIXELS {
        return Err(ImageError::Dimensions {
            width,
            height,
            max: MAX_PIXELS,
        });
    }
    Ok(())
}

/// BT.601 luma, in integers: `(77 R + 150 G + 29 B) / 256`, rounded.
#[inline]
fn luma(r: u8, g: u8, b: u8) -> u8 {
    ((77 * u32::from(r) + 150 * u32::from(g) + 29 * u32::from(b) + 128) >> 8) as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_pixels_of_each_format_turn_grey_and_bad_sizes_are_refused() {
        let rgb = [255, 0, 0, 0, 255, 0, 0, 0, 255, 10, 10, 10];
        let g = GrayImage::from_raw(2, 2, PixelFormat::Rgb8, 6, &rgb).unwrap();
        assert_eq!(g.pixels(), &[77, 149, 29, 10]);
        let bgr = [0, 0, 255, 0, 255, 0, 255, 0, 0, 10, 10, 10];
        let g2 = GrayImage::from_raw(2, 2, PixelFormat::Bgr8, 6, &bgr).unwrap();
        assert_eq!(g2, g);
        // A padded stride, and its last row with or without the padding.
        let padded = [1, 2, 0, 0, 3, 4, 0, 0];
        let m = GrayImage::from_raw(2, 2, PixelFormat::Mono8, 4, &padded).unwrap();
        assert_eq!(m.pixels(), &[1, 2, 3, 4]);
        assert_eq!(
            GrayImage::from_raw(2, 2, PixelFormat::Mono8, 4, &padded[..6]).unwrap(),
            m
        );
        assert!(matches!(
            GrayImage::from_raw(2, 2, PixelFormat::Mono8, 4, &padded[..5]),
            Err(ImageError::Size { .. })
        ));
        assert!(matches!(
            GrayImage::from_raw(2, 2, PixelFormat::Rgb8, 4, &padded),
            Err(ImageError::Stride { .. })
        ));
        assert!(matches!(
            GrayImage::from_raw(0, 2, PixelFormat::Mono8, 0, &[]),
            Err(ImageError::Dimensions { .. })
        ));
        assert!(matches!(
            GrayImage::from_raw(1 << 20, 1 << 20, PixelFormat::Mono8, 1 << 20, &[]),
            Err(ImageError::Dimensions { .. })
        ));
    }

    #[test]
    fn bilinear_samples_follow_the_pixel_centre_convention() {
        let g = GrayImage::from_pixels(2, 2, vec![0, 100, 100, 200]).unwrap();
        assert_eq!(g.sample(0.0, 0.0), Some(0.0));
        assert_eq!(g.sample(0.5, 0.0), Some(50.0));
        assert_eq!(g.sample(0.5, 0.5), Some(100.0));
        assert_eq!(
            g.sample(1.0, 0.0),
            None,
            "the last column has no right neighbour"
        );
        assert_eq!(g.sample(-0.1, 0.0), None);
        assert_eq!(g.sample(f64::NAN, 0.0), None);
        let h = GrayImage::from_pixels(4, 2, vec![0, 4, 8, 8, 4, 8, 8, 8])
            .unwrap()
            .half();
        assert_eq!((h.width(), h.height(), h.pixels()), (2, 1, &[4u8, 8][..]));
    }
}
