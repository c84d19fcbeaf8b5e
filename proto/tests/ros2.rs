//! The rmw_zenoh wire against bytes and keys worked out by hand from the layout (not from our
//! encoder), and against what ROS 2 itself sent.

use servo_proto::Twist;
use servo_proto::config::{Ros2Config, Ros2Distro};
use servo_proto::ros2::camera_info::{CameraInfo, RegionOfInterest};
use servo_proto::ros2::cdr::{self, TwistStamped};
use servo_proto::ros2::graph::{self, Endpoint, NodeId, Qos, Reliability};
use servo_proto::ros2::image::{CompressedImage, Image};
use servo_proto::ros2::{Attachment, AttachmentError, CdrError, PolygonStamped, Time};

fn hex(s: &str) -> Vec<u8> {
    let s: String = s.split_whitespace().collect();
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

fn config(distro: Ros2Distro) -> Ros2Config {
    Ros2Config {
        domain_id: 0,
        distro,
        node: "visual_servo".into(),
        namespace: "/".into(),
        twist_topic: "/servo_node/delta_twist_cmds".into(),
        frame_id: "camera_optical_frame".into(),
        tool_frame_id: None,
        base_frame_id: None,
        features_topic: Some("/camera/features".into()),
        image_topic: None,
        compressed: false,
        camera_info_topic: None,
    }
}

/// stamp 1.5 s, frame "cam", linear (1, -0.5, 0.25), angular (0, 0, 2).
const TWIST_CAM: &str = "00010000 01000000 0065cd1d 04000000 63616d00
    000000000000f03f 000000000000e0bf 000000000000d03f
    0000000000000000 0000000000000000 0000000000000040";

#[test]
fn twist_stamped_is_header_string_then_six_aligned_doubles() {
    let message = TwistStamped {
        stamp: Time {
            sec: 1,
            nanosec: 500_000_000,
        },
        frame_id: "cam".into(),
        twist: Twist {
            linear: [1.0, -0.5, 0.25],
            angular: [0.0, 0.0, 2.0],
        },
    };
    let mut out = Vec::new();
    message.encode(&mut out);
    assert_eq!(out, hex(TWIST_CAM));
    assert_eq!(TwistStamped::decode(&out).unwrap(), message);

    // "tool0" ends the string at byte 18 after the header: six zero bytes align the doubles.
    let mut out = Vec::new();
    cdr::encode_twist(Time::default(), "tool0", &Twist::default(), &mut out);
    let expected = hex("00010000 00000000 00000000 06000000 746f6f6c3000 000000000000");
    assert_eq!(&out[..28], &expected[..]);
    assert_eq!(out.len(), 4 + 24 + 48);
    assert!(out[28..].iter().all(|b| *b == 0));
}

/// stamp 2 s, frame "cam", points (320.5, 240, 0) and (100, 200, 0.25).
const POLYGON_CAM: &str = "00010000 02000000 00000000 04000000 63616d00 02000000
    0040a043 00007043 00000000  0000c842 00004843 0000803e";

#[test]
fn polygon_stamped_is_header_then_counted_float_triples() {
    let message = PolygonStamped {
        stamp: Time { sec: 2, nanosec: 0 },
        frame_id: "cam".into(),
        points: vec![[320.5, 240.0, 0.0], [100.0, 200.0, 0.25]],
    };
    let bytes = hex(POLYGON_CAM);
    assert_eq!(PolygonStamped::decode(&bytes).unwrap(), message);
    let mut out = Vec::new();
    message.encode(&mut out);
    assert_eq!(out, bytes);
    // Up to three bytes of padding after the message are a writer's alignment, not an error.
    let mut padded = bytes.clone();
    padded.extend_from_slice(&[0, 0, 0]);
    assert_eq!(PolygonStamped::decode(&padded).unwrap(), message);
}

#[test]
fn broken_cdr_says_where_it_broke() {
    let bytes = hex(POLYGON_CAM);
    for cut in 0..bytes.len() {
        let err = PolygonStamped::decode(&bytes[..cut]).unwrap_err();
        assert!(
            matches!(err, CdrError::Truncated { .. }),
            "cut at {cut}: {err}"
        );
    }
    let err = PolygonStamped::decode(&bytes[..bytes.len() - 4]).unwrap_err();
    assert_eq!(
        err.to_string(),
        "the CDR payload ends at byte 44, inside `polygon.points` (which needs 24 bytes from byte 24)"
    );
    // Big-endian CDR (00 00) and garbage are refused by their header.
    let mut big_endian = bytes.clone();
    big_endian[1] = 0x00;
    assert_eq!(
        PolygonStamped::decode(&big_endian),
        Err(CdrError::Encapsulation([0, 0]))
    );
    // A count that the bytes cannot hold is refused before anything is allocated for it.
    let mut huge = bytes.clone();
    huge[20..24].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(matches!(
        PolygonStamped::decode(&huge),
        Err(CdrError::Truncated {
            field: "polygon.points",
            ..
        })
    ));
    // A string without its NUL, and one whose length runs past the end.
    let mut no_nul = bytes.clone();
    no_nul[19] = b'x';
    assert_eq!(
        PolygonStamped::decode(&no_nul),
        Err(CdrError::BadString("header.frame_id"))
    );
    let mut long = bytes.clone();
    long[12..16].copy_from_slice(&200u32.to_le_bytes());
    assert!(PolygonStamped::decode(&long).is_err());
    let mut trailing = bytes.clone();
    trailing.extend_from_slice(&[0; 4]);
    assert_eq!(
        PolygonStamped::decode(&trailing),
        Err(CdrError::Trailing(4))
    );
    let mut nanos = bytes;
    nanos[8..12].copy_from_slice(&1_000_000_000u32.to_le_bytes());
    assert!(matches!(
        PolygonStamped::decode(&nanos),
        Err(CdrError::OutOfRange { .. })
    ));
}

#[test]
fn data_keys_for_humble_and_for_jazzy_and_later() {
    let t = graph::TWIST_STAMPED;
    assert_eq!(
        graph::data_key(0, Ros2Distro::Jazzy, "/servo_node/delta_twist_cmds", t),
        "0/servo_node/delta_twist_cmds/geometry_msgs::msg::dds_::TwistStamped_/\
         RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64"
    );
    assert_eq!(
        graph::data_key(42, Ros2Distro::Humble, "/servo_node/delta_twist_cmds", t),
        "42/servo_node/delta_twist_cmds/geometry_msgs::msg::dds_::TwistStamped_/TypeHashNotSupported"
    );
    assert_eq!(
        graph::data_key(
            0,
            Ros2Distro::Jazzy,
            "/camera/features",
            graph::POLYGON_STAMPED
        ),
        "0/camera/features/geometry_msgs::msg::dds_::PolygonStamped_/\
         RIHS01_b7cf07932f1523d4b4088075945c1a0141f7cd21da87cc940fc61652e9138b46"
    );
    // The camera's messages, with the hashes ROS 2 Jazzy publishes for them.
    assert_eq!(
        graph::data_key(0, Ros2Distro::Jazzy, "/camera/image_raw", graph::IMAGE),
        "0/camera/image_raw/sensor_msgs::msg::dds_::Image_/\
         RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"
    );
    assert_eq!(
        graph::data_key(
            0,
            Ros2Distro::Jazzy,
            "/camera/image_raw/compressed",
            graph::COMPRESSED_IMAGE
        ),
        "0/camera/image_raw/compressed/sensor_msgs::msg::dds_::CompressedImage_/\
         RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a"
    );
    assert_eq!(
        graph::data_key(
            0,
            Ros2Distro::Jazzy,
            "/camera/camera_info",
            graph::CAMERA_INFO
        ),
        "0/camera/camera_info/sensor_msgs::msg::dds_::CameraInfo_/\
         RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275"
    );
    assert_eq!(
        graph::data_key(3, Ros2Distro::Humble, "/cam/image", graph::IMAGE),
        "3/cam/image/sensor_msgs::msg::dds_::Image_/TypeHashNotSupported"
    );
}

/// stamp 5 s 250 ns, frame "cam", 2 rows of 3 mono8 pixels, each row padded to 4 bytes:
/// `is_bigendian` (one byte) is followed by a byte of padding before `step`.
const IMAGE_CAM: &str = "00010000 05000000 fa000000 04000000 63616d00 02000000 03000000
    06000000 6d6f6e6f 3800 00 00 04000000 08000000 01020300 04050600";

/// stamp 5 s 250 ns, frame "cam", format "png", three bytes of a file.
const COMPRESSED_CAM: &str = "00010000 05000000 fa000000 04000000 63616d00 04000000 706e6700
    03000000 89504e";

#[test]
fn an_image_is_header_size_encoding_step_then_its_pixels() {
    let bytes = hex(IMAGE_CAM);
    let data = [1, 2, 3, 0, 4, 5, 6, 0];
    let message = Image {
        stamp: Time {
            sec: 5,
            nanosec: 250,
        },
        frame_id: "cam",
        height: 2,
        width: 3,
        encoding: "mono8",
        is_bigendian: 0,
        step: 4,
        data: &data,
    };
    assert_eq!(Image::decode(&bytes).unwrap(), message);
    let mut out = Vec::new();
    message.encode(&mut out);
    assert_eq!(out, bytes);
    // The pixels are read where they are, not copied.
    let read = Image::decode(&bytes).unwrap();
    assert_eq!(read.data.as_ptr(), bytes[48..].as_ptr());

    let bytes = hex(COMPRESSED_CAM);
    let message = CompressedImage {
        stamp: Time {
            sec: 5,
            nanosec: 250,
        },
        frame_id: "cam",
        format: "png",
        data: &[0x89, 0x50, 0x4e],
    };
    assert_eq!(CompressedImage::decode(&bytes).unwrap(), message);
    let mut out = Vec::new();
    message.encode(&mut out);
    assert_eq!(out, bytes);
}

/// A 640 x 480 camera's calibration, field by field (doubles little endian, each aligned to
/// 8 counted from after the encapsulation header): 357 bytes.
const CAMERA_INFO_CAM: &[&str] = &[
    // encapsulation
    "00010000",
    // stamp 5 s 250 ns
    "05000000 fa000000",
    // frame_id "cam"
    "04000000 63616d00",
    // height 480, width 640
    "e0010000 80020000",
    // distortion_model "plumb_bob"
    "0a000000 706c756d625f626f6200",
    // 2 bytes of padding to 4, then d's length: 5 doubles
    "0000 05000000",
    // 4 bytes of padding to 8
    "00000000",
    // d = -0.25, 0.1, 0.001, -0.002, 0
    "000000000000d0bf 9a9999999999b93f fca9f1d24d62503f fca9f1d24d6260bf 0000000000000000",
    // k = [600 0 319.5; 0 601 239.5; 0 0 1]
    "0000000000c08240 0000000000000000 0000000000f87340 0000000000000000 0000000000c88240
     0000000000f06d40 0000000000000000 0000000000000000 000000000000f03f",
    // r = identity
    "000000000000f03f 0000000000000000 0000000000000000 0000000000000000 000000000000f03f
     0000000000000000 0000000000000000 0000000000000000 000000000000f03f",
    // p = [600 0 319.5 0; 0 601 239.5 0; 0 0 1 0]
    "0000000000c08240 0000000000000000 0000000000f87340 0000000000000000 0000000000000000
     0000000000c88240 0000000000f06d40 0000000000000000 0000000000000000 0000000000000000
     000000000000f03f 0000000000000000",
    // binning_x, binning_y
    "00000000 00000000",
    // roi: x_offset, y_offset, height, width, do_rectify
    "00000000 00000000 00000000 00000000 00",
];

#[test]
fn camera_info_is_header_size_model_coefficients_then_the_matrices() {
    let bytes = hex(&CAMERA_INFO_CAM.join(" "));
    assert_eq!(bytes.len(), 357);
    let message = CameraInfo {
        stamp: Time {
            sec: 5,
            nanosec: 250,
        },
        frame_id: "cam".into(),
        height: 480,
        width: 640,
        distortion_model: "plumb_bob".into(),
        d: vec![-0.25, 0.1, 0.001, -0.002, 0.0],
        k: [600.0, 0.0, 319.5, 0.0, 601.0, 239.5, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            600.0, 0.0, 319.5, 0.0, 0.0, 601.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
        binning_x: 0,
        binning_y: 0,
        roi: RegionOfInterest::default(),
    };
    assert_eq!(CameraInfo::decode(&bytes).unwrap(), message);
    let mut out = Vec::new();
    message.encode(&mut out);
    assert_eq!(out, bytes);
    for cut in 0..bytes.len() {
        assert!(CameraInfo::decode(&bytes[..cut]).is_err(), "cut at {cut}");
    }
    // A do_rectify that is not a bool, and more coefficients than any model has.
    let mut bad = bytes.clone();
    bad[356] = 2;
    assert!(matches!(
        CameraInfo::decode(&bad),
        Err(CdrError::OutOfRange {
            field: "roi.do_rectify",
            ..
        })
    ));
    let mut many = bytes.clone();
    many[44..48].copy_from_slice(&1000u32.to_le_bytes());
    assert!(matches!(
        CameraInfo::decode(&many),
        Err(CdrError::OutOfRange { field: "d", .. })
    ));
}

#[test]
fn a_broken_image_says_where_it_broke() {
    let bytes = hex(IMAGE_CAM);
    for cut in 0..bytes.len() {
        assert!(
            matches!(
                Image::decode(&bytes[..cut]),
                Err(CdrError::Truncated { .. })
            ),
            "cut at {cut}"
        );
    }
    // More pixels counted than there are bytes: refused, nothing read past the end.
    let mut short = bytes.clone();
    short[44..48].copy_from_slice(&9u32.to_le_bytes());
    assert!(matches!(
        Image::decode(&short),
        Err(CdrError::Truncated { field: "data", .. })
    ));
    let mut huge = bytes.clone();
    huge[44..48].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(Image::decode(&huge).is_err());
    // An encoding without its NUL.
    let mut no_nul = bytes.clone();
    no_nul[37] = b'x';
    assert_eq!(Image::decode(&no_nul), Err(CdrError::BadString("encoding")));
    let compressed = hex(COMPRESSED_CAM);
    for cut in 0..compressed.len() {
        assert!(
            CompressedImage::decode(&compressed[..cut]).is_err(),
            "cut at {cut}"
        );
    }
}

#[test]
fn liveliness_tokens_as_ros2_graph_tools_read_them() {
    let who = NodeId {
        zid: "8b20917502ee955ac4476e0266340d5c",
        node: 3,
    };
    let jazzy = config(Ros2Distro::Jazzy);
    assert_eq!(
        graph::node_token(&jazzy, who),
        "@ros2_lv/0/8b20917502ee955ac4476e0266340d5c/3/3/NN/%/%/visual_servo"
    );
    let reliable = Qos {
        reliability: Reliability::Reliable,
        depth: 1,
    };
    assert_eq!(
        graph::endpoint_token(
            &jazzy,
            who,
            4,
            Endpoint::Publisher,
            "/servo_node/delta_twist_cmds",
            graph::TWIST_STAMPED,
            reliable
        ),
        "@ros2_lv/0/8b20917502ee955ac4476e0266340d5c/3/4/MP/%/%/visual_servo/\
         %servo_node%delta_twist_cmds/geometry_msgs::msg::dds_::TwistStamped_/\
         RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64/::,1:,:,:,,"
    );
    let mut humble = config(Ros2Distro::Humble);
    humble.domain_id = 7;
    humble.namespace = "/cell/arm".into();
    let best_effort = Qos {
        reliability: Reliability::BestEffort,
        depth: 10,
    };
    assert_eq!(
        graph::endpoint_token(
            &humble,
            who,
            5,
            Endpoint::Subscription,
            "/camera/features",
            graph::POLYGON_STAMPED,
            best_effort
        ),
        "@ros2_lv/7/8b20917502ee955ac4476e0266340d5c/3/5/MS/%/%cell%arm/visual_servo/\
         %camera%features/geometry_msgs::msg::dds_::PolygonStamped_/TypeHashNotSupported/2::,10:,:,:,,"
    );
}

/// The token of ROS 2 Jazzy's demo talker (`demo_nodes_cpp`, rmw_zenoh_cpp 0.2) and an
/// attachment of one of its samples, as captured on the wire (public interoperability
/// tests of third-party rmw_zenoh clients publish this pair): the GID in the attachment is
/// the XXH3-128 of the token.
const TALKER_TOKEN: &str = "@ros2_lv/0/a52f44b281e33efee354a095ad96d9e9/0/11/MP/%/%/talker/%chatter/\
    std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,";
const TALKER_ATTACHMENT: &str =
    "1a00000000000000 05301f32f9a2dc18 10 3e1e8c9234b1602a9dba5860eed86e33";

#[test]
fn an_attachment_is_sequence_timestamp_and_the_gid_of_the_token() {
    let bytes = hex(TALKER_ATTACHMENT);
    let a = Attachment::decode(&bytes).unwrap();
    assert_eq!(a.sequence_number, 26);
    assert_eq!(a.source_timestamp, 0x18dc_a2f9_321f_3005);
    assert_eq!(a.source_gid, graph::gid(TALKER_TOKEN));
    assert_eq!(a.encode().to_vec(), bytes);
    assert_eq!(
        Attachment::decode(&bytes[..32]),
        Err(AttachmentError::Length(32))
    );
    let mut wrong = bytes;
    wrong[16] = 8;
    assert_eq!(
        Attachment::decode(&wrong),
        Err(AttachmentError::GidLength(8))
    );
}

#[test]
fn names_follow_ros2_rules() {
    assert!(graph::check(&config(Ros2Distro::Jazzy)).is_ok());
    type Spoil = fn(&mut Ros2Config);
    let bad: [(&str, Spoil); 12] = [
        ("domain_id", |c| c.domain_id = 233),
        ("node", |c| c.node = "9lives".into()),
        ("node", |c| c.node = "a/b".into()),
        ("namespace", |c| c.namespace = "arm".into()),
        ("namespace", |c| c.namespace = "/arm/".into()),
        ("twist_topic", |c| c.twist_topic = "delta_twist_cmds".into()),
        ("twist_topic", |c| c.twist_topic = "/a//b".into()),
        ("features_topic", |c| c.features_topic = Some("/x*".into())),
        ("image_topic", |c| {
            c.image_topic = Some("camera/image".into())
        }),
        ("image_topic", |c| {
            c.image_topic = Some(c.twist_topic.clone())
        }),
        ("compressed", |c| c.compressed = true),
        ("frame_id", |c| c.frame_id = String::new()),
    ];
    for (field, spoil) in bad {
        let mut c = config(Ros2Distro::Jazzy);
        spoil(&mut c);
        let err = graph::check(&c).unwrap_err().to_string();
        assert!(err.contains(field), "{field}: {err}");
    }
}

#[test]
fn time_from_nanoseconds_and_back() {
    for ns in [
        0i64,
        1,
        999_999_999,
        1_000_000_000,
        1_765_000_000_123_456_789,
        -1,
    ] {
        let t = Time::from_nanos(ns);
        assert!(t.nanosec < 1_000_000_000);
        assert_eq!(t.as_nanos(), ns);
    }
    assert_eq!(
        Time::from_nanos(-1),
        Time {
            sec: -1,
            nanosec: 999_999_999
        }
    );
}

#[test]
fn a_calibration_is_a_camera_when_it_is_a_pinhole_with_plumb_bob_distortion() {
    use servo_proto::ros2::camera_info::CameraInfoError;
    let base = CameraInfo::decode(&hex(&CAMERA_INFO_CAM.join(" "))).unwrap();
    let camera = base.camera().unwrap();
    assert_eq!(
        (camera.fx, camera.fy, camera.cx, camera.cy),
        (600.0, 601.0, 319.5, 239.5)
    );
    let d = camera.distortion.unwrap();
    assert_eq!(
        (d.k1, d.k2, d.p1, d.p2, d.k3),
        (-0.25, 0.1, 0.001, -0.002, 0.0)
    );
    let with = |f: &dyn Fn(&mut CameraInfo)| {
        let mut info = base.clone();
        f(&mut info);
        info.camera()
    };
    // No coefficients: no distortion. Eight rational ones whose last three are 0: plumb_bob.
    assert_eq!(with(&|i| i.d.clear()).unwrap().distortion, None);
    let rational = with(&|i| {
        i.distortion_model = "rational_polynomial".into();
        i.d.extend([0.0; 3]);
    });
    assert_eq!(rational.unwrap(), camera);
    let refused = [
        (with(&|i| i.k = [0.0; 9]), CameraInfoError::Uncalibrated),
        (with(&|i| i.k[1] = 0.5), CameraInfoError::NotPinhole),
        (with(&|i| i.k[0] = -600.0), CameraInfoError::NotPinhole),
        (
            with(&|i| {
                i.distortion_model = "rational_polynomial".into();
                i.d.extend([0.1, 0.0, 0.0]);
            }),
            CameraInfoError::Model {
                model: "rational_polynomial".into(),
                count: 8,
            },
        ),
        (
            with(&|i| i.distortion_model = "equidistant".into()),
            CameraInfoError::Model {
                model: "equidistant".into(),
                count: 5,
            },
        ),
        (
            with(&|i| i.binning_x = 2),
            CameraInfoError::Binning { x: 2, y: 0 },
        ),
        (
            with(&|i| i.roi.x_offset = 10),
            CameraInfoError::Binning { x: 0, y: 0 },
        ),
    ];
    for (got, want) in refused {
        assert_eq!(got, Err(want));
    }
    // A region of interest that is the whole image is no region.
    assert!(
        with(&|i| {
            i.roi.width = 640;
            i.roi.height = 480;
        })
        .is_ok()
    );
}
