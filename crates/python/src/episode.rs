//! `Episode`: the episode format of `dreamitate_core` read into, and written from, NumPy.
//!
//! Reading goes through [`dreamitate_core::Episode`] and writing through
//! [`dreamitate_core::EpisodeWriter`], so a file written from Python passes the same checks as
//! one the simulator records, and a failed write leaves nothing at the destination.

use crate::arrays;
use crate::err;
use dreamitate_core::{
    Camera, EpisodeMeta, EpisodeWriter, Frame, FrameRecord, InstanceImage, StepRecord, ViewMeta,
};
use numpy::ndarray::{Array1, Array2, Array3, Array4, Axis};
use numpy::{IntoPyArray, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3, PyReadonlyArray4};
use pyo3::exceptions::{PyIndexError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// A recorded RGB-D episode (simulated or real) opened for reading; frames are read on demand.
#[pyclass(module = "dreamitate", frozen)]
pub struct Episode {
    inner: dreamitate_core::Episode,
}

impl Episode {
    fn camera_of(&self, view: usize) -> PyResult<&Camera> {
        self.inner
            .camera(view)
            .map_err(|e| PyIndexError::new_err(e.to_string()))
    }

    fn check_frame(&self, index: usize) -> PyResult<()> {
        let n = self.inner.num_frames();
        if index >= n {
            return Err(PyIndexError::new_err(format!(
                "frame {index} does not exist ({n} frames)"
            )));
        }
        Ok(())
    }
}

/// One frame's arrays, read without the interpreter.
struct FrameData {
    frame: Frame,
    instance: Option<InstanceImage>,
}

fn read_one(ep: &dreamitate_core::Episode, view: usize, index: usize) -> PyResult<FrameData> {
    let frame = ep.frame(view, index).map_err(err)?;
    let instance = ep.instance(view, index).map_err(err)?;
    Ok(FrameData { frame, instance })
}

#[pymethods]
impl Episode {
    /// Opens the episode directory `path` (the one holding `episode.json`), checking its
    /// version and consistency.
    #[staticmethod]
    pub(crate) fn open(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let inner = py
            .detach(|| dreamitate_core::Episode::open(&path))
            .map_err(err)?;
        Ok(Self { inner })
    }

    /// The episode's directory.
    #[getter]
    fn path(&self) -> PathBuf {
        self.inner.dir().to_owned()
    }

    /// Task name, e.g. ``"block-on-block"``.
    #[getter]
    fn task(&self) -> String {
        self.inner.meta().task.clone()
    }

    /// Names of the relevant objects in task order; the first is the anchor.
    #[getter]
    fn labels(&self) -> Vec<String> {
        self.inner.meta().labels.clone()
    }

    /// Instance id → name for the ids the instance images use (empty for real recordings).
    #[getter]
    fn instances(&self) -> BTreeMap<u16, String> {
        self.inner.meta().instances.clone()
    }

    #[getter]
    fn num_frames(&self) -> usize {
        self.inner.num_frames()
    }

    #[getter]
    fn num_views(&self) -> usize {
        self.inner.num_views()
    }

    /// Number of robot control steps logged.
    #[getter]
    fn num_steps(&self) -> usize {
        self.inner.meta().steps.len()
    }

    #[getter]
    fn control_rate_hz(&self) -> f64 {
        self.inner.meta().control_rate_hz
    }

    #[getter]
    fn frame_rate_hz(&self) -> f64 {
        self.inner.meta().frame_rate_hz
    }

    /// Outcome of the task's success test where the recorder knows it, else ``None``.
    #[getter]
    fn success(&self) -> Option<bool> {
        self.inner.meta().success
    }

    /// Seed of a simulated episode, else ``None``.
    #[getter]
    fn seed(&self) -> Option<u64> {
        self.inner.meta().seed
    }

    fn __len__(&self) -> usize {
        self.inner.num_frames()
    }

    fn __repr__(&self) -> String {
        format!(
            "Episode('{}', task='{}', frames={}, views={}, steps={})",
            self.inner.dir().display(),
            self.inner.meta().task,
            self.inner.num_frames(),
            self.inner.num_views(),
            self.inner.meta().steps.len()
        )
    }

    /// The 3×3 camera matrix K of a view (pixels; pixel centres at +0.5).
    #[pyo3(signature = (view = 0))]
    fn intrinsics<'py>(&self, py: Python<'py>, view: usize) -> PyResult<Bound<'py, PyAny>> {
        let c = self.camera_of(view)?;
        Ok(arrays::k_matrix(&c.intrinsics).into_pyarray(py).into_any())
    }

    /// The 4×4 ``world_from_camera`` pose of a view (OpenCV axes: x right, y down, z forward).
    #[pyo3(signature = (view = 0))]
    fn camera_pose<'py>(&self, py: Python<'py>, view: usize) -> PyResult<Bound<'py, PyAny>> {
        let c = self.camera_of(view)?;
        Ok(arrays::pose_matrix(&c.pose).into_pyarray(py).into_any())
    }

    /// ``(width, height)`` of a view's images.
    #[pyo3(signature = (view = 0))]
    fn image_size(&self, view: usize) -> PyResult<(u32, u32)> {
        let i = self.camera_of(view)?.intrinsics;
        Ok((i.width, i.height))
    }

    /// Name of a view, e.g. ``"default"``.
    #[pyo3(signature = (view = 0))]
    fn view_name(&self, view: usize) -> PyResult<String> {
        self.camera_of(view)?;
        Ok(self.inner.meta().views[view].name.clone())
    }

    /// One frame of one view as a dict: ``rgb`` (H×W×3 uint8), ``depth`` (H×W float32 metres,
    /// 0 = no reading) and ``instance`` (H×W uint16 ids, or ``None`` where the episode has
    /// none, as real recordings do).
    #[pyo3(signature = (index, view = 0))]
    fn frame<'py>(
        &self,
        py: Python<'py>,
        index: usize,
        view: usize,
    ) -> PyResult<Bound<'py, PyDict>> {
        self.camera_of(view)?;
        self.check_frame(index)?;
        let d = py.detach(|| read_one(&self.inner, view, index))?;
        let out = PyDict::new(py);
        out.set_item("rgb", arrays::rgb_array(d.frame.rgb()).into_pyarray(py))?;
        out.set_item(
            "depth",
            arrays::depth_array(d.frame.depth()).into_pyarray(py),
        )?;
        match d.instance {
            Some(i) => out.set_item("instance", arrays::instance_array(&i).into_pyarray(py))?,
            None => out.set_item("instance", py.None())?,
        }
        Ok(out)
    }

    /// Every frame of one view, read in parallel, as a dict of stacked arrays: ``rgb``
    /// (F×H×W×3 uint8), ``depth`` (F×H×W float32 metres) and ``instance`` (F×H×W uint16, or
    /// ``None`` unless every frame has one).
    #[pyo3(signature = (view = 0))]
    fn frames<'py>(&self, py: Python<'py>, view: usize) -> PyResult<Bound<'py, PyDict>> {
        let c = *self.camera_of(view)?;
        let (w, h) = (c.intrinsics.width as usize, c.intrinsics.height as usize);
        let n = self.inner.num_frames();
        let ep = &self.inner;
        let (rgb, depth, instance) = py.detach(|| -> PyResult<_> {
            let all: Vec<FrameData> = (0..n)
                .into_par_iter()
                .map(|i| read_one(ep, view, i))
                .collect::<PyResult<_>>()?;
            let mut rgb = Array4::<u8>::zeros((n, h, w, 3));
            let mut depth = Array3::<f32>::zeros((n, h, w));
            for (k, d) in all.iter().enumerate() {
                rgb.index_axis_mut(Axis(0), k)
                    .assign(&arrays::rgb_array(d.frame.rgb()));
                depth
                    .index_axis_mut(Axis(0), k)
                    .assign(&arrays::depth_array(d.frame.depth()));
            }
            let instance = if n > 0 && all.iter().all(|d| d.instance.is_some()) {
                let mut a = Array3::<u16>::zeros((n, h, w));
                for (k, d) in all.iter().enumerate() {
                    if let Some(i) = &d.instance {
                        a.index_axis_mut(Axis(0), k)
                            .assign(&arrays::instance_array(i));
                    }
                }
                Some(a)
            } else {
                None
            };
            Ok((rgb, depth, instance))
        })?;
        let out = PyDict::new(py);
        out.set_item("rgb", rgb.into_pyarray(py))?;
        out.set_item("depth", depth.into_pyarray(py))?;
        match instance {
            Some(a) => out.set_item("instance", a.into_pyarray(py))?,
            None => out.set_item("instance", py.None())?,
        }
        Ok(out)
    }

    /// When each frame was taken: a dict of ``time`` (F float64 seconds) and ``step`` (F int64,
    /// the control step each frame belongs to).
    fn frame_times<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let f = &self.inner.meta().frames;
        let out = PyDict::new(py);
        out.set_item(
            "time",
            Array1::from_iter(f.iter().map(|r| r.time)).into_pyarray(py),
        )?;
        out.set_item(
            "step",
            Array1::from_iter(f.iter().map(|r| r.step as i64)).into_pyarray(py),
        )?;
        Ok(out)
    }

    /// The robot's log as a dict of arrays over the S control steps: ``time`` (S), ``joints``
    /// (S×J radians; J = 0 for a demonstrator without an arm), ``ee_pose`` (S×4×4 world from
    /// tool), ``gripper`` (S metres of opening), ``grasping`` (S bool).
    fn robot_states<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = &self.inner.meta().steps;
        let n = s.len();
        let j = s.first().map_or(0, |r| r.joints.len());
        if s.iter().any(|r| r.joints.len() != j) {
            return Err(PyValueError::new_err(
                "the steps log different numbers of joints; read them one by one is not \
                 supported",
            ));
        }
        let joints = Array2::from_shape_fn((n, j), |(a, b)| s[a].joints[b]);
        let mut poses = Array3::<f64>::zeros((n, 4, 4));
        for (k, r) in s.iter().enumerate() {
            poses
                .index_axis_mut(Axis(0), k)
                .assign(&arrays::pose_matrix(&r.ee_pose));
        }
        let out = PyDict::new(py);
        out.set_item(
            "time",
            Array1::from_iter(s.iter().map(|r| r.time)).into_pyarray(py),
        )?;
        out.set_item("joints", joints.into_pyarray(py))?;
        out.set_item("ee_pose", poses.into_pyarray(py))?;
        out.set_item(
            "gripper",
            Array1::from_iter(s.iter().map(|r| r.gripper)).into_pyarray(py),
        )?;
        out.set_item(
            "grasping",
            Array1::from_iter(s.iter().map(|r| r.is_grasping())).into_pyarray(py),
        )?;
        Ok(out)
    }

    /// The action applied after each step, S×4 ``[dx, dy, dz, dyaw]`` (metres, radians); rows
    /// of NaN where a step has none (usually the last).
    fn actions<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        let s = &self.inner.meta().steps;
        Array2::from_shape_fn((s.len(), 4), |(k, c)| {
            s[k].action.map_or(f64::NAN, |a| a[c])
        })
        .into_pyarray(py)
        .into_any()
    }

    /// Writes an episode with one camera view from NumPy arrays and returns it opened.
    ///
    /// ``rgb`` is F×H×W×3 uint8, ``depth`` F×H×W float32 metres (0 = no reading),
    /// ``intrinsics`` the 3×3 K, ``camera_pose`` the 4×4 ``world_from_camera``. The robot log
    /// is optional; when given, ``ee_pose`` (S×4×4) is required and ``joints`` (S×J),
    /// ``gripper`` (S), ``grasping`` (S bool), ``actions`` (S×4, NaN rows for none) and
    /// ``step_times`` (S) default to empty, 0, False, none and ``k / control_rate_hz``.
    /// ``frame_steps`` (F) maps each frame to its step (default: frame k to step k when F = S,
    /// else ``floor(k * control_rate_hz / frame_rate_hz)``); ``frame_times`` defaults to
    /// ``k / frame_rate_hz``. ``instance`` (F×H×W uint16) with ``instances`` (id → name) adds
    /// ground-truth instance images. The episode is built beside ``path`` and moved there only
    /// once complete: bad input raises and leaves nothing; an existing ``path`` is an error
    /// unless ``overwrite``.
    #[staticmethod]
    #[pyo3(signature = (
        path, rgb, depth, intrinsics, *, camera_pose = None, task, labels,
        depth_scale = 0.001, frame_rate_hz = 2.0, control_rate_hz = 2.0, frame_times = None,
        frame_steps = None, ee_pose = None, joints = None, gripper = None, grasping = None,
        actions = None, step_times = None, instance = None, instances = None, success = None,
        view_name = "default".to_string(), overwrite = false
    ))]
    #[allow(clippy::too_many_arguments)]
    fn write(
        py: Python<'_>,
        path: PathBuf,
        rgb: PyReadonlyArray4<'_, u8>,
        depth: PyReadonlyArray3<'_, f32>,
        intrinsics: PyReadonlyArray2<'_, f64>,
        camera_pose: Option<PyReadonlyArray2<'_, f64>>,
        task: String,
        labels: Vec<String>,
        depth_scale: f64,
        frame_rate_hz: f64,
        control_rate_hz: f64,
        frame_times: Option<PyReadonlyArray1<'_, f64>>,
        frame_steps: Option<PyReadonlyArray1<'_, i64>>,
        ee_pose: Option<PyReadonlyArray3<'_, f64>>,
        joints: Option<PyReadonlyArray2<'_, f64>>,
        gripper: Option<PyReadonlyArray1<'_, f64>>,
        grasping: Option<PyReadonlyArray1<'_, bool>>,
        actions: Option<PyReadonlyArray2<'_, f64>>,
        step_times: Option<PyReadonlyArray1<'_, f64>>,
        instance: Option<PyReadonlyArray3<'_, u16>>,
        instances: Option<BTreeMap<u16, String>>,
        success: Option<bool>,
        view_name: String,
        overwrite: bool,
    ) -> PyResult<Self> {
        let rgb = rgb.as_array();
        let depth = depth.as_array();
        let [f, h, w, _] = *rgb.shape() else {
            unreachable!("a 4-d array has four sides")
        };
        if depth.shape() != [f, h, w] {
            return Err(PyValueError::new_err(format!(
                "depth must be F x H x W = {:?} like rgb, not {:?}",
                [f, h, w],
                depth.shape()
            )));
        }
        if f == 0 {
            return Err(PyValueError::new_err("an episode needs at least one frame"));
        }
        for (name, hz) in [
            ("frame_rate_hz", frame_rate_hz),
            ("control_rate_hz", control_rate_hz),
        ] {
            if !(hz.is_finite() && hz > 0.0) {
                return Err(PyValueError::new_err(format!("{name} must be > 0")));
            }
        }
        let frames: Vec<Frame> = (0..f)
            .map(|k| arrays::frame_from(rgb.index_axis(Axis(0), k), depth.index_axis(Axis(0), k)))
            .collect::<PyResult<_>>()?;
        let (width, height) = (frames[0].width(), frames[0].height());
        let camera = Camera {
            intrinsics: arrays::intrinsics_from_k(intrinsics.as_array(), width, height)?,
            pose: match &camera_pose {
                Some(p) => arrays::pose_from_matrix(p.as_array(), "camera_pose")?,
                None => dreamitate_core::Pose::IDENTITY,
            },
            depth_scale,
        };
        let inst: Option<Vec<InstanceImage>> = match &instance {
            Some(a) => {
                let a = a.as_array();
                if a.shape() != [f, h, w] {
                    return Err(PyValueError::new_err(format!(
                        "instance must be F x H x W = {:?}, not {:?}",
                        [f, h, w],
                        a.shape()
                    )));
                }
                Some(
                    (0..f)
                        .map(|k| arrays::instance_from(a.index_axis(Axis(0), k)))
                        .collect::<PyResult<_>>()?,
                )
            }
            None => None,
        };
        if inst.is_some() != instances.is_some() {
            return Err(PyValueError::new_err(
                "instance images and the instances map (id -> name) go together",
            ));
        }

        let steps = robot_steps(
            ee_pose,
            joints,
            gripper,
            grasping,
            actions,
            step_times,
            control_rate_hz,
        )?;
        let times = match frame_times {
            Some(t) => {
                let t = t.as_array();
                frame_count("frame_times", t.len(), f)?;
                t.to_vec()
            }
            None => (0..f).map(|k| k as f64 / frame_rate_hz).collect(),
        };
        let step_of = match frame_steps {
            Some(s) => {
                let s = s.as_array();
                frame_count("frame_steps", s.len(), f)?;
                s.iter()
                    .map(|v| {
                        usize::try_from(*v).map_err(|_| {
                            PyValueError::new_err(format!("frame_steps has a negative step {v}"))
                        })
                    })
                    .collect::<PyResult<Vec<_>>>()?
            }
            None if steps.len() == f || steps.is_empty() => (0..f)
                .map(|k| k.min(steps.len().saturating_sub(1)))
                .collect(),
            None => (0..f)
                .map(|k| {
                    ((k as f64 * control_rate_hz / frame_rate_hz).floor() as usize)
                        .min(steps.len() - 1)
                })
                .collect(),
        };

        let view = ViewMeta {
            name: view_name,
            camera,
            sensor: None,
        };
        let mut meta = EpisodeMeta::new(task, labels, vec![view.clone()]);
        meta.control_rate_hz = control_rate_hz;
        meta.frame_rate_hz = frame_rate_hz;
        meta.instances = instances.unwrap_or_default();
        meta.success = success;
        meta.steps = steps;
        meta.frames = times
            .into_iter()
            .zip(step_of)
            .map(|(time, step)| FrameRecord {
                time,
                step,
                objects: Vec::new(),
            })
            .collect();

        let inner = py
            .detach(|| -> dreamitate_core::Result<_> {
                let writer = EpisodeWriter::create(&path, vec![view], overwrite)?;
                frames.par_iter().enumerate().try_for_each(|(k, fr)| {
                    writer.write_frame(0, k, fr, inst.as_ref().map(|v| &v[k]))
                })?;
                writer.finish(meta)
            })
            .map_err(err)?;
        Ok(Self { inner })
    }
}

