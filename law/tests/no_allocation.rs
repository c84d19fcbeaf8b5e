//! The control law allocates nothing per step: a counting global allocator watches 200 steps
//! of each law (after the state was built), for 4, 12 and 64 points.
//!
//! Only the stepping thread is watched: the test harness allocates on its own threads
//! (output capture, bookkeeping) at moments of its choosing.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use servo_law::*;

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    // Const-initialised with no destructor: reading it never allocates.
    static WATCHED: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if WATCHED.try_with(Cell::get).unwrap_or(false) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn frame(n: usize, shift: f64) -> Vec<Option<PixelPoint>> {
    let k = Intrinsics::new(800.0, 800.0, 320.0, 240.0).unwrap();
    (0..n)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / n as f64;
            let r = if i % 2 == 0 { 0.08 } else { 0.05 };
            k.project([
                r * a.cos() + shift,
                r * a.sin(),
                0.4 + 0.05 * ((i % 3) as f64 - 1.0) - shift,
            ])
        })
        .collect()
}

#[test]
fn a_step_allocates_nothing() {
    // The watch sees an allocation when there is one.
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    WATCHED.set(true);
    let boxed = std::hint::black_box(Box::new([0u8; 64]));
    WATCHED.set(false);
    drop(boxed);
    assert_eq!(ALLOCATIONS.load(Ordering::Relaxed) - before, 1);

    let laws = [
        Law::KnownDepth,
        Law::Adaptive {
            difference: Displacement::Forward,
        },
        Law::Adaptive {
            difference: Displacement::Lagged,
        },
        Law::FixedDepth {
            depth: 0.4,
            at: EvaluatedAt::Mean,
        },
        Law::Observer,
    ];
    // With a reduced set of axes and motion shaping too.
    let shaping = MotionShaping {
        acceleration: RateLimit {
            linear: 0.05,
            angular: 0.2,
        },
        jerk: Some(RateLimit {
            linear: 0.5,
            angular: 2.0,
        }),
    };
    let options = [
        (AxisMask::ALL, None),
        (
            AxisMask([true, true, true, false, false, true]),
            Some(shaping),
        ),
    ];
    for (kind, (axes, shaping)) in laws.into_iter().flat_map(|k| options.map(|o| (k, o))) {
        for n in [4usize, 12, 64] {
            let intrinsics = Intrinsics::new(800.0, 800.0, 320.0, 240.0).unwrap();
            let law = ServoLaw::new(ServoConfig {
                singularity: SingularityThresholds {
                    slow: 1e4,
                    halt: 1e6,
                },
                actuation_delay: 0.05,
                filter: Some(LowPass::new(0.3).unwrap()),
                convergence_tolerance: 0.01,
                axes,
                shaping,
                ..ServoConfig::new(intrinsics, kind)
            })
            .unwrap();
            // Behind `Estimator`, as a session holds them.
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
                        DepthObserver::new(ObserverConfig::default(), &vec![0.2; n], &vec![0.2; n]);
                    Some(Estimator::Observer(e.unwrap()))
                }
                _ => None,
            };
            let mut state = ServoState::new(&law, n, estimator).unwrap();
            let goal: Vec<PixelPoint> = frame(n, 0.03).into_iter().map(Option::unwrap).collect();
            law.set_desired(&mut state, &goal).unwrap();
            // Every other frame misses a point (with n = 4 that leaves too few: no update).
            let mut frames = [frame(n, 0.0), frame(n, 0.002)];
            frames[1][1] = None;
            let depths = vec![Some(0.4); n];
            let before = ALLOCATIONS.load(Ordering::Relaxed);
            let mut updated = 0;
            WATCHED.set(true);
            for seq in 0..200u64 {
                let m = Observation {
                    sequence: seq,
                    points: &frames[(seq % 2) as usize],
                    depths: Some(&depths),
                    // Every third sample carries the robot's measured twist.
                    velocity: (seq % 3 == 0).then_some(CameraTwist {
                        linear: nalgebra::Vector3::new(0.01, 0.0, 0.002),
                        angular: nalgebra::Vector3::zeros(),
                    }),
                };
                let out = law.step(&mut state, &m).unwrap();
                updated += usize::from(matches!(out.estimator, EstimatorOutcome::Updated { .. }));
            }
            WATCHED.set(false);
            let allocations = ALLOCATIONS.load(Ordering::Relaxed) - before;
            assert_eq!(
                allocations, 0,
                "{kind:?}, n = {n}: {allocations} allocations in 200 steps"
            );
            if kind.estimates_depth() {
                assert!(
                    updated >= 50,
                    "the estimator really ran ({updated} updates)"
                );
            }
        }
    }
}
