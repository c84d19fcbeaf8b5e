//! The ROS 2 wire: CDR `PolygonStamped`, `TwistStamped`, `Image`, `CompressedImage` and
//! `CameraInfo`, and rmw_zenoh's attachment.
#![no_main]

use libfuzzer_sys::fuzz_target;
use proto::ros2::cdr::TwistStamped;
use proto::ros2::camera_info::CameraInfo;
use proto::ros2::image::{CompressedImage, Image};
use proto::ros2::{Attachment, PolygonStamped};

fuzz_target!(|bytes: &[u8]| {
    if let Ok(p) = PolygonStamped::decode(bytes) {
        let mut once = Vec::new();
        p.encode(&mut once);
        let mut again = Vec::new();
        PolygonStamped::decode(&once)
            .expect("a decoded polygon encodes and decodes")
            .encode(&mut again);
        assert_eq!(again, once);
    }
    if let Ok(t) = TwistStamped::decode(bytes) {
        let mut once = Vec::new();
        t.encode(&mut once);
        let mut again = Vec::new();
        TwistStamped::decode(&once)
            .expect("a decoded twist decodes again")
            .encode(&mut again);
        assert_eq!(again, once);
    }
    if let Ok(c) = CameraInfo::decode(bytes) {
        // Doubles may be NaN: the bytes, not the values, must come back the same.
        let mut once = Vec::new();
        c.encode(&mut once);
        let mut again = Vec::new();
        CameraInfo::decode(&once)
            .expect("a decoded calibration decodes again")
            .encode(&mut again);
        assert_eq!(again, once);
        let _ = c.camera();
    }
    if let Ok(i) = Image::decode(bytes) {
        let mut once = Vec::new();
        i.encode(&mut once);
        assert_eq!(
            Image::decode(&once).expect("a decoded image decodes again"),
            i
        );
    }
    if let Ok(c) = CompressedImage::decode(bytes) {
        let mut once = Vec::new();
        c.encode(&mut once);
        let again =
            CompressedImage::decode(&once).expect("a decoded compressed image decodes again");
        assert_eq!(again, c);
    }
    if let Ok(a) = Attachment::decode(bytes) {
        assert_eq!(
            Attachment::decode(&a.encode())
                .expect("round trip")
                .encode(),
            a.encode()
        );
    }
});
