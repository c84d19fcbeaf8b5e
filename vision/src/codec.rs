//! Frames as cameras send them, into grey images: raw pixels (mono8, rgb8, bgr8), JPEG and
//! PNG files. A file's own header says its size; a file of more than [`MAX_PIXELS`] pixels
//! is refused before its pixels are decoded.

use crate::error::ImageError;
use crate::image::{GrayImage, MAX_PIXELS, PixelFormat};

/// How a frame's bytes are encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    Raw(PixelFormat),
    Jpeg,
    Png,
}

impl Encoding {
    /// `mono8`, `rgb8`, `bgr8`, `jpeg` or `png`.
    pub fn from_name(name: &str) -> Result<Self, ImageError> {
        match name {
            "jpeg" => Ok(Encoding::Jpeg),
            "png" => Ok(Encoding::Png),
            other => PixelFormat::from_name(other)
                .map(Encoding::Raw)
                .ok_or_else(|| ImageError::Encoding(other.to_string())),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Encoding::Raw(format) => format.name(),
            Encoding::Jpeg => "jpeg",
            Encoding::Png => "png",
        }
    }
}

/// A JPEG file, grey.
pub fn decode_jpeg(bytes: &[u8]) -> Result<GrayImage, ImageError> {
    let bad = |e: &dyn std::fmt::Display| ImageError::Jpeg(e.to_string());
    let mut decoder = jpeg_decoder::Decoder::new(bytes);
    decoder.read_info().map_err(|e| bad(&e))?;
    let info = decoder.info().ok_or_else(|| bad(&"no frame header"))?;
    let (width, height) = (usize::from(info.width), usize::from(info.height));
    if width == 0 || height == 0 || width * height > MAX_PIXELS {
        return Err(ImageError::Dimensions {
            width,
            height,
            max: MAX_PIXELS,
        });
    }
    let pixels = decoder.decode().map_err(|e| bad(&e))?;
    let format = match info.pixel_format {
        jpeg_decoder::PixelFormat::L8 => PixelFormat::Mono8,
        jpeg_decoder::PixelFormat::RGB24 => PixelFormat::Rgb8,
        other => return Err(ImageError::Unsupported(format!("JPEG {other:?}"))),
    };
    GrayImage::from_raw(
        width,
        height,
        format,
        width * format.bytes_per_pixel(),
        &pixels,
    )
}

/// A PNG file, grey (alpha dropped).
pub fn decode_png(bytes: &[u8]) -> Result<GrayImage, ImageError> {
    let bad = |e: &dyn std::fmt::Display| ImageError::Png(e.to_string());
    let mut decoder = png::Decoder::new(bytes);
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder.read_info().map_err(|e| bad(&e))?;
    let (width, height) = {
        let info = reader.info();
        (info.width as usize, info.height as usize)
    };
    if width == 0 || height == 0 || width.saturating_mul(height) > MAX_PIXELS {
        return Err(ImageError::Dimensions {
            width,
            height,
            max: MAX_PIXELS,
        });
    }
    let mut buffer = vec![0; reader.output_buffer_size()];
    let frame = reader.next_frame(&mut buffer).map_err(|e| bad(&e))?;
    let bytes = &buffer[..frame.buffer_size()];
    let line = frame.line_size;
    let pixels: Vec<u8> = match frame.color_type {
        png::ColorType::Grayscale => {
            return GrayImage::from_raw(width, height, PixelFormat::Mono8, line, bytes);
        }
        png::ColorType::Rgb => {
            return GrayImage::from_raw(width, height, PixelFormat::Rgb8, line, bytes);
        }
        png::ColorType::GrayscaleAlpha => bytes.chunks_exact(2).map(|p| p[0]).collect(),
        png::ColorType::Rgba => {
            let rgb: Vec<u8> = bytes
                .chunks_exact(4)
                .flat_map(|p| [p[0], p[1], p[2]])
                .collect();
            return GrayImage::from_raw(width, height, PixelFormat::Rgb8, width * 3, &rgb);
        }
        other => return Err(ImageError::Unsupported(format!("PNG {other:?}"))),
    };
    GrayImage::from_pixels(width, height, pixels)
}

/// A frame's bytes in `encoding`, grey; raw pixels need their `width`, `height` and row
/// `stride` (0: rows unpadded).
pub fn decode(
    encoding: Encoding,
    width: usize,
    height: usize,
    stride: usize,
    bytes: &[u8],
) -> Result<GrayImage, ImageError> {
    match encoding {
        Encoding::Raw(format) => {
            let stride = if stride == 0 {
                width * format.bytes_per_pixel()
            } else {
                stride
            };
            GrayImage::from_raw(width, height, format, stride, bytes)
        }
        Encoding::Jpeg => decode_jpeg(bytes),
        Encoding::Png => decode_png(bytes),
    }
}
