//! PUMA 560 kinematics: Corke's standard DH model (metres, radians, the pedestal in `d1`),
//! forward kinematics, the geometric Jacobian, and the joint limits.
//!
//! `A_i = Rz(q_i + offset_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`, `T = A_1 ... A_6` (base and tool
//! identity). The Jacobian is in the base frame, rows `[v; w]`, `v` the velocity of the
//! flange origin.

// Frames, rows and columns are indexed as in the kinematics texts.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};

use std::f64::consts::FRAC_PI_2;

/// One row of the DH table.
#[derive(Debug, Clone, Copy)]
pub struct Link {
    pub a: f64,
    pub d: f64,
    pub alpha: f64,
    pub offset: f64,
}

/// Corke's PUMA 560 (roboticstoolbox-python 1.5 `models.DH.Puma560`).
pub const LINKS: [Link; 6] = [
    Link {
        a: 0.0,
        d: 0.67183,
        alpha: FRAC_PI_2,
        offset: 0.0,
    },
    Link {
        a: 0.4318,
        d: 0.0,
        alpha: 0.0,
        offset: 0.0,
    },
    Link {
        a: 0.0203,
        d: 0.15005,
        alpha: -FRAC_PI_2,
        offset: 0.0,
    },
    Link {
        a: 0.0,
        d: 0.4318,
        alpha: FRAC_PI_2,
        offset: 0.0,
    },
    Link {
        a: 0.0,
        d: 0.0,
        alpha: -FRAC_PI_2,
        offset: 0.0,
    },
    Link {
        a: 0.0,
        d: 0.0,
        alpha: 0.0,
        offset: 0.0,
    },
];

/// Joint position limits, rad (RTB 1.5): lower, upper. Written as the reference file prints
/// them (some happen to be multiples of pi/4).
#[allow(clippy::approx_constant)]
pub const Q_MIN: [f64; 6] = [
    -2.792526803190927,
    -0.7853981633974483,
    -3.9269908169872414,
    -1.9198621771937625,
    -1.7453292519943295,
    -4.642575810304916,
];
#[allow(clippy::approx_constant)]
pub const Q_MAX: [f64; 6] = [
    2.792526803190927,
    3.9269908169872414,
    0.7853981633974483,
    2.9670597283903604,
    1.7453292519943295,
    4.642575810304916,
];

/// Joint velocity limits, rad/s (100, 95, 100, 150, 130, 110 deg/s; Lin, Chang and Luh 1983).
pub const QD_MAX: [f64; 6] = [
    1.7453292519943295,
    1.6580627893946132,
    1.7453292519943295,
    2.6179938779914944,
    2.2689280275926285,
    1.9198621771937625,
];

pub type Joints = [f64; 6];

fn link_transform(link: &Link, q: f64) -> Isometry3<f64> {
    let rz = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q + link.offset),
    );
    let tz = Isometry3::translation(0.0, 0.0, link.d);
    let tx = Isometry3::translation(link.a, 0.0, 0.0);
    let rx = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), link.alpha),
    );
    rz * tz * tx * rx
}

/// The pose of every DH frame 0..=6 (frame 0 the base).
pub fn frames(q: &Joints) -> [Isometry3<f64>; 7] {
    let mut out = [Isometry3::identity(); 7];
    for i in 0..6 {
        out[i + 1] = out[i] * link_transform(&LINKS[i], q[i]);
    }
    out
}

/// The flange pose in the base frame.
pub fn fkine(q: &Joints) -> Isometry3<f64> {
    frames(q)[6]
}

/// The geometric Jacobian in the base frame, `[v; w]` of the flange.
pub fn jacobian(q: &Joints) -> Matrix6<f64> {
    let f = frames(q);
    let end = f[6].translation.vector;
    let mut j = Matrix6::zeros();
    for i in 0..6 {
        let z = f[i].rotation * Vector3::z();
        let o = f[i].translation.vector;
        let v = z.cross(&(end - o));
        j.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
        j.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
    }
    j
}

