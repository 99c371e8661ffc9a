//! `Detector`: the trained instance detector of `dreamitate_detect` on NumPy frames.

use crate::arrays;
use crate::err;
use dreamitate_core::{DepthImage, Frame, Mask};
use dreamitate_detect::ModelConfig;
use dreamitate_detect::model::Net;
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use std::path::PathBuf;
use std::sync::Arc;

/// One task object in one frame: the detector returns one per label, in label order.
#[pyclass(module = "dreamitate", frozen)]
pub struct Detection {
    /// The object's label.
    #[pyo3(get)]
    label: String,
    /// Confidence in [0, 1] that the object is visible at `box`.
    #[pyo3(get)]
    score: f32,
    bbox: [f32; 4],
    mask: Mask,
}

#[pymethods]
impl Detection {
    /// Amodal box ``[x, y, w, h]`` in pixels (float32), clipped to the image.
    #[getter(r#box)]
    fn bbox<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        self.bbox.to_vec().into_pyarray(py).into_any()
    }

    /// Visible pixels of the object, an H×W bool array of the frame's size.
    #[getter]
    fn mask<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        let (w, h) = (self.mask.width() as usize, self.mask.height() as usize);
        Array2::from_shape_fn((h, w), |(y, x)| self.mask.get(x as u32, y as u32))
            .into_pyarray(py)
            .into_any()
    }

    fn __repr__(&self) -> String {
        let [x, y, w, h] = self.bbox;
        format!(
            "Detection(label='{}', score={:.3}, box=[{x:.1}, {y:.1}, {w:.1}, {h:.1}], \
             mask_area={})",
            self.label,
            self.score,
            self.mask.area()
        )
    }
}

/// A trained detector (a model directory written by ``dreamitate detector train``).
#[pyclass(module = "dreamitate", frozen)]
pub struct Detector {
    /// Shared with the perception of `states`, `learn` and `evaluate`.
    inner: Arc<dreamitate_detect::Detector>,
}

impl Detector {
    /// The network, for a perception that runs it on its own threads.
    pub(crate) fn shared(&self) -> Arc<dreamitate_detect::Detector> {
        self.inner.clone()
    }
}

#[pymethods]
impl Detector {
    /// Loads a model directory (``config.json`` + ``model.safetensors``). With
    /// ``finished_only`` the checkpoint of a stopped training is refused.
    #[staticmethod]
    #[pyo3(signature = (path, finished_only = false))]
    fn load(py: Python<'_>, path: PathBuf, finished_only: bool) -> PyResult<Self> {
        let inner = py
            .detach(|| {
                if finished_only {
                    dreamitate_detect::Detector::load_finished(&path)
                } else {
                    dreamitate_detect::Detector::load(&path)
                }
            })
            .map_err(err)?;
        Ok(Self {
            inner: Arc::new(inner),
        })
    }

    /// A network with freshly initialised weights (from ``seed`` alone) for ``labels`` at an
    /// input of ``width × height`` (rounded down to multiples of 8): a starting point to save
    /// and train, not a detector that finds anything yet.
    #[staticmethod]
    #[pyo3(signature = (labels, width, height, seed = 0, use_depth = false))]
    fn untrained(
        labels: Vec<String>,
        width: u32,
        height: u32,
        seed: u64,
        use_depth: bool,
    ) -> PyResult<Self> {
        let (w, h) = ModelConfig::stride_size(width, height);
        let mut config = ModelConfig::new(labels, w, h);
        config.use_depth = use_depth;
        config.validate().map_err(PyValueError::new_err)?;
        let net = Net::new(&config, seed, &dreamitate_detect::device());
        Ok(Self {
            inner: Arc::new(dreamitate_detect::Detector::from_net(config, &net)),
        })
    }

    /// Writes the detector as a model directory, replacing an existing one only once the new
    /// one is complete.
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        py.detach(|| self.inner.save(&path)).map_err(err)
    }

    /// Labels in task order, as the detections come out.
    #[getter]
    fn labels(&self) -> Vec<String> {
        self.inner.labels().to_vec()
    }

    /// Whether the network reads depth (then ``depth`` must be given to a call).
    #[getter]
    fn uses_depth(&self) -> bool {
        self.inner.config().use_depth
    }

    /// ``(width, height)`` the network runs at; frames of any size are resized to it.
    #[getter]
    fn input_size(&self) -> (u32, u32) {
        let c = self.inner.config();
        (c.input_width, c.input_height)
    }

    /// Detects every label in one frame: ``rgb`` H×W×3 uint8, ``depth`` H×W float32 metres
    /// (required when the network reads depth). Returns one :class:`Detection` per label, in
    /// label order.
    #[pyo3(signature = (rgb, depth = None))]
    fn __call__(
        &self,
        py: Python<'_>,
        rgb: PyReadonlyArray3<'_, u8>,
        depth: Option<PyReadonlyArray2<'_, f32>>,
    ) -> PyResult<Vec<Detection>> {
        let frame = match &depth {
            Some(d) => arrays::frame_from(rgb.as_array(), d.as_array())?,
            None if self.inner.config().use_depth => {
                return Err(PyValueError::new_err(
                    "this detector reads depth: pass depth=(H x W float32 metres)",
                ));
            }
            None => {
                let rgb = arrays::rgb_from(rgb.as_array())?;
                let depth = DepthImage::new(rgb.width(), rgb.height());
                Frame::new(rgb, depth).map_err(err)?
            }
        };
        let found = py.detach(|| self.inner.detect(&frame));
        Ok(found
            .into_iter()
            .map(|d| Detection {
                label: d.label,
                score: d.score,
                bbox: [d.bbox.x, d.bbox.y, d.bbox.w, d.bbox.h],
                mask: d.mask,
            })
            .collect())
    }

    fn __repr__(&self) -> String {
        let (w, h) = self.input_size();
        format!(
            "Detector(labels={:?}, input={w}x{h}, depth={})",
            self.inner.labels(),
            self.inner.config().use_depth
        )
    }
}
