//! The compact encodings against arbitrary values and damaged bytes: whatever is encoded
//! comes back bit for bit, and no byte string makes a reader panic or the two result
//! readers disagree.

use proptest::prelude::*;
use servo_proto::compact::{CompactError, Reply};
use servo_proto::*;

/// Any f64 at all, NaNs with any payload and both zeros among them.
fn any_f64() -> impl Strategy<Value = f64> {
    any::<u64>().prop_map(f64::from_bits)
}

/// What a compact reader gives back for a depth: NaN is "unknown".
fn depth_bits(d: &Option<f64>) -> Option<u64> {
    d.filter(|d| !d.is_nan()).map(f64::to_bits)
}

fn point() -> impl Strategy<Value = Option<[f64; 2]>> {
    prop::option::of([any_f64(), any_f64()])
        // Both NaN is how the layout says "out of view".
        .prop_map(|p| p.filter(|[u, v]| !(u.is_nan() && v.is_nan())))
}

fn measurement() -> impl Strategy<Value = (Measurement, Reply)> {
    (0usize..40).prop_flat_map(|n| {
        (
            any::<u64>(),
            prop::collection::vec(point(), n),
            prop::option::of(prop::collection::vec(prop::option::of(any_f64()), n)),
            any::<bool>(),
            prop::option::of(prop::array::uniform6(any_f64())),
            prop::option::of(any::<i64>()),
        )
            .prop_map(|(seq, points, depths, compact, velocity, stamp_ns)| {
                let reply = if compact { Reply::Compact } else { Reply::Json };
                (
                    Measurement {
                        seq,
                        points,
                        depths,
                        velocity: velocity.map(|v| Twist {
                            linear: [v[0], v[1], v[2]],
                            angular: [v[3], v[4], v[5]],
                        }),
                        stamp_ns,
                        depth_priors: None,
                        tool_pose: None,
                    },
                    reply,
                )
            })
    })
}

fn text(max: usize) -> impl Strategy<Value = String> {
    prop::collection::vec(any::<char>(), 0..max)
        .prop_map(|chars| chars.into_iter().collect::<String>())
}

fn step_result() -> impl Strategy<Value = StepResult> {
    (
        (
            "[a-zA-Z0-9._-]{1,64}",
            prop::option::of(any::<u64>()),
            0usize..StepStatus::ALL.len(),
            (0usize..4, 0usize..TwistFrame::ALL.len()),
            prop::array::uniform6(any_f64()),
            prop::array::uniform6(any_f64()),
        ),
        (
            prop::option::of(any::<bool>()),
            prop::option::of(any_f64()),
            (any::<bool>(), any::<bool>()),
            0usize..=256,
            prop::collection::vec(prop::option::of(any_f64()), 0..40),
            prop::option::of((prop::sample::select(ErrorCode::ALL.to_vec()), text(200))),
            any::<bool>(),
        ),
    )
        .prop_map(
            |(
                (session, seq, status, (estimator, frame), twist, floats),
                (decreased, condition, (saturated, shaped), visible, depths, error, with_std),
            )| StepResult {
                depth_std: with_std.then(|| depths.iter().map(|d| d.map(|d| d * 0.5)).collect()),
                session,
                seq,
                status: StepStatus::ALL[status],
                twist: Twist {
                    linear: [twist[0], twist[1], twist[2]],
                    angular: [twist[3], twist[4], twist[5]],
                },
                frame: TwistFrame::ALL[frame],
                image_error: Some(ImageError {
                    norm_px: floats[0],
                    rms_px: floats[1],
                })
                .filter(|_| visible > 0),
                lyapunov: Some(floats[2]).filter(|_| visible > 0),
                lyapunov_decreased: decreased,
                condition_number: condition,
                min_singular_value: floats[3],
                slowdown: floats[4],
                saturated,
                shaped,
                visible_points: visible,
                estimator: EstimatorStatus::ALL[estimator],
                depths,
                error: error.map(|(code, message)| ErrorDetail { code, message }),
                detections: None,
            },
        )
}

fn twist_bits(t: &Twist) -> [u64; 6] {
    let mut out = [0; 6];
    for (o, x) in out.iter_mut().zip(t.linear.iter().chain(&t.angular)) {
        *o = x.to_bits();
    }
    out
}

/// Every float of a result as bits, each optional one with its presence.
fn result_bits(r: &StepResult) -> (Vec<u64>, Option<u64>, Vec<Option<u64>>) {
    let mut floats = twist_bits(&r.twist).to_vec();
    floats.extend([r.min_singular_value, r.slowdown].map(f64::to_bits));
    // What a compact reader gives back: NaN is "absent".
    let rms = r.image_error.map(|e| e.rms_px).filter(|v| !v.is_nan());
    let norm = rms.and(r.image_error.map(|e| e.norm_px));
    let lyapunov = r.lyapunov.filter(|v| !v.is_nan());
    floats.extend([norm, rms, lyapunov].map(|v| v.map_or(u64::MAX, f64::to_bits)));
    (
        floats,
        r.condition_number.map(f64::to_bits),
        r.depths.iter().map(depth_bits).collect(),
    )
}

