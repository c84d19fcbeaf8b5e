//! The ROS 2 side of the zenoh door: a session configured with `ros2` is a ROS 2 node on
//! rmw_zenoh's own keys, with no bridge (docs/ros2.md; the wire is `proto::ros2`).
//!
//! For each such session the door declares the node's liveliness token, a publisher of
//! `TwistStamped` on the twist topic and its token, and, with a features topic, a
//! subscription to `PolygonStamped` and its token; all go when the session is deleted or
//! stops being a node. Every result on the session's twist key also goes out on the twist
//! topic, a refusal as a zero twist, stamped with the measurement's `stamp_ns` when it carried
//! one (a `PolygonStamped` always does) and the service's clock otherwise.
//!
//! With an image topic, a subscription to `sensor_msgs/msg/Image` (or `CompressedImage`)
//! and its token too: each sample is a camera frame, handed to the frame threads as a frame
//! from the image key is, numbered by its attachment and stamped with its header's stamp
//! (which the twist it brings carries). A sample that is not one, or whose pixels are not
//! mono8, rgb8 or bgr8 (16-bit encodings, Bayer, YUV), is refused as a bad image.
//!
//! With a camera info topic, a subscription to `sensor_msgs/msg/CameraInfo` and its token:
//! a calibration that differs from the session's camera replaces it (`Engine::set_camera`);
//! one that cannot be a camera is counted and logged, and changes nothing.
//!
//! A `PolygonStamped` sample is a measurement: its points' `x, y` in pixels (both NaN for a
//! point out of view), `z` the depth or 0 when unknown, its seq the sequence number of
//! rmw_zenoh's attachment (so that a lost sample is a gap) and its stamp the header's. A
//! sample that is not one is refused like any measurement (a zero twist out), counted, and
//! logged at most once a second.

use std::sync::atomic::{AtomicI64, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Weak};
use std::time::SystemTime;

use dashmap::DashMap;
use proto::compact::Reply;
use proto::frame::{FrameHeader, ImageEncoding};
use proto::ros2::camera_info::CameraInfo;
use proto::ros2::graph::{self, Endpoint, NodeId, Qos, Reliability};
use proto::ros2::image::{CompressedImage, Image};
use proto::ros2::{Attachment, PolygonStamped, Time, cdr};
use proto::{ErrorCode, ErrorDetail, Measurement, Ros2Config, Twist};
use zenoh::Wait;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;

use crate::engine::Engine;
use crate::error::ServiceError;
use crate::frames::{Frame, Frames, MAX_FRAME_BYTES};
use crate::log_gate::LogGate;
use crate::metrics::Metrics;

/// A twist is a command: only the latest matters.
const TWIST_QOS: Qos = Qos {
    reliability: Reliability::Reliable,
    depth: 1,
};

/// Best effort takes samples from publishers of either reliability.
const FEATURES_QOS: Qos = Qos {
    reliability: Reliability::BestEffort,
    depth: 1,
};

/// The ROS 2 nodes of the door's sessions.
pub(super) struct Ros2Nodes {
    session: zenoh::Session,
    zid: String,
    express: bool,
    /// Node and entity numbers, unique within the door's zenoh session as rmw_zenoh's are
    /// within a context.
    next_id: AtomicU64,
    nodes: DashMap<String, Arc<Node>>,
    /// `nodes.len()`, read without a lock: most services have no node, and a step of theirs
    /// should not look for one.
    count: AtomicUsize,
    refusals: Arc<Refusals>,
    /// Weak: the frame threads hold the engine, whose outbox the door follows with these
    /// nodes; only the image subscriptions' callbacks hold the threads.
    frames: Weak<Frames>,
}

/// Refusals on features and image topics: counted, and logged at most once a second.
struct Refusals {
    metrics: Arc<Metrics>,
    gate: LogGate,
}

