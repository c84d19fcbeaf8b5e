//! A ROS 2 node as the service tests see it: rmw_zenoh's keys of the topics, written out
//! by hand as a ROS 2 node would ask for them, the session's node configuration, and a
//! `PolygonStamped` sample with its rmw_zenoh attachment.

use proto::ros2::{Attachment, PolygonStamped, Time};
use proto::{Ros2Config, Ros2Distro};

pub const TWIST_KEY: &str = "0/servo_node/delta_twist_cmds/geometry_msgs::msg::dds_::TwistStamped_/\
    RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64";
pub const FEATURES_KEY: &str = "0/camera/features/geometry_msgs::msg::dds_::PolygonStamped_/\
    RIHS01_b7cf07932f1523d4b4088075945c1a0141f7cd21da87cc940fc61652e9138b46";
pub const HUMBLE_TWIST_KEY: &str =
    "5/arm/cmd/geometry_msgs::msg::dds_::TwistStamped_/TypeHashNotSupported";

pub fn ros2(distro: Ros2Distro) -> Ros2Config {
    match distro {
        Ros2Distro::Jazzy => Ros2Config {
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
        },
        Ros2Distro::Humble => Ros2Config {
            domain_id: 5,
            distro,
            node: "old_servo".into(),
            namespace: "/cell".into(),
            twist_topic: "/arm/cmd".into(),
            frame_id: "tool0".into(),
            tool_frame_id: None,
            base_frame_id: None,
            features_topic: None,
            image_topic: None,
            compressed: false,
            camera_info_topic: None,
        },
    }
}

pub fn polygon(points: &[[f64; 2]], stamp: Time) -> Vec<u8> {
    let message = PolygonStamped {
        stamp,
        frame_id: "camera_optical_frame".into(),
        points: points
            .iter()
            .map(|p| [p[0] as f32, p[1] as f32, 0.0])
            .collect(),
    };
    let mut out = Vec::new();
    message.encode(&mut out);
    out
}

pub fn attachment(seq: i64) -> Vec<u8> {
    Attachment {
        sequence_number: seq,
        source_timestamp: 1,
        source_gid: [7; 16],
    }
    .encode()
    .to_vec()
}
