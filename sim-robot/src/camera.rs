//! The eye-in-hand camera: what it sees of the object from a given pose, through its lens
//! (a pinhole and, optionally, OpenCV's radial-tangential distortion). Points behind the
//! camera or outside the image are reported missing, never clamped.

use nalgebra::{Isometry3, Point3};

use crate::noise::Gaussian;

#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct CameraModel {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
    /// The lens's distortion; none when left out.
    #[serde(default)]
    pub distortion: Option<proto::Distortion>,
}

impl Default for CameraModel {
    fn default() -> Self {
        Self {
            fx: 800.0,
            fy: 800.0,
            cx: 320.0,
            cy: 240.0,
            width: 640,
            height: 480,
            distortion: None,
        }
    }
}

impl CameraModel {
    /// The camera as a session's configuration gives it.
    pub fn intrinsics(&self) -> proto::Camera {
        proto::Camera {
            distortion: self.distortion,
            ..proto::Camera::pinhole(self.fx, self.fy, self.cx, self.cy)
        }
    }

    /// The lens as the law's camera model has it.
    pub fn lens(&self) -> servo_law::Distortion {
        self.distortion
            .map_or_else(Default::default, |d| servo_law::Distortion {
                k1: d.k1,
                k2: d.k2,
                p1: d.p1,
                p2: d.p2,
                k3: d.k3,
            })
    }

    /// The camera as the renderer takes it.
    pub fn renderer_camera(&self) -> anyhow::Result<servo_vision::render::Camera> {
        Ok(servo_vision::render::Camera {
            intrinsics: servo_law::Intrinsics::new(self.fx, self.fy, self.cx, self.cy)?,
            distortion: self.lens(),
            width: self.width as usize,
            height: self.height as usize,
        })
    }

    /// The pixel of a point given in the camera frame, if it is in front and inside the image.
    pub fn project(&self, p: &Point3<f64>) -> Option<[f64; 2]> {
        if p.z <= 1e-6 {
            return None;
        }
        let (x, y) = (p.x / p.z, p.y / p.z);
        let [x, y] = match &self.distortion {
            None => [x, y],
            Some(_) => self.lens().distort([x, y]),
        };
        let u = self.fx * x + self.cx;
        let v = self.fy * y + self.cy;
        let inside =
            (0.0..self.width as f64).contains(&u) && (0.0..self.height as f64).contains(&v);
        inside.then_some([u, v])
    }

    /// What the camera at `pose` (camera to world) sees of `object` (world frame), with
    /// noise added to every visible pixel; and the true depth of each point.
    pub fn observe(
        &self,
        pose: &Isometry3<f64>,
        object: &[Point3<f64>],
        noise: &mut Gaussian,
    ) -> (Vec<Option<[f64; 2]>>, Vec<f64>) {
        let mut points = Vec::with_capacity(object.len());
        let mut depths = Vec::with_capacity(object.len());
        for x in object {
            let c = pose.inverse_transform_point(x);
            depths.push(c.z);
            points.push(
                self.project(&c)
                    .map(|[u, v]| [u + noise.sample(), v + noise.sample()]),
            );
        }
        (points, depths)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn behind_or_outside_is_missing() {
        let cam = CameraModel::default();
        assert_eq!(
            cam.project(&Point3::new(0.0, 0.0, 1.0)),
            Some([320.0, 240.0])
        );
        assert_eq!(cam.project(&Point3::new(0.0, 0.0, -1.0)), None);
        assert_eq!(
            cam.project(&Point3::new(1.0, 0.0, 1.0)),
            None,
            "u = 1120 is outside 640"
        );
        assert_eq!(cam.project(&Point3::new(0.0, -0.31, 1.0)), None, "v < 0");
    }
}
