//! What writing one step into a recording costs the recorder thread: the measurement's and
//! the result's JSON, the twist's CDR and three MCAP records (12 points, as servo-bench's
//! fleet). `cargo bench -p servo-record`.

use std::io::{Seek, SeekFrom, Write};

use criterion::{Criterion, criterion_group, criterion_main};
use proto::{Measurement, SessionConfig, StepEvent, StepResult};
use servo_record::Writer;

/// A file that keeps nothing: only the writer's work is measured.
#[derive(Default)]
struct Discard {
    position: u64,
    len: u64,
}

impl Write for Discard {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.position += buf.len() as u64;
        self.len = self.len.max(self.position);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Seek for Discard {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.position = match pos {
            SeekFrom::Start(p) => p,
            SeekFrom::End(d) => self.len.saturating_add_signed(d),
            SeekFrom::Current(d) => self.position.saturating_add_signed(d),
        };
        Ok(self.position)
    }
}

fn event(seq: u64) -> StepEvent {
    let points = (0..12)
        .map(|i| Some([300.0 + 3.7 * i as f64, 200.0 + 1.3 * i as f64]))
        .collect();
    let mut result = StepResult::rejected(
        "arm1",
        Some(seq),
        proto::ErrorDetail::new(proto::ErrorCode::Unknown, ""),
    );
    result.status = proto::StepStatus::Tracking;
    result.error = None;
    result.twist = proto::Twist {
        linear: [0.0121, -0.0063, -0.0014],
        angular: [-0.0125, -0.0242, -0.0010],
    };
    result.depths = (0..12).map(|i| Some(0.3 + 0.01 * i as f64)).collect();
    result.depth_std = Some((0..12).map(|_| Some(0.004)).collect());
    result.visible_points = 12;
    StepEvent {
        received_ns: 1_797_421_337_000_000_000 + seq * 80_000_000,
        interrupted: false,
        measurement: Measurement {
            seq,
            points,
            depths: None,
            velocity: None,
            stamp_ns: None,
            depth_priors: None,
            tool_pose: None,
        },
        result,
    }
}

fn bench(c: &mut Criterion) {
    let config: SessionConfig = serde_json::from_str(
        r#"{"id": "arm1", "camera": {"fx": 800, "fy": 800, "cx": 320, "cy": 240}, "points": 12}"#,
    )
    .unwrap();
    let mut writer = Writer::new(Discard::default(), &config, 0).unwrap();
    let mut e = event(0);
    c.bench_function("record/step", |b| {
        b.iter(|| {
            e.measurement.seq += 1;
            writer.step(&e).unwrap();
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
