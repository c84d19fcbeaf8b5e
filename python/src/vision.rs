//! Images from numpy: tags found in one on this side (`detect`), and one sent as a camera
//! frame (`Client.step_image`, `Client.teach`). An image is an array of uint8, shape
//! (H, W) grey or (H, W, 3) RGB.

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArrayDyn};
use pyo3::prelude::*;
use servo_vision::{Detector, DetectorConfig, FamilyKind, GrayImage, PixelFormat};

use crate::errors::invalid;

/// A tag found in an image.
#[pyclass(module = "servo_client", frozen)]
pub struct Detection {
    /// The tag's id in its family.
    #[pyo3(get)]
    id: u32,
    /// Its corners, shape (4, 2), px: top-left, top-right, bottom-right, bottom-left as
    /// printed, pixel centres at integers.
    #[pyo3(get)]
    corners: Py<PyArray2<f64>>,
    /// Where its diagonals cross, shape (2,), px.
    #[pyo3(get)]
    centre: Py<PyArray1<f64>>,
    /// How clearly its bits were read, grey levels.
    #[pyo3(get)]
    decision_margin: f64,
    /// Bits that differed from its code.
    #[pyo3(get)]
    hamming: u32,
}

impl Detection {
    pub fn new(
        py: Python<'_>,
        id: u32,
        corners: [[f64; 2]; 4],
        centre: [f64; 2],
        decision_margin: f64,
        hamming: u32,
    ) -> Detection {
        let flat: Vec<f64> = corners.iter().flatten().copied().collect();
        let corners = PyArray1::from_vec(py, flat)
            .reshape([4, 2])
            .expect("eight numbers are four rows of two")
            .unbind();
        Detection {
            id,
            corners,
            centre: PyArray1::from_slice(py, &centre).unbind(),
            decision_margin,
            hamming,
        }
    }
}

#[pymethods]
impl Detection {
    fn __repr__(&self, py: Python<'_>) -> String {
        let c = self.centre.bind(py).to_vec().unwrap_or_default();
        format!(
            "Detection(id={}, centre={c:?}, decision_margin={:.1}, hamming={})",
            self.id, self.decision_margin, self.hamming
        )
    }
}

/// An image's pixels as raw bytes (copied once only when the array is not contiguous),
/// with their format and size.
pub struct Pixels {
    pub format: PixelFormat,
    pub width: usize,
    pub height: usize,
    pub bytes: Vec<u8>,
}

pub fn pixels(py: Python<'_>, image: &PyReadonlyArrayDyn<'_, u8>) -> PyResult<Pixels> {
    let a = image.as_array();
    let format = match a.shape() {
        [_, _] => PixelFormat::Mono8,
        [_, _, 3] => PixelFormat::Rgb8,
        shape => {
            return Err(invalid(
                py,
                format!("an image is (H, W) grey or (H, W, 3) RGB uint8, not shape {shape:?}"),
            ));
        }
    };
    let (height, width) = (a.shape()[0], a.shape()[1]);
    let bytes = match a.as_slice() {
        Some(s) => s.to_vec(),
        None => a.iter().copied().collect(),
    };
    Ok(Pixels {
        format,
        width,
        height,
        bytes,
    })
}

fn grey(py: Python<'_>, p: Pixels) -> PyResult<GrayImage> {
    let stride = p.width * p.format.bytes_per_pixel();
    GrayImage::from_raw(p.width, p.height, p.format, stride, &p.bytes)
        .map_err(|e| invalid(py, format!("the image: {e}")))
}

/// The AprilTags in `image` (uint8, (H, W) grey or (H, W, 3) RGB), found on this side with
/// the service's detector: `family` (only `36h11`), `decimate` 2 to look on the image halved
/// (faster; tags of 20 px or more) or 1. Pixel centres are at integers.
#[pyfunction]
#[pyo3(signature = (image, *, family = "36h11", decimate = 2))]
pub fn detect(
    py: Python<'_>,
    image: PyReadonlyArrayDyn<'_, u8>,
    family: &str,
    decimate: u8,
) -> PyResult<Vec<Py<Detection>>> {
    let kind = FamilyKind::from_name(family)
        .ok_or_else(|| invalid(py, format!("tag family {family:?}: only 36h11 is known")))?;
    if !(1..=2).contains(&decimate) {
        return Err(invalid(py, format!("decimate {decimate}: 1 or 2")));
    }
    let image = grey(py, pixels(py, &image)?)?;
    let detector = Detector::new(
        kind,
        DetectorConfig {
            decimate,
            ..DetectorConfig::default()
        },
    );
    let found = py.detach(|| detector.detect(&image));
    found
        .into_iter()
        .map(|d| {
            Py::new(
                py,
                Detection::new(py, d.id, d.corners, d.centre, d.decision_margin, d.hamming),
            )
        })
        .collect()
}
