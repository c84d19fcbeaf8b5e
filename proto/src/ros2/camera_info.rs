//! `sensor_msgs/msg/CameraInfo` in CDR, little endian (the rules of [`super::cdr`]): header,
//! `height` u32, `width` u32, `distortion_model` string, `d` `sequence<double>`, `k` 9
//! doubles, `r` 9 doubles, `p` 12 doubles, `binning_x` u32, `binning_y` u32, then `roi`:
//! `x_offset`, `y_offset`, `height`, `width` u32 and `do_rectify` bool. Doubles align to 8.

use super::cdr::{CdrError, Reader, Time, Writer};

/// Longest `distortion_model` read, bytes.
const MAX_MODEL: usize = 64;
/// Most distortion coefficients read (the `rational_polynomial` model has 8, some have 14).
const MAX_COEFFICIENTS: usize = 16;

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RegionOfInterest {
    /// Its left column, px.
    pub x_offset: u32,
    /// Its top row, px.
    pub y_offset: u32,
    /// Its rows; 0 for the whole image.
    pub height: u32,
    /// Its columns; 0 for the whole image.
    pub width: u32,
    /// Whether the region is of the rectified image.
    pub do_rectify: bool,
}

/// A `sensor_msgs/msg/CameraInfo`.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraInfo {
    /// `header.stamp`.
    pub stamp: Time,
    /// `header.frame_id`.
    pub frame_id: String,
    /// The calibrated image's rows, px.
    pub height: u32,
    /// Its columns, px.
    pub width: u32,
    /// `plumb_bob`, `rational_polynomial`, `equidistant`...
    pub distortion_model: String,
    /// The distortion coefficients, the model's order (`plumb_bob`: k1, k2, t1, t2, k3).
    pub d: Vec<f64>,
    /// The intrinsics, row major: `[fx 0 cx; 0 fy cy; 0 0 1]`; all zero for an uncalibrated
    /// camera.
    pub k: [f64; 9],
    /// The rectification rotation, row major.
    pub r: [f64; 9],
    /// The projection of the rectified image, row major 3 x 4.
    pub p: [f64; 12],
    /// Pixels combined into one along x (0 and 1: none).
    pub binning_x: u32,
    /// Along y.
    pub binning_y: u32,
    /// The part of the calibrated image the frames are (all zero: the whole).
    pub roi: RegionOfInterest,
}

impl CameraInfo {
    /// Reads a `CameraInfo`.
    pub fn decode(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = Reader::new(bytes)?;
        let (stamp, frame_id) = r.header()?;
        let height = r.u32("height")?;
        let width = r.u32("width")?;
        let distortion_model = r.string("distortion_model", MAX_MODEL)?.to_string();
        let n = r.u32("d")? as usize;
        if n > MAX_COEFFICIENTS {
            return Err(CdrError::OutOfRange {
                field: "d",
                value: n as u64,
            });
        }
        let d = (0..n).map(|_| r.f64("d")).collect::<Result<Vec<_>, _>>()?;
        let mut k = [0.0; 9];
        for v in &mut k {
            *v = r.f64("k")?;
        }
        let mut rect = [0.0; 9];
        for v in &mut rect {
            *v = r.f64("r")?;
        }
        let mut p = [0.0; 12];
        for v in &mut p {
            *v = r.f64("p")?;
        }
        let binning_x = r.u32("binning_x")?;
        let binning_y = r.u32("binning_y")?;
        let roi = RegionOfInterest {
            x_offset: r.u32("roi.x_offset")?,
            y_offset: r.u32("roi.y_offset")?,
            height: r.u32("roi.height")?,
            width: r.u32("roi.width")?,
            do_rectify: match r.u8("roi.do_rectify")? {
                0 => false,
                1 => true,
                other => {
                    return Err(CdrError::OutOfRange {
                        field: "roi.do_rectify",
                        value: other as u64,
                    });
                }
            },
        };
        r.finish()?;
        Ok(Self {
            stamp,
            frame_id: frame_id.to_string(),
            height,
            width,
            distortion_model,
            d,
            k,
            r: rect,
            p,
            binning_x,
            binning_y,
            roi,
        })
    }