/// Scales a joint velocity vector as a whole so that no joint exceeds its limit. Returns the
/// scaled vector and whether it was scaled.
pub fn limit_velocity(qd: &Vector6<f64>) -> (Vector6<f64>, bool) {
    let mut s: f64 = 1.0;
    for i in 0..6 {
        if qd[i].abs() > QD_MAX[i] {
            s = s.min(QD_MAX[i] / qd[i].abs());
        }
    }
    (qd * s, s < 1.0)
}

/// Whether a configuration is inside the position limits.
pub fn within_limits(q: &Joints) -> bool {
    (0..6).all(|i| q[i] >= Q_MIN[i] && q[i] <= Q_MAX[i])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reference() -> serde_json::Value {
        // Corke's Robotics Toolbox for Python 1.5.0; tests/data/README.md says how it was made.
        serde_json::from_str(include_str!("../tests/data/puma560_reference.json")).unwrap()
    }

    fn joints(v: &serde_json::Value) -> Joints {
        let q: Vec<f64> = serde_json::from_value(v.clone()).unwrap();
        q.try_into().unwrap()
    }

    #[test]
    fn forward_kinematics_and_jacobian_match_every_reference_sample() {
        let r = reference();
        let samples: Vec<&serde_json::Value> = r["samples"]
            .as_array()
            .unwrap()
            .iter()
            .chain(r["extra_samples"].as_array().unwrap())
            .collect();
        assert!(samples.len() >= 8);
        for s in samples {
            let q = joints(&s["q"]);
            let t = fkine(&q).to_homogeneous();
            let j = jacobian(&q);
            for row in 0..4 {
                for col in 0..4 {
                    let expected = s["T_fk"][row][col].as_f64().unwrap();
                    assert!(
                        (t[(row, col)] - expected).abs() < 1e-9,
                        "{}: T[{row}][{col}] {} vs {expected}",
                        s["name"],
                        t[(row, col)]
                    );
                }
            }
            for row in 0..6 {
                for col in 0..6 {
                    let expected = s["J0"][row][col].as_f64().unwrap();
                    assert!(
                        (j[(row, col)] - expected).abs() < 1e-9,
                        "{}: J0[{row}][{col}] {} vs {expected}",
                        s["name"],
                        j[(row, col)]
                    );
                }
            }
        }
        let lim = &r["qlim_rad"];
        for i in 0..6 {
            assert_eq!(Q_MIN[i], lim[0][i].as_f64().unwrap());
            assert_eq!(Q_MAX[i], lim[1][i].as_f64().unwrap());
            assert_eq!(
                QD_MAX[i],
                r["joint_velocity_limits"]["literature_rad_per_s"][i]
                    .as_f64()
                    .unwrap()
            );
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let q = [0.3, 0.9, -2.5, 0.4, 0.7, -0.2];
        let j = jacobian(&q);
        let h = 1e-7;
        for i in 0..6 {
            let (mut qp, mut qm) = (q, q);
            qp[i] += h;
            qm[i] -= h;
            let (tp, tm) = (fkine(&qp), fkine(&qm));
            let v = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
            // Angular velocity from the rotation difference, in the base frame.
            let w = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
            for k in 0..3 {
                assert!((v[k] - j[(k, i)]).abs() < 1e-6, "v column {i}");
                assert!((w[k] - j[(3 + k, i)]).abs() < 1e-6, "w column {i}");
            }
        }
    }

    #[test]
    fn a_velocity_beyond_a_limit_scales_the_whole_vector() {
        let qd = Vector6::new(0.1, 3.3, 0.2, 0.0, -0.5, 0.1);
        let (scaled, limited) = limit_velocity(&qd);
        assert!(limited);
        assert!((scaled[1] - QD_MAX[1]).abs() < 1e-12);
        assert!(
            ((scaled[0] / qd[0]) - (scaled[4] / qd[4])).abs() < 1e-12,
            "one factor for every joint"
        );
        assert_eq!(limit_velocity(&(qd * 0.1)).0, qd * 0.1);
    }
}
