//! One control step (`ServoLaw::step`) for n = 4, 12 and 64 points, for each law, with the
//! estimators behind the `Estimator` enum as a session holds them.
//!
//! Each iteration is a full step on a live state: validation, conversion, errors, the
//! adaptive update (estimate update included), `G^T G`, the conditioning, the solve and the
//! limits. The measurement alternates between two nearby frames so that the adaptive law
//! always sees translation and updates every estimate.
//!
//! `cargo bench -p servo-server --bench control_step`

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use servo_law::*;
use std::hint::black_box;

fn frame(n: usize, shift: f64) -> Vec<Option<PixelPoint>> {
    let k = intrinsics();
    (0..n)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / n as f64;
            let r = if i % 2 == 0 { 0.08 } else { 0.05 };
            let z = 0.4 + 0.05 * ((i % 3) as f64 - 1.0) - shift;
            k.project([r * a.cos() + shift, r * a.sin(), z])
        })
        .collect()
}

fn intrinsics() -> Intrinsics {
    Intrinsics::new(800.0, 800.0, 320.0, 240.0).unwrap()
}

fn law(kind: Law) -> ServoLaw {
    ServoLaw::new(ServoConfig {
        singularity: SingularityThresholds {
            slow: 1e4,
            halt: 1e6,
        },
        convergence_tolerance: 0.01,
        ..ServoConfig::new(intrinsics(), kind)
    })
    .unwrap()
}

fn bench_step(c: &mut Criterion) {
    let laws = [
        ("known_depth", Law::KnownDepth),
        (
            "adaptive",
            Law::Adaptive {
                difference: Displacement::Forward,
            },
        ),
        (
            "fixed_depth",
            Law::FixedDepth {
                depth: 0.4,
                at: EvaluatedAt::Current,
            },
        ),
        ("observer", Law::Observer),
    ];
    let mut group = c.benchmark_group("control_step");
    for (name, kind) in laws {
        for n in [4usize, 12, 64] {
            let law = law(kind);
            // The estimators as a session holds them, behind `Estimator`.
            let estimator = match kind {
                Law::Adaptive { .. } => {
                    let cfg = AdaptationConfig {
                        freeze_below: 1e-4,
                        min_flow: 1e-6,
                        z_max: 5.0,
                        ..AdaptationConfig::default()
                    };
                    let e = NonlinearDepthAdaptation::new(cfg, &vec![0.2; n]).unwrap();
                    Some(Estimator::Adaptation(e))
                }
                Law::Observer => {
                    let e =
                        DepthObserver::new(ObserverConfig::default(), &vec![0.2; n], &vec![0.2; n])
                            .unwrap();
                    Some(Estimator::Observer(e))
                }
                _ => None,
            };
            let mut state = ServoState::new(&law, n, estimator).unwrap();
            let goal: Vec<PixelPoint> = frame(n, 0.03).into_iter().map(Option::unwrap).collect();
            law.set_desired(&mut state, &goal).unwrap();
            let frames = [frame(n, 0.0), frame(n, 0.002)];
            let depths: Vec<Option<f64>> = vec![Some(0.4); n];
            let mut sequence = 0u64;
            group.bench_with_input(BenchmarkId::new(name, n), &n, |b, _| {
                b.iter(|| {
                    sequence += 1;
                    let m = Observation {
                        sequence,
                        points: &frames[(sequence & 1) as usize],
                        depths: Some(&depths),
                        velocity: None,
                    };
                    black_box(law.step(&mut state, black_box(&m)).unwrap())
                })
            });
        }
    }
    group.finish();
}

/// The parts of a step, to see where its time goes.
fn bench_parts(c: &mut Criterion) {
    use servo_law::interaction_matrix::{NormalEquationsBuilder, point_rows};
    use servo_law::pseudo_inverse::{conditioning, pseudo_inverse_times};
    let k = intrinsics();
    let points: Vec<ImagePoint> = frame(12, 0.0)
        .into_iter()
        .map(|p| k.to_image_plane(p.unwrap()))
        .collect();
    let mut group = c.benchmark_group("control_parts");
    group.bench_function("normal_equations/12", |b| {
        b.iter(|| {
            let mut ne = NormalEquationsBuilder::new();
            for p in black_box(&points) {
                ne.add_point(&point_rows(*p, 2.5, 800.0), [3.0, -2.0]);
            }
            black_box(ne.finish())
        })
    });
    let mut ne = NormalEquationsBuilder::new();
    for p in &points {
        ne.add_point(&point_rows(*p, 2.5, 800.0), [3.0, -2.0]);
    }
    let ne = ne.finish();
    group.bench_function("conditioning", |b| {
        b.iter(|| black_box(conditioning(black_box(&ne.gram), 0.08)))
    });
    group.bench_function("ldl_solve", |b| {
        b.iter(|| black_box(pseudo_inverse_times(black_box(&ne), 0.08)))
    });
    group.finish();
}

criterion_group!(benches, bench_step, bench_parts);
criterion_main!(benches);
