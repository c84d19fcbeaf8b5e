//! The compact layouts byte for byte, as docs/protocol.md's tables give them
//! ("Compact measurements and results"). The expected bytes are written here field by
//! field from those tables, not produced by the encoder, so that a field the encoder and
//! the decoder both move (or swap) fails here. The values are chosen so that no two fields
//! share bytes.

use servo_proto::compact::Reply;
use servo_proto::*;

fn f64s(out: &mut Vec<u8>, values: &[f64]) {
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

#[test]
fn a_measurement_is_laid_out_as_the_protocol_says() {
    let m = Measurement {
        seq: 0x0102_0304_0506_0708,
        points: vec![
            Some([1.5, -2.25]),
            None,
            Some([320.0, 240.0]),
            Some([0.125, 1e3]),
        ],
        depths: Some(vec![Some(0.5), None, Some(0.25), Some(2.0)]),
        velocity: None,
        stamp_ns: None,
        depth_priors: None,
        tool_pose: None,
    };
    let mut expected = Vec::new();
    expected.extend_from_slice(&0x0102_0304_0506_0708u64.to_le_bytes()); // 0: seq
    expected.extend_from_slice(&4u16.to_le_bytes()); // 8: n
    expected.push(0b11); // 10: flags, depths follow (bit 0), result compact (bit 1)
    expected.push(0); // 11: zero
    f64s(
        &mut expected,
        &[1.5, -2.25, f64::NAN, f64::NAN, 320.0, 240.0, 0.125, 1e3],
    ); // 12: u, v
    f64s(&mut expected, &[0.5, f64::NAN, 0.25, 2.0]); // 12 + 16 n: depths
    assert_eq!(expected.len(), 12 + 16 * 4 + 8 * 4);

    let bytes = m.to_compact(Reply::Compact).unwrap();
    assert_eq!(bytes, expected);
    let (back, reply) = Measurement::from_compact(&expected).unwrap();
    assert_eq!((back, reply), (m.clone(), Reply::Compact));

    // Without depths and asking for JSON: flags zero, nothing after the points.
    let plain = Measurement { depths: None, ..m };
    let mut expected = Vec::new();
    expected.extend_from_slice(&0x0102_0304_0506_0708u64.to_le_bytes());
    expected.extend_from_slice(&4u16.to_le_bytes());
    expected.extend_from_slice(&[0, 0]);
    f64s(
        &mut expected,
        &[1.5, -2.25, f64::NAN, f64::NAN, 320.0, 240.0, 0.125, 1e3],
    );
    assert_eq!(plain.to_compact(Reply::Json).unwrap(), expected);
    assert_eq!(
        Measurement::from_compact(&expected).unwrap(),
        (plain.clone(), Reply::Json)
    );

    // With the measured velocity: flag bit 2, six f64s after the points (no depths here).
    let moving = Measurement {
        velocity: Some(Twist {
            linear: [0.011, -0.022, 0.033],
            angular: [-0.044, 0.055, -0.066],
        }),
        ..plain
    };
    let mut expected = Vec::new();
    expected.extend_from_slice(&0x0102_0304_0506_0708u64.to_le_bytes());
    expected.extend_from_slice(&4u16.to_le_bytes());
    expected.extend_from_slice(&[0b100, 0]);
    f64s(
        &mut expected,
        &[1.5, -2.25, f64::NAN, f64::NAN, 320.0, 240.0, 0.125, 1e3],
    );
    f64s(
        &mut expected,
        &[0.011, -0.022, 0.033, -0.044, 0.055, -0.066],
    ); // velocity
    assert_eq!(expected.len(), 12 + 16 * 4 + 48);
    assert_eq!(moving.to_compact(Reply::Json).unwrap(), expected);
    assert_eq!(
        Measurement::from_compact(&expected).unwrap(),
        (moving.clone(), Reply::Json)
    );
    // One byte short of the velocity it announces.
    assert!(Measurement::from_compact(&expected[..expected.len() - 1]).is_err());

    // With a stamp as well: flag bit 3, an i64 after the velocity.
    let stamped = Measurement {
        stamp_ns: Some(-0x1122_3344_5566_7788),
        ..moving
    };
    expected[10] = 0b1100;
    expected.extend_from_slice(&(-0x1122_3344_5566_7788i64).to_le_bytes()); // stamp_ns
    assert_eq!(expected.len(), 12 + 16 * 4 + 48 + 8);
    assert_eq!(stamped.to_compact(Reply::Json).unwrap(), expected);
    assert_eq!(
        Measurement::from_compact(&expected).unwrap(),
        (stamped.clone(), Reply::Json)
    );
    assert!(Measurement::from_compact(&expected[..expected.len() - 1]).is_err());

    // With the tool's pose too: flag bit 4, seven f64s after the stamp.
    let posed = Measurement {
        tool_pose: Some(Pose {
            position: [0.25, -0.5, 0.75],
            orientation: [0.0, 0.0, 0.6, 0.8],
        }),
        ..stamped
    };
    expected[10] = 0b1_1100;
    f64s(&mut expected, &[0.25, -0.5, 0.75, 0.0, 0.0, 0.6, 0.8]); // position, [x, y, z, w]
    assert_eq!(expected.len(), 12 + 16 * 4 + 48 + 8 + 56);
    assert_eq!(posed.to_compact(Reply::Json).unwrap(), expected);
    assert_eq!(
        Measurement::from_compact(&expected).unwrap(),
        (posed, Reply::Json)
    );
}

#[test]
fn a_result_is_laid_out_as_the_protocol_says() {
    let r = StepResult {
        session: "arm-1".into(),
        seq: Some(0x0a0b_0c0d),
        status: StepStatus::Holding,
        twist: Twist {
            linear: [0.01, -0.02, 0.03],
            angular: [-0.4, 0.5, -0.6],
        },
        frame: TwistFrame::Camera,
        image_error: Some(ImageError {
            norm_px: 7.0,
            rms_px: 3.5,
        }),
        lyapunov: Some(49.0),
        lyapunov_decreased: Some(true),
        condition_number: Some(123.0),
        min_singular_value: 0.75,
        slowdown: 0.875,
        saturated: true,
        shaped: false,
        visible_points: 3,
        estimator: EstimatorStatus::Frozen,
        depths: vec![Some(0.3), None, Some(0.4), Some(0.45)],
        depth_std: None,
        error: None,
        detections: None,
    };
    let mut expected = Vec::new();
    expected.extend_from_slice(&0x0a0b_0c0du64.to_le_bytes()); // 0: seq
    expected.push(3); // 8: status, 3 = holding
    expected.push(2); // 9: estimator, 2 = frozen
    // 10: flags: seq present (0), decreased known (1), its value (2), condition number (3),
    // saturated (4); no error (5).
    expected.push(0b1_1111);
    expected.push(5); // 11: L
    expected.extend_from_slice(&4u16.to_le_bytes()); // 12: n
    expected.extend_from_slice(&3u16.to_le_bytes()); // 14: visible_points
    f64s(
        &mut expected,
        &[
            0.01, -0.02, 0.03, -0.4, 0.5, -0.6, 7.0, 3.5, 49.0, 123.0, 0.75, 0.875,
        ],
    ); // 16: twist, image error, lyapunov, condition number, min singular value, slowdown
    assert_eq!(expected.len(), 112);
    f64s(&mut expected, &[0.3, f64::NAN, 0.4, 0.45]); // 112: depths
    expected.extend_from_slice(b"arm-1"); // 112 + 8 n: session
    assert_eq!(r.to_compact().unwrap(), expected);
    assert_eq!(StepResult::from_compact(&expected).unwrap(), r);

    // With standard deviations: flag bit 6, n f64s after the depths, before the session.
    let observed = StepResult {
        depth_std: Some(vec![Some(0.01), None, Some(0.02), Some(0.03)]),
        ..r.clone()
    };
    let mut with_std = expected[..112 + 32].to_vec();
    with_std[10] = 0b101_1111;
    f64s(&mut with_std, &[0.01, f64::NAN, 0.02, 0.03]);
    with_std.extend_from_slice(b"arm-1");
    assert_eq!(observed.to_compact().unwrap(), with_std);
    assert_eq!(StepResult::from_compact(&with_std).unwrap(), observed);

    // Held back by the acceleration limit: flag bit 7.
    let shaped = StepResult {
        shaped: true,
        ..r.clone()
    };
    let mut with_shaped = expected.clone();
    with_shaped[10] = 0b1001_1111;
    assert_eq!(shaped.to_compact().unwrap(), with_shaped);
    assert_eq!(StepResult::from_compact(&with_shaped).unwrap(), shaped);
    assert_eq!(
        StepReply::from_compact(&with_std).unwrap().twist,
        observed.twist
    );

    // In the base frame: its code, 2, in the upper half of byte 9.
    let in_base = StepResult {
        frame: TwistFrame::Base,
        ..r.clone()
    };
    let mut with_frame = expected.clone();
    with_frame[9] = 2 | 2 << 4;
    assert_eq!(in_base.to_compact().unwrap(), with_frame);
    assert_eq!(StepResult::from_compact(&with_frame).unwrap(), in_base);
    assert_eq!(
        StepReply::from_compact(&with_frame).unwrap().frame,
        TwistFrame::Base
    );

    // A refusal: no seq, the error after the session.
    let refusal = StepResult::rejected("arm-1", None, ErrorDetail::new(ErrorCode::BadJson, "é!"));
    let mut expected = Vec::new();
    expected.extend_from_slice(&0u64.to_le_bytes()); // no seq: zero
    expected.push(6); // rejected
    expected.push(3); // not_run
    expected.push(0b10_0000); // only: an error follows
    expected.push(5);
    expected.extend_from_slice(&0u16.to_le_bytes()); // no depths
    expected.extend_from_slice(&0u16.to_le_bytes()); // no visible point
    // A zero twist; no image error or V (NaN: absent); the rest zero.
    let nan = f64::NAN;
    f64s(
        &mut expected,
        &[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, nan, nan, nan, 0.0, 0.0, 0.0],
    );
    expected.extend_from_slice(b"arm-1");
    expected.extend_from_slice(&8u16.to_le_bytes()); // code length
    expected.extend_from_slice(b"bad_json");
    expected.extend_from_slice(&3u32.to_le_bytes()); // message length, bytes of UTF-8
    expected.extend_from_slice("é!".as_bytes());
    assert_eq!(refusal.to_compact().unwrap(), expected);
    assert_eq!(StepResult::from_compact(&expected).unwrap(), refusal);
}
