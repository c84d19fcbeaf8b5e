//! Camera frames as zenoh carries them: the header (what decodes re-encodes to the same
//! header and image bytes), then the image in the encoding it names (PNG, JPEG or raw
//! pixels), read as the service reads it. Nothing panics, and nothing is decoded past the
//! pixel limit.
#![no_main]

use libfuzzer_sys::fuzz_target;
use proto::frame::{FrameHeader, ImageEncoding};
use servo_vision::PixelFormat;
use servo_vision::codec::{self, Encoding};
use servo_vision::image::MAX_PIXELS;

fuzz_target!(|bytes: &[u8]| {
    let Ok((header, image)) = FrameHeader::decode(bytes) else {
        return;
    };
    let again = header.encode(image);
    assert_eq!(FrameHeader::decode(&again).unwrap(), (header.clone(), image));
    let encoding = match header.encoding {
        ImageEncoding::Mono8 => Encoding::Raw(PixelFormat::Mono8),
        ImageEncoding::Rgb8 => Encoding::Raw(PixelFormat::Rgb8),
        ImageEncoding::Bgr8 => Encoding::Raw(PixelFormat::Bgr8),
        ImageEncoding::Jpeg => Encoding::Jpeg,
        ImageEncoding::Png => Encoding::Png,
    };
    let (w, h, stride) = (
        header.width as usize,
        header.height as usize,
        header.stride as usize,
    );
    if let Ok(grey) = codec::decode(encoding, w, h, stride, image) {
        assert!(grey.width() * grey.height() <= MAX_PIXELS);
        assert_eq!(grey.pixels().len(), grey.width() * grey.height());
    }
});
