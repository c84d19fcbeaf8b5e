//! Where rmw_zenoh puts a topic's samples and how ROS 2's graph tools learn of a node and
//! its endpoints.
//!
//! - Data key: `<domain>/<topic without its leading and trailing '/'>/<type>/<hash>`, the
//!   type as DDS names it (`geometry_msgs::msg::dds_::TwistStamped_`) and the hash its RIHS01
//!   string, or `TypeHashNotSupported` on Humble.
//! - Liveliness tokens, one per node (`NN`) and per publisher (`MP`) or subscription (`MS`):
//!   `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/<node>`
//!   and, for an endpoint, `/<topic>/<type>/<hash>/<qos>`; in enclave, namespace and topic
//!   every `/` is `%` (`/` alone is `%`).
//! - An endpoint's GID is the XXH3-128 of its token, little endian.

use crate::config::{Ros2Config, Ros2Distro};

/// A message type as rmw_zenoh names it in keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageType {
    /// The DDS name, e.g. `geometry_msgs::msg::dds_::TwistStamped_`.
    pub dds_name: &'static str,
    /// The RIHS01 hash of its type description (Jazzy and later).
    pub rihs01: &'static str,
}

/// `geometry_msgs/msg/TwistStamped`.
pub const TWIST_STAMPED: MessageType = MessageType {
    dds_name: "geometry_msgs::msg::dds_::TwistStamped_",
    rihs01: "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
};

/// `geometry_msgs/msg/PolygonStamped`.
pub const POLYGON_STAMPED: MessageType = MessageType {
    dds_name: "geometry_msgs::msg::dds_::PolygonStamped_",
    rihs01: "RIHS01_b7cf07932f1523d4b4088075945c1a0141f7cd21da87cc940fc61652e9138b46",
};

/// `sensor_msgs/msg/Image`.
pub const IMAGE: MessageType = MessageType {
    dds_name: "sensor_msgs::msg::dds_::Image_",
    rihs01: "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
};

/// `sensor_msgs/msg/CompressedImage`.
pub const COMPRESSED_IMAGE: MessageType = MessageType {
    dds_name: "sensor_msgs::msg::dds_::CompressedImage_",
    rihs01: "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a",
};

/// `sensor_msgs/msg/CameraInfo`.
pub const CAMERA_INFO: MessageType = MessageType {
    dds_name: "sensor_msgs::msg::dds_::CameraInfo_",
    rihs01: "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275",
};

/// What Humble's rmw_zenoh writes where later ones write a type hash.
pub const NO_TYPE_HASH: &str = "TypeHashNotSupported";

/// Highest `ROS_DOMAIN_ID`.
pub const MAX_DOMAIN_ID: u32 = 232;

impl MessageType {
    /// The hash as `distro` writes it.
    pub fn hash(&self, distro: Ros2Distro) -> &'static str {
        match distro {
            Ros2Distro::Humble => NO_TYPE_HASH,
            Ros2Distro::Jazzy => self.rihs01,
        }
    }
}

/// Reliability of an endpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reliability {
    /// Every sample is delivered (rmw_zenoh's default).
    Reliable,
    /// Samples may be lost; matches publishers of either kind.
    BestEffort,
}

/// The QoS of an endpoint as its token writes it. Durability is volatile and history
/// keep-last, rmw_zenoh's defaults, and so are deadline, lifespan and liveliness.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Reliability.
    pub reliability: Reliability,
    /// History depth.
    pub depth: u32,
}

impl Qos {
    /// `reliability:durability:history,depth:deadline_s,deadline_ns:lifespan_s,lifespan_ns:
    /// liveliness,lease_s,lease_ns`, each left empty where it is rmw_zenoh's default
    /// (reliable, volatile, keep-last; the depth is always written).
    pub fn key(&self) -> String {
        let reliability = match self.reliability {
            Reliability::Reliable => "",
            Reliability::BestEffort => "2",
        };
        format!("{reliability}::,{}:,:,:,,", self.depth)
    }
}

/// The kind of an endpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Endpoint {
    /// A publisher (`MP`).
    Publisher,
    /// A subscription (`MS`).
    Subscription,
}

/// `/` becomes `%`.
pub fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// The data key of `topic` (absolute) carrying `ty`.
pub fn data_key(domain: u32, distro: Ros2Distro, topic: &str, ty: MessageType) -> String {
    let topic = topic.strip_prefix('/').unwrap_or(topic);
    let topic = topic.strip_suffix('/').unwrap_or(topic);
    format!("{domain}/{topic}/{}/{}", ty.dds_name, ty.hash(distro))
}

/// Who a node is on the graph: its zenoh session's id and its number in that session.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NodeId<'a> {
    /// The zenoh session's id, as zenoh writes it.
    pub zid: &'a str,
    /// The node's number among the session's nodes.
    pub node: u64,
}