impl Refusals {
    fn refused(&self, id: &str, error: &ErrorDetail) {
        let count = self.metrics.count_ros2_refused();
        if self.gate.admit() {
            tracing::warn!(
                session = %id, refused_so_far = count, error = %error.message,
                "ROS 2 sample refused (further refusals within 1 s are only counted)"
            );
        }
    }
}

/// What the door declares for one session's node.
struct Node {
    config: Ros2Config,
    /// The twists' `frame_id`: the one of `config` for the session's twist frame.
    frame_id: String,
    publisher: Publisher<'static>,
    gid: [u8; 16],
    sequence: AtomicI64,
    tokens: Vec<LivelinessToken>,
    features: Option<Subscriber<()>>,
    images: Option<Subscriber<()>>,
    camera_info: Option<Subscriber<()>>,
}

fn now_nanos() -> i64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos().min(i64::MAX as u128) as i64)
}

impl Ros2Nodes {
    pub(super) fn new(
        session: zenoh::Session,
        express: bool,
        metrics: Arc<Metrics>,
        frames: &Arc<Frames>,
    ) -> Self {
        Self {
            frames: Arc::downgrade(frames),
            zid: session.zid().to_string(),
            session,
            express,
            next_id: AtomicU64::new(0),
            nodes: DashMap::new(),
            count: AtomicUsize::new(0),
            refusals: Arc::new(Refusals {
                metrics,
                gate: LogGate::per_second(),
            }),
        }
    }

    pub(super) fn len(&self) -> usize {
        self.count.load(Ordering::Relaxed)
    }

    /// Publishes `twist` on the session's twist topic, if the session is a node.
    pub(super) fn publish(&self, id: &str, twist: &Twist, stamp: Option<Time>) {
        if self.len() == 0 {
            return;
        }
        // The shard's read lock is held only for the clone of the `Arc`.
        let Some(node) = self.nodes.get(id).map(|n| n.value().clone()) else {
            return;
        };
        let published = now_nanos();
        let stamp = stamp.unwrap_or_else(|| Time::from_nanos(published));
        let mut bytes = Vec::with_capacity(4 + 12 + node.frame_id.len() + 8 + 48);
        cdr::encode_twist(stamp, &node.frame_id, twist, &mut bytes);
        let attachment = Attachment {
            sequence_number: node.sequence.fetch_add(1, Ordering::Relaxed) + 1,
            source_timestamp: published,
            source_gid: node.gid,
        };
        match node
            .publisher
            .put(bytes)
            .attachment(attachment.encode().to_vec())
            .wait()
        {
            Ok(()) => self.refusals.metrics.count_ros2_twist(),
            Err(e) => tracing::warn!(session = %id, error = %e, "ROS 2 twist not sent"),
        }
    }

    /// Makes the session's node what the engine's configuration of it says now (none for a
    /// deleted session): asked in any order and any number of times, the nodes end up as the
    /// sessions are.
    pub(super) async fn follow(&self, id: &str, engine: &Arc<Engine>) {
        let wanted = engine
            .config_of(id, |c| {
                let ros2 = c.ros2.clone()?;
                // Checked when the session was configured: the frame's id is there.
                let frame_id = ros2.frame_id_for(c.twist_frame)?.to_string();
                Some((ros2, frame_id))
            })
            .flatten();
        let current = self
            .nodes
            .get(id)
            .map(|n| (n.config.clone(), n.frame_id.clone()));
        if current == wanted {
            return;
        }
        if current.is_some() {
            self.remove(id).await;
        }
        if let Some((config, frame_id)) = wanted {
            match self.declare(id, config, frame_id, engine).await {
                Ok(node) => {
                    tracing::info!(session = %id, node = %node.config.node, "ROS 2 node declared");
                    self.nodes.insert(id.to_string(), Arc::new(node));
                    self.count.fetch_add(1, Ordering::Relaxed);
                }
                Err(e) => {
                    tracing::warn!(session = %id, error = %e, "cannot declare the ROS 2 node")
                }
            }
        }
        self.refusals.metrics.set_ros2_nodes(self.len());
    }