/// The one length check of [`Episode::write`]'s per-frame arrays: `len` entries of array
/// `name` for the `frames` frames of `rgb`, so every such array is refused in the same words.
fn frame_count(name: &str, len: usize, frames: usize) -> PyResult<()> {
    if len == frames {
        Ok(())
    } else {
        Err(PyValueError::new_err(format!(
            "{name} has {len} entries for {frames} frames"
        )))
    }
}

/// The robot log of [`Episode::write`] from its optional arrays, all of one length S.
#[allow(clippy::too_many_arguments)]
fn robot_steps(
    ee_pose: Option<PyReadonlyArray3<'_, f64>>,
    joints: Option<PyReadonlyArray2<'_, f64>>,
    gripper: Option<PyReadonlyArray1<'_, f64>>,
    grasping: Option<PyReadonlyArray1<'_, bool>>,
    actions: Option<PyReadonlyArray2<'_, f64>>,
    step_times: Option<PyReadonlyArray1<'_, f64>>,
    control_rate_hz: f64,
) -> PyResult<Vec<StepRecord>> {
    let Some(ee_pose) = ee_pose else {
        if joints.is_some()
            || gripper.is_some()
            || grasping.is_some()
            || actions.is_some()
            || step_times.is_some()
        {
            return Err(PyValueError::new_err(
                "a robot log needs ee_pose (S x 4 x 4) with its other arrays",
            ));
        }
        return Ok(Vec::new());
    };
    let ee = ee_pose.as_array();
    if ee.shape()[1..] != [4, 4] {
        return Err(PyValueError::new_err(format!(
            "ee_pose must be S x 4 x 4, not {:?}",
            ee.shape()
        )));
    }
    let s = ee.shape()[0];
    let len_err = |name: &str, n: usize| {
        PyValueError::new_err(format!("{name} has {n} rows but ee_pose has {s} steps"))
    };
    let joints = joints.map(|j| j.as_array().to_owned());
    if let Some(j) = &joints
        && j.nrows() != s
    {
        return Err(len_err("joints", j.nrows()));
    }
    let gripper = gripper.map(|g| g.as_array().to_vec());
    if let Some(g) = &gripper
        && g.len() != s
    {
        return Err(len_err("gripper", g.len()));
    }
    let grasping = grasping.map(|g| g.as_array().to_vec());
    if let Some(g) = &grasping
        && g.len() != s
    {
        return Err(len_err("grasping", g.len()));
    }
    let actions = actions.map(|a| a.as_array().to_owned());
    if let Some(a) = &actions
        && (a.nrows() != s || a.ncols() != 4)
    {
        return Err(PyValueError::new_err(format!(
            "actions must be S x 4 = [{s}, 4], not {:?}",
            a.shape()
        )));
    }
    let times = step_times.map(|t| t.as_array().to_vec());
    if let Some(t) = &times
        && t.len() != s
    {
        return Err(len_err("step_times", t.len()));
    }
    (0..s)
        .map(|k| {
            let action = match &actions {
                Some(a) => {
                    let row = [a[[k, 0]], a[[k, 1]], a[[k, 2]], a[[k, 3]]];
                    if row.iter().all(|v| v.is_nan()) {
                        None
                    } else if row.iter().all(|v| v.is_finite()) {
                        Some(row)
                    } else {
                        return Err(PyValueError::new_err(format!(
                            "actions row {k} mixes NaN or infinite values with numbers \
                             (all NaN means no action)"
                        )));
                    }
                }
                None => None,
            };
            Ok(StepRecord {
                time: times.as_ref().map_or(k as f64 / control_rate_hz, |t| t[k]),
                joints: joints.as_ref().map_or_else(Vec::new, |j| j.row(k).to_vec()),
                ee_pose: arrays::pose_from_matrix(
                    ee.index_axis(Axis(0), k),
                    &format!("ee_pose[{k}]"),
                )?,
                gripper: gripper.as_ref().map_or(0.0, |g| g[k]),
                holding: None,
                grasping: Some(grasping.as_ref().is_some_and(|g| g[k])),
                action,
            })
        })
        .collect()
}