fn node_part(config: &Ros2Config, who: NodeId<'_>, entity: u64, kind: &str) -> String {
    format!(
        "@ros2_lv/{}/{}/{}/{entity}/{kind}/%/{}/{}",
        config.domain_id,
        who.zid,
        who.node,
        mangle(&config.namespace),
        config.node
    )
}

/// The liveliness token of the node.
pub fn node_token(config: &Ros2Config, who: NodeId<'_>) -> String {
    node_part(config, who, who.node, "NN")
}

/// The liveliness token of one of the node's endpoints.
pub fn endpoint_token(
    config: &Ros2Config,
    who: NodeId<'_>,
    entity: u64,
    kind: Endpoint,
    topic: &str,
    ty: MessageType,
    qos: Qos,
) -> String {
    let kind = match kind {
        Endpoint::Publisher => "MP",
        Endpoint::Subscription => "MS",
    };
    format!(
        "{}/{}/{}/{}/{}",
        node_part(config, who, entity, kind),
        mangle(topic),
        ty.dds_name,
        ty.hash(config.distro),
        qos.key()
    )
}

/// The GID of the endpoint whose liveliness token is `token`.
pub fn gid(token: &str) -> [u8; 16] {
    xxhash_rust::xxh3::xxh3_128(token.as_bytes()).to_le_bytes()
}

/// Why a configuration cannot be a ROS 2 node.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NameError {
    /// Domain id above 232.
    #[error("ros2.domain_id is {0}; ROS 2 domains are 0 to 232")]
    Domain(u32),
    /// A name that breaks ROS 2's rules.
    #[error("ros2.{field} is {value:?}: {rule}")]
    Invalid {
        /// Which field.
        field: &'static str,
        /// What it was.
        value: String,
        /// The rule it breaks.
        rule: &'static str,
    },
}

/// Letters, digits and `_`, not starting with a digit: one token of a ROS 2 name (which
/// also makes it one chunk of a zenoh key).
fn valid_token(t: &str) -> bool {
    !t.is_empty()
        && t.len() <= 255
        && !t.starts_with(|c: char| c.is_ascii_digit())
        && t.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_')
}

fn valid_absolute(name: &str) -> bool {
    name.strip_prefix('/')
        .is_some_and(|rest| rest.split('/').all(valid_token))
}

/// Checks every name of `config` against ROS 2's rules.
pub fn check(config: &Ros2Config) -> Result<(), NameError> {
    let invalid = |field, value: &str, rule| NameError::Invalid {
        field,
        value: value.to_string(),
        rule,
    };
    if config.domain_id > MAX_DOMAIN_ID {
        return Err(NameError::Domain(config.domain_id));
    }
    if !valid_token(&config.node) {
        return Err(invalid(
            "node",
            &config.node,
            "a node name is letters, digits and '_', not starting with a digit",
        ));
    }
    if config.namespace != "/" && !valid_absolute(&config.namespace) {
        return Err(invalid(
            "namespace",
            &config.namespace,
            "a namespace is '/' or '/'-separated names starting with '/', e.g. /arm",
        ));
    }
    let topics = [
        ("twist_topic", Some(&config.twist_topic)),
        ("features_topic", config.features_topic.as_ref()),
        ("image_topic", config.image_topic.as_ref()),
        ("camera_info_topic", config.camera_info_topic.as_ref()),
    ];
    for (field, topic) in topics {
        if let Some(topic) = topic
            && !valid_absolute(topic)
        {
            return Err(invalid(
                field,
                topic,
                "a topic here is absolute: '/'-separated names starting with '/', e.g. /servo_node/delta_twist_cmds",
            ));
        }
    }
    if config.features_topic.as_ref() == Some(&config.twist_topic) {
        return Err(invalid(
            "features_topic",
            &config.twist_topic,
            "the features topic cannot be the twist topic",
        ));
    }
    if config.image_topic.as_ref() == Some(&config.twist_topic) {
        return Err(invalid(
            "image_topic",
            &config.twist_topic,
            "the image topic cannot be the twist topic",
        ));
    }
    if config.camera_info_topic.as_ref() == Some(&config.twist_topic) {
        return Err(invalid(
            "camera_info_topic",
            &config.twist_topic,
            "the camera info topic cannot be the twist topic",
        ));
    }
    if config.compressed && config.image_topic.is_none() {
        return Err(invalid(
            "compressed",
            "true",
            "`compressed` says what `image_topic` carries; give the topic",
        ));
    }
    let frame_ids = [
        ("frame_id", Some(&config.frame_id)),
        ("tool_frame_id", config.tool_frame_id.as_ref()),
        ("base_frame_id", config.base_frame_id.as_ref()),
    ];
    for (field, id) in frame_ids {
        if let Some(id) = id
            && (id.is_empty() || id.len() > super::cdr::MAX_FRAME_ID || id.contains('\0'))
        {
            return Err(invalid(
                field,
                id,
                "a frame id is 1 to 1024 bytes without NUL",
            ));
        }
    }
    Ok(())
}