/// A valid encoding, then damage: bytes overwritten, and the end cut or extended.
fn damaged(valid: Vec<u8>) -> impl Strategy<Value = Vec<u8>> {
    let len = valid.len();
    (
        prop::collection::vec((0..len, any::<u8>()), 0..4),
        prop_oneof![
            Just(None),
            (0..len).prop_map(Some),
            (len + 1..len + 40).prop_map(Some)
        ],
    )
        .prop_map(move |(writes, end)| {
            let mut bytes = valid.clone();
            for (at, value) in writes {
                bytes[at] = value;
            }
            if let Some(end) = end {
                bytes.resize(end, 0xa5);
            }
            bytes
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn any_measurement_comes_back_bit_for_bit((m, reply) in measurement()) {
        let bytes = m.to_compact(reply).unwrap();
        let (back, back_reply) = Measurement::from_compact(&bytes).unwrap();
        prop_assert_eq!(back_reply, reply);
        prop_assert_eq!(back.seq, m.seq);
        let points = |m: &Measurement| -> Vec<Option<[u64; 2]>> {
            m.points.iter().map(|p| p.map(|p| p.map(f64::to_bits))).collect()
        };
        prop_assert_eq!(points(&back), points(&m));
        let depths = |m: &Measurement| {
            m.depths.as_ref().map(|d| d.iter().map(depth_bits).collect::<Vec<_>>())
        };
        prop_assert_eq!(depths(&back), depths(&m));
        let velocity = |m: &Measurement| {
            m.velocity.map(|v| v.linear.iter().chain(&v.angular).map(|x| x.to_bits()).collect::<Vec<_>>())
        };
        prop_assert_eq!(velocity(&back), velocity(&m));
        prop_assert_eq!(back.stamp_ns, m.stamp_ns);
    }

    #[test]
    fn any_result_comes_back_bit_for_bit_and_as_its_reply(r in step_result()) {
        let bytes = r.to_compact().unwrap();
        let back = StepResult::from_compact(&bytes).unwrap();
        prop_assert_eq!(result_bits(&back), result_bits(&r));
        prop_assert_eq!(&back.session, &r.session);
        prop_assert_eq!(
            (back.seq, back.status, back.estimator, back.lyapunov_decreased),
            (r.seq, r.status, r.estimator, r.lyapunov_decreased)
        );
        prop_assert_eq!(
            (back.saturated, back.shaped, back.visible_points, &back.error),
            (r.saturated, r.shaped, r.visible_points, &r.error)
        );
        let reply = StepReply::from_compact(&bytes).unwrap();
        prop_assert_eq!((reply.seq, reply.status, &reply.error), (r.seq, r.status, &r.error));
        prop_assert_eq!(twist_bits(&reply.twist), twist_bits(&r.twist));
    }

    #[test]
    fn damaged_results_are_read_or_refused_alike_and_never_panic(
        bytes in step_result().prop_flat_map(|r| damaged(r.to_compact().unwrap())),
    ) {
        let full = StepResult::from_compact(&bytes);
        let reply = StepReply::from_compact(&bytes);
        prop_assert_eq!(full.as_ref().err(), reply.as_ref().err());
        if let (Ok(full), Ok(reply)) = (full, reply) {
            prop_assert_eq!((full.seq, full.status, &full.error), (reply.seq, reply.status, &reply.error));
            // What was read encodes again and reads back the same.
            let again = StepResult::from_compact(&full.to_compact().unwrap()).unwrap();
            prop_assert_eq!(result_bits(&again), result_bits(&full));
        }
    }

    #[test]
    fn damaged_measurements_are_read_or_refused_and_never_panic(
        bytes in measurement().prop_flat_map(|(m, reply)| damaged(m.to_compact(reply).unwrap())),
    ) {
        match Measurement::from_compact(&bytes) {
            Ok((m, _)) => {
                let extra = m.depths.as_ref().map_or(0, Vec::len);
                let velocity = if m.velocity.is_some() { 48 } else { 0 };
                let stamp = if m.stamp_ns.is_some() { 8 } else { 0 };
                prop_assert_eq!(bytes.len(), 12 + 16 * m.points.len() + 8 * extra + velocity + stamp);
            }
            Err(e) => prop_assert!(matches!(
                e,
                CompactError::TooShort(_) | CompactError::Flags(_) | CompactError::Length { .. }
            ), "{e}"),
        }
    }
}