    /// A subscription of the node `entity` names (the node, the entity's number, the
    /// message type) to `topic`, as a camera driver publishes (FEATURES_QOS): its rmw_zenoh
    /// liveliness token goes into `tokens`, `on` gets each sample.
    async fn subscribe(
        &self,
        config: &Ros2Config,
        (who, entity, ty): (NodeId<'_>, u64, graph::MessageType),
        topic: &str,
        tokens: &mut Vec<String>,
        on: impl Fn(Sample) + Send + Sync + 'static,
    ) -> zenoh::Result<Subscriber<()>> {
        tokens.push(graph::endpoint_token(
            config,
            who,
            entity,
            Endpoint::Subscription,
            topic,
            ty,
            FEATURES_QOS,
        ));
        let key = graph::data_key(config.domain_id, config.distro, topic, ty);
        self.session.declare_subscriber(key).callback(on).await
    }

    async fn declare(
        &self,
        id: &str,
        config: Ros2Config,
        frame_id: String,
        engine: &Arc<Engine>,
    ) -> zenoh::Result<Node> {
        let first = self.next_id.fetch_add(5, Ordering::Relaxed);
        let who = NodeId {
            zid: &self.zid,
            node: first,
        };
        let (domain, distro) = (config.domain_id, config.distro);
        let twist_key = graph::data_key(domain, distro, &config.twist_topic, graph::TWIST_STAMPED);
        let publisher = self
            .session
            .declare_publisher(twist_key)
            .priority(Priority::RealTime)
            .express(self.express)
            .congestion_control(CongestionControl::Drop)
            .await?;
        let publisher_token = graph::endpoint_token(
            &config,
            who,
            first + 1,
            Endpoint::Publisher,
            &config.twist_topic,
            graph::TWIST_STAMPED,
            TWIST_QOS,
        );
        let gid = graph::gid(&publisher_token);
        let mut tokens = vec![graph::node_token(&config, who), publisher_token];
        let features = match &config.features_topic {
            Some(topic) => {
                let (engine, refusals, session) =
                    (engine.clone(), self.refusals.clone(), id.to_string());
                let on = move |sample: Sample| on_features(&engine, &refusals, &session, &sample);
                let entity = (who, first + 2, graph::POLYGON_STAMPED);
                Some(
                    self.subscribe(&config, entity, topic, &mut tokens, on)
                        .await?,
                )
            }
            None => None,
        };
        let images = match &config.image_topic {
            Some(topic) => {
                let ty = if config.compressed {
                    graph::COMPRESSED_IMAGE
                } else {
                    graph::IMAGE
                };
                let frames = self.frames.upgrade().ok_or("the service is stopping")?;
                let (engine, refusals, session) =
                    (engine.clone(), self.refusals.clone(), id.to_string());
                let compressed = config.compressed;
                let on = move |sample: Sample| {
                    on_image(&engine, &frames, &refusals, &session, &sample, compressed)
                };
                let entity = (who, first + 3, ty);
                Some(
                    self.subscribe(&config, entity, topic, &mut tokens, on)
                        .await?,
                )
            }
            None => None,
        };
        let camera_info = match &config.camera_info_topic {
            Some(topic) => {
                let (engine, refusals, session) =
                    (engine.clone(), self.refusals.clone(), id.to_string());
                let on =
                    move |sample: Sample| on_camera_info(&engine, &refusals, &session, &sample);
                let entity = (who, first + 4, graph::CAMERA_INFO);
                Some(
                    self.subscribe(&config, entity, topic, &mut tokens, on)
                        .await?,
                )
            }
            None => None,
        };
        let mut declared = Vec::with_capacity(tokens.len());
        for token in tokens {
            declared.push(self.session.liveliness().declare_token(token).await?);
        }
        Ok(Node {
            config,
            frame_id,
            publisher,
            gid,
            sequence: AtomicI64::new(0),
            tokens: declared,
            features,
            images,
            camera_info,
        })
    }

    /// Undeclares the session's node, if it is one.
    pub(super) async fn remove(&self, id: &str) {
        let Some((_, node)) = self.nodes.remove(id) else {
            return;
        };
        self.count.fetch_sub(1, Ordering::Relaxed);
        // A publish in flight holds the node for microseconds; if one does, dropping the
        // last reference undeclares everything all the same, without waiting.
        let Some(node) = Arc::into_inner(node) else {
            return;
        };
        for token in node.tokens {
            if let Err(e) = token.undeclare().await {
                tracing::warn!(session = %id, error = %e, "cannot undeclare a ROS 2 token");
            }
        }
        for subscriber in [node.features, node.images, node.camera_info]
            .into_iter()
            .flatten()
        {
            let _ = subscriber.undeclare().await;
        }
        let _ = node.publisher.undeclare().await;
        tracing::info!(session = %id, "ROS 2 node undeclared");
    }
}

/// A refused sample: the sequence number it had, if it could be read, and why.
type Refused = (Option<u64>, ErrorDetail);

/// The sample's sequence number, from rmw_zenoh's attachment.
fn sequence(sample: &Sample) -> Result<u64, Refused> {
    let invalid = |message: String| (None, ErrorDetail::new(ErrorCode::InvalidInput, message));
    let attachment = sample
        .attachment()
        .ok_or_else(|| "no rmw_zenoh attachment on the sample".to_string())
        .and_then(|a| Attachment::decode(&a.to_bytes()).map_err(|e| e.to_string()))
        .map_err(invalid)?;
    u64::try_from(attachment.sequence_number)
        .map_err(|_| invalid("a negative sequence number in the attachment".into()))
}

/// The measurement a `PolygonStamped` sample carries, numbered by its attachment.
fn measurement(sample: &Sample) -> Result<Measurement, Refused> {
    let invalid = |seq, message: String| (seq, ErrorDetail::new(ErrorCode::InvalidInput, message));
    let seq = sequence(sample)?;
    let bytes = sample.payload().to_bytes();
    crate::payload::bounded(&bytes).map_err(|e| (Some(seq), e.detail()))?;
    let polygon = PolygonStamped::decode(&bytes).map_err(|e| {
        invalid(
            Some(seq),
            format!("not a geometry_msgs/msg/PolygonStamped: {e}"),
        )
    })?;
    let points = polygon
        .points
        .iter()
        .map(|&[x, y, _]| (!(x.is_nan() && y.is_nan())).then_some([x as f64, y as f64]))
        .collect();
    let depths = polygon.points.iter().any(|p| p[2] != 0.0).then(|| {
        polygon
            .points
            .iter()
            .map(|p| (p[2] != 0.0).then_some(p[2] as f64))
            .collect()
    });
    Ok(Measurement {
        seq,
        points,
        depths,
        velocity: None,
        stamp_ns: Some(polygon.stamp.as_nanos()),
        depth_priors: None,
        tool_pose: None,
    })
}

/// Steps the session with a `PolygonStamped` sample; its outcome goes out through the
/// engine's outbox, on both twist keys.
fn on_features(engine: &Engine, refusals: &Refusals, id: &str, sample: &Sample) {
    let error = match measurement(sample) {
        Ok(m) => match engine.step(id, &m) {
            Ok(_) => return,
            Err(e) => e.detail(),
        },
        Err((seq, error)) => {
            engine.refuse_unread(id, seq, error.clone(), Reply::Json);
            error
        }
    };
    refusals.refused(id, &error);
}

/// The camera frame an `Image` (or, `compressed`, a `CompressedImage`) sample carries,
/// numbered by its attachment; the pixels stay in the one copy out of zenoh's buffers.
fn frame(sample: &Sample, compressed: bool) -> Result<Frame, Refused> {
    let seq = sequence(sample)?;
    let payload = sample.payload();
    if payload.len() > MAX_FRAME_BYTES {
        let e = ServiceError::TooLarge {
            size: payload.len(),
            max: MAX_FRAME_BYTES,
        };
        return Err((Some(seq), e.detail()));
    }
    let bad = |message: String| (Some(seq), ServiceError::BadImage(message).detail());
    let bytes = bytes::Bytes::from(payload.to_bytes().into_owned());
    let (mut header, stamp, data) = if compressed {
        let m = CompressedImage::decode(&bytes)
            .map_err(|e| bad(format!("not a sensor_msgs/msg/CompressedImage: {e}")))?;
        // image_transport writes "<encoding>; <format> compressed <encoding>".
        let encoding = if m.format.contains("jpeg") {
            ImageEncoding::Jpeg
        } else if m.format.contains("png") {
            ImageEncoding::Png
        } else {
            return Err(bad(format!(
                "a CompressedImage in format {:?}: jpeg and png are read",
                m.format
            )));
        };
        (FrameHeader::file(seq, encoding), m.stamp, m.data)
    } else {
        let m =
            Image::decode(&bytes).map_err(|e| bad(format!("not a sensor_msgs/msg/Image: {e}")))?;
        let encoding = match m.encoding {
            "mono8" => ImageEncoding::Mono8,
            "rgb8" => ImageEncoding::Rgb8,
            "bgr8" => ImageEncoding::Bgr8,
            other => {
                return Err(bad(format!(
                    "an Image in encoding {other:?}: mono8, rgb8 and bgr8 are read \
                     (not 16-bit, Bayer or YUV encodings)"
                )));
            }
        };
        let header = FrameHeader {
            stride: m.step,
            ..FrameHeader::raw(seq, encoding, m.width, m.height)
        };
        (header, m.stamp, m.data)
    };
    header.stamp_ns = Some(stamp.as_nanos());
    let image = bytes.slice_ref(data);
    Ok(Frame { header, image })
}

/// Hands a camera driver's sample to the frame threads; a sample that is not a frame is
/// refused here, one whose image cannot be read there, each with a zero twist.
fn on_image(
    engine: &Engine,
    frames: &Frames,
    refusals: &Refusals,
    id: &str,
    sample: &Sample,
    compressed: bool,
) {
    let (seq, error) = match frame(sample, compressed) {
        Ok(f) => {
            let seq = f.header.seq;
            match frames.submit(id, f, None) {
                Ok(()) => return,
                Err(e) => (Some(seq), e.detail()),
            }
        }
        Err(refused) => refused,
    };
    engine.refuse_unread(id, seq, error.clone(), Reply::Json);
    refusals.refused(id, &error);
}

/// Makes a driver's calibration the session's camera when it differs from it. Drivers
/// publish it with every frame: one that says what the session has changes nothing. One
/// that cannot be a camera is counted and logged, and the session keeps its camera.
fn on_camera_info(engine: &Engine, refusals: &Refusals, id: &str, sample: &Sample) {
    let bytes = sample.payload().to_bytes();
    let camera = crate::payload::bounded(&bytes)
        .map_err(|e| e.detail())
        .and_then(|b| {
            CameraInfo::decode(b).map_err(|e| {
                ErrorDetail::new(
                    ErrorCode::InvalidInput,
                    format!("not a sensor_msgs/msg/CameraInfo: {e}"),
                )
            })
        })
        .and_then(|info| {
            info.camera()
                .map_err(|e| ErrorDetail::new(ErrorCode::InvalidInput, format!("CameraInfo: {e}")))
        });
    let outcome = camera.and_then(|c| engine.set_camera(id, c).map_err(|e| e.detail()));
    if let Err(error) = outcome {
        refusals.refused(id, &error);
    }
}
