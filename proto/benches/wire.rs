//! What encoding costs per message on the zenoh door: a 12-point measurement and its step
//! result, in JSON and in the compact forms, each encoded and decoded, and the result
//! decoded as the robot's `StepReply`; and the ROS 2 forms: the twist as a `TwistStamped`
//! and the measurement read from a `PolygonStamped`.
//!
//! `cargo bench -p servo-proto --bench wire`

use criterion::{Criterion, criterion_group, criterion_main};
use servo_proto::*;
use std::hint::black_box;

/// Pixel coordinates with all the digits an f64 has, as a camera pipeline's would.
fn measurement() -> Measurement {
    Measurement {
        seq: 123_456,
        points: (0..12)
            .map(|i| {
                let a = i as f64 * std::f64::consts::TAU / 12.0;
                Some([320.0 + 155.3 * a.cos(), 240.0 + 151.7 * a.sin()])
            })
            .collect(),
        depths: None,
        velocity: None,
        stamp_ns: None,
        depth_priors: None,
        tool_pose: None,
    }
}

fn result() -> StepResult {
    let json = serde_json::json!({
        "session": "r1234", "seq": 123_456, "status": "tracking",
        "twist": {"linear": [0.012_345_678_901_234_5, -0.003_141_592_653_589_793, 0.021_7], "angular": [0.001_234_567_890_123_4, -0.000_987_654_321_098_7, 0.045_6]},
        "image_error": {"norm_px": 10.882_796_185_405_3, "rms_px": 3.276_438_914_520_147},
        "lyapunov": 118.434_343_434_343_43, "lyapunov_decreased": true,
        "condition_number": 12.345_678_901_234_56, "min_singular_value": 0.123_456_789_012_345_6,
        "slowdown": 1.0, "saturated": false, "visible_points": 12,
        "estimator": "updated",
        "depths": (0..12).map(|i| 0.4 + 0.013_717_421_124_828_53 * i as f64).collect::<Vec<_>>(),
    });
    serde_json::from_value(json).expect("a step result")
}

fn wire(c: &mut Criterion) {
    let (m, r) = (measurement(), result());
    let (mb, rb) = (
        serde_json::to_vec(&m).unwrap(),
        serde_json::to_vec(&r).unwrap(),
    );
    c.bench_function("measurement/encode", |b| {
        b.iter(|| serde_json::to_vec(black_box(&m)).unwrap())
    });
    c.bench_function("measurement/decode", |b| {
        b.iter(|| serde_json::from_slice::<Measurement>(black_box(&mb)).unwrap())
    });
    let compact = m.to_compact(compact::Reply::Compact).unwrap();
    c.bench_function("measurement/encode_compact", |b| {
        b.iter(|| black_box(&m).to_compact(compact::Reply::Compact).unwrap())
    });
    c.bench_function("measurement/decode_compact", |b| {
        b.iter(|| Measurement::from_compact(black_box(&compact)).unwrap())
    });
    c.bench_function("result/encode", |b| {
        b.iter(|| serde_json::to_vec(black_box(&r)).unwrap())
    });
    c.bench_function("result/decode", |b| {
        b.iter(|| serde_json::from_slice::<StepResult>(black_box(&rb)).unwrap())
    });
    c.bench_function("result/decode_as_reply", |b| {
        b.iter(|| serde_json::from_slice::<StepReply>(black_box(&rb)).unwrap())
    });
    let compact_result = r.to_compact().unwrap();
    c.bench_function("result/encode_compact", |b| {
        b.iter(|| black_box(&r).to_compact().unwrap())
    });
    c.bench_function("result/decode_compact", |b| {
        b.iter(|| StepResult::from_compact(black_box(&compact_result)).unwrap())
    });
    c.bench_function("result/decode_compact_as_reply", |b| {
        b.iter(|| StepReply::from_compact(black_box(&compact_result)).unwrap())
    });
    let stamp = ros2::Time::from_nanos(1_765_000_000_123_456_789);
    c.bench_function("ros2/encode_twist_stamped", |b| {
        b.iter(|| {
            let mut out = Vec::with_capacity(128);
            ros2::cdr::encode_twist(
                stamp,
                "camera_color_optical_frame",
                black_box(&r.twist),
                &mut out,
            );
            out
        })
    });
    let polygon = ros2::PolygonStamped {
        stamp,
        frame_id: "camera_color_optical_frame".into(),
        points: m
            .points
            .iter()
            .flatten()
            .map(|p| [p[0] as f32, p[1] as f32, 0.0])
            .collect(),
    };
    let mut polygon_bytes = Vec::new();
    polygon.encode(&mut polygon_bytes);
    c.bench_function("ros2/decode_polygon_stamped", |b| {
        b.iter(|| ros2::PolygonStamped::decode(black_box(&polygon_bytes)).unwrap())
    });
    let attachment = ros2::Attachment {
        sequence_number: 1,
        source_timestamp: 2,
        source_gid: [3; 16],
    };
    c.bench_function("ros2/attachment_encode", |b| {
        b.iter(|| black_box(&attachment).encode())
    });
}

criterion_group!(benches, wire);
criterion_main!(benches);