    /// Appends this message's CDR, encapsulation header first, to `out`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        let mut w = Writer::new(out);
        w.header(self.stamp, &self.frame_id);
        w.bytes(4, &self.height.to_le_bytes());
        w.bytes(4, &self.width.to_le_bytes());
        w.string(&self.distortion_model);
        w.bytes(4, &(self.d.len() as u32).to_le_bytes());
        for v in self.d.iter().chain(&self.k).chain(&self.r).chain(&self.p) {
            w.bytes(8, &v.to_le_bytes());
        }
        for v in [self.binning_x, self.binning_y] {
            w.bytes(4, &v.to_le_bytes());
        }
        let roi = &self.roi;
        for v in [roi.x_offset, roi.y_offset, roi.height, roi.width] {
            w.bytes(4, &v.to_le_bytes());
        }
        w.bytes(1, &[u8::from(roi.do_rectify)]);
    }
}

/// Why a `CameraInfo` cannot be a session's camera.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraInfoError {
    /// K is all zero, ROS's mark of a camera not calibrated.
    #[error("an uncalibrated camera (K is zero)")]
    Uncalibrated,
    /// K is not a pinhole camera's without skew.
    #[error("K is not a camera's: it must be [fx 0 cx; 0 fy cy; 0 0 1] with fx, fy > 0 (no skew)")]
    NotPinhole,
    /// A distortion model this service does not undo.
    #[error(
        "the {model:?} model with {count} coefficients: plumb_bob (5), or rational_polynomial whose k4-k6 are 0, is read"
    )]
    Model {
        /// `distortion_model`.
        model: String,
        /// How many coefficients `d` has.
        count: usize,
    },
    /// Binning or a region of interest, which would change the intrinsics.
    #[error(
        "binning {x} x {y} and a region of interest are not applied: publish the full-resolution calibration"
    )]
    Binning {
        /// `binning_x`.
        x: u32,
        /// `binning_y`.
        y: u32,
    },
}

impl CameraInfo {
    /// The camera it describes: K's focal lengths and principal point, and the plumb_bob
    /// coefficients (in OpenCV's order, as `proto::Distortion`'s).
    pub fn camera(&self) -> Result<crate::Camera, CameraInfoError> {
        let k = &self.k;
        if k.iter().all(|v| *v == 0.0) {
            return Err(CameraInfoError::Uncalibrated);
        }
        let pinhole = k[1] == 0.0 && k[3] == 0.0 && k[6] == 0.0 && k[7] == 0.0 && k[8] == 1.0;
        if !(pinhole && k.iter().all(|v| v.is_finite()) && k[0] > 0.0 && k[4] > 0.0) {
            return Err(CameraInfoError::NotPinhole);
        }
        let binned = |b: u32| b > 1;
        let roi = self.roi;
        if binned(self.binning_x)
            || binned(self.binning_y)
            || roi.x_offset != 0
            || roi.y_offset != 0
            || (roi.width != 0 && roi.width != self.width)
            || (roi.height != 0 && roi.height != self.height)
        {
            return Err(CameraInfoError::Binning {
                x: self.binning_x,
                y: self.binning_y,
            });
        }
        let d = &self.d;
        let model = self.distortion_model.as_str();
        let usable = match (model, d.len()) {
            (_, 0) => true,
            ("plumb_bob", 5) => true,
            ("rational_polynomial", 8) => d[5..].iter().all(|v| *v == 0.0),
            _ => false,
        };
        if !(usable && d.iter().all(|v| v.is_finite())) {
            return Err(CameraInfoError::Model {
                model: model.to_string(),
                count: d.len(),
            });
        }
        let at = |i: usize| d.get(i).copied().unwrap_or(0.0);
        let distortion = crate::Distortion {
            k1: at(0),
            k2: at(1),
            p1: at(2),
            p2: at(3),
            k3: at(4),
        };
        Ok(crate::Camera {
            distortion: (distortion != crate::Distortion::default()).then_some(distortion),
            ..crate::Camera::pinhole(k[0], k[4], k[2], k[5])
        })
    }
}
