//! The object bank and the dreamed dataset from Python: `record_background` (the simulated
//! background episode and where a person would click on each object), `ObjectBank.build` (the
//! pipeline's bank stage, [`dreamitate_pipeline::bank::build`]) and `dream` (a COCO dataset
//! written by [`dreamitate_dream::write_dataset`]).

use crate::episode::Episode;
use crate::work;
use crate::{existing_path, must_not_exist};
use dreamitate_core::{Recording, io};
use dreamitate_dream::{DreamConfig, Dreamer, LabelSpec, SegmentConfig, load_backgrounds};
use dreamitate_pipeline::bank::{BankSpec, NAMING_OVERLAY, build};
use dreamitate_sim::env::EnvConfig;
use dreamitate_sim::record::{self, RecordConfig};
use dreamitate_sim::tasks::TaskKind;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// A simulated background episode and the clicks that name its objects.
#[pyclass(module = "dreamitate", frozen)]
pub struct Background {
    /// The episode: frame 0 the empty scene, frames 1.. the objects standing apart.
    #[pyo3(get)]
    episode: Py<Episode>,
    /// Label → ``(x, y)`` pixel of view 0 in frame 1 where a person would click on the object
    /// (the simulator's object centre projected through the camera).
    #[pyo3(get)]
    clicks: BTreeMap<String, (u32, u32)>,
}

/// Records the background episode of ``task`` on ``seed`` at ``out`` (camera-only, as a real
/// camera gives it): the empty scene, then ``placements`` frames with the task's objects
/// placed apart. What ``ObjectBank.build`` and ``train_detector`` take.
#[pyfunction]
#[pyo3(signature = (task, out, *, seed = 0, placements = 4, width = 160, height = 120, overwrite = false))]
#[allow(clippy::too_many_arguments)]
pub fn record_background(
    py: Python<'_>,
    task: &str,
    out: PathBuf,
    seed: u64,
    placements: usize,
    width: u32,
    height: u32,
    overwrite: bool,
) -> PyResult<Background> {
    let kind: TaskKind = task.parse().map_err(PyValueError::new_err)?;
    must_not_exist(&out, overwrite)?;
    let rec = RecordConfig {
        views: 1,
        width,
        height,
        overwrite,
        camera_only: true,
        ..RecordConfig::default()
    };
    let clicks = py
        .detach(|| -> Result<_, String> {
            let s = record::record_background(
                kind,
                &EnvConfig::default(),
                seed,
                placements,
                &rec,
                &out,
                &|_, _| {},
            )
            .map_err(|e| e.to_string())?;
            let r = Recording::open(&out).map_err(|e| e.to_string())?;
            let camera = *r.camera(0).map_err(|e| e.to_string())?;
            let centres = s
                .object_centres
                .get(rec.empty_frames)
                .ok_or("the background episode has no object frame")?;
            r.labels()
                .iter()
                .zip(centres)
                .map(|(label, &c)| {
                    let [x, y] = camera
                        .project_world(c)
                        .ok_or_else(|| format!("'{label}' is behind the camera"))?;
                    Ok((
                        label.clone(),
                        (x.round().max(0.0) as u32, y.round().max(0.0) as u32),
                    ))
                })
                .collect::<Result<BTreeMap<_, _>, String>>()
        })
        .map_err(crate::err)?;
    Ok(Background {
        episode: Py::new(py, Episode::open(py, out)?)?,
        clicks,
    })
}

/// An object bank: the objects cut out of a recording by background subtraction, with their
/// names, that ``dream`` and ``train_detector`` paste onto backgrounds.
#[pyclass(module = "dreamitate", frozen)]
pub struct ObjectBank {
    path: PathBuf,
    inner: dreamitate_dream::ObjectBank,
}

#[pymethods]
impl ObjectBank {
    /// Builds a bank from ``recording`` (an :class:`Episode` or its folder), as
    /// ``dreamitate bank create`` does: frames ``background_frames`` of ``view`` show the empty
    /// scene (several let background subtraction model a noisy sensor), ``frames`` (default:
    /// every other frame) the objects apart. Objects are named
    /// by ``clicks`` (label → ``(x, y)`` in the first of ``frames``), or, without clicks, by
    /// ``labels`` left to right. Writes the bank and its naming picture (``naming_overlay``) to
    /// ``out``.
    #[staticmethod]
    #[pyo3(signature = (
        recording, out, *, clicks = None, labels = None, view = 0, background_frames = vec![0],
        frames = None, allow_border = false, overwrite = false
    ))]
    #[allow(clippy::too_many_arguments)]
    fn build(
        py: Python<'_>,
        recording: &Bound<'_, PyAny>,
        out: PathBuf,
        clicks: Option<BTreeMap<String, (u32, u32)>>,
        labels: Option<Vec<String>>,
        view: usize,
        background_frames: Vec<usize>,
        frames: Option<Vec<usize>>,
        allow_border: bool,
        overwrite: bool,
    ) -> PyResult<Self> {
        let dir = existing_path(recording, "recording")?;
        must_not_exist(&out, overwrite)?;
        let names = match (clicks, labels) {
            (Some(c), None) => {
                LabelSpec::Seeds(c.into_iter().map(|(l, (x, y))| (l, x, y)).collect())
            }
            (None, Some(l)) => LabelSpec::LeftToRight(l),
            (None, None) => {
                return Err(PyValueError::new_err(
                    "name the objects: clicks={label: (x, y)} or labels=[left to right]",
                ));
            }
            (Some(_), Some(_)) => {
                return Err(PyValueError::new_err("give clicks or labels, not both"));
            }
        };
        let inner = py
            .detach(|| -> Result<_, String> {
                let rec = Recording::open(&dir).map_err(|e| e.to_string())?;
                let frames = frames.unwrap_or_else(|| {
                    (0..rec.num_frames())
                        .filter(|f| !background_frames.contains(f))
                        .collect()
                });
                let spec = BankSpec {
                    view,
                    background_frames,
                    frames,
                    names,
                    segment: SegmentConfig::default(),
                    allow_border,
                };
                Ok(build(&rec, &spec, &out).map_err(|e| e.to_string())?.bank)
            })
            .map_err(crate::err)?;
        Ok(Self { path: out, inner })
    }

    /// Opens a bank folder (``bank.json`` and its crops).
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        crate::must_exist(&path, "object bank")?;
        let inner = py
            .detach(|| dreamitate_dream::ObjectBank::load(&path))
            .map_err(crate::err)?;
        Ok(Self { path, inner })
    }

    /// The bank's folder.
    #[getter]
    fn path(&self) -> PathBuf {
        self.path.clone()
    }

    /// The object names, in task order.
    #[getter]
    fn labels(&self) -> Vec<String> {
        self.inner.labels().to_vec()
    }

    /// Number of crops of each label (distractors not counted).
    #[getter]
    fn crops(&self) -> BTreeMap<String, usize> {
        self.inner
            .labels()
            .iter()
            .map(|l| {
                let n = self.inner.crops_of(l).filter(|c| !c.distractor).count();
                (l.clone(), n)
            })
            .collect()
    }

    /// Number of unlabelled distractor crops (arm, hand, clutter).
    #[getter]
    fn distractors(&self) -> usize {
        self.inner.distractors().count()
    }

    /// The picture of which object got which name (written by ``build``), if there is one.
    #[getter]
    fn naming_overlay(&self) -> Option<PathBuf> {
        Some(self.path.join(NAMING_OVERLAY)).filter(|p| p.exists())
    }

    fn __repr__(&self) -> String {
        format!(
            "ObjectBank(path='{}', labels={:?}, crops={})",
            self.path.display(),
            self.inner.labels(),
            self.inner.crops().len()
        )
    }
}

/// A COCO dataset written by ``dream``.
#[pyclass(module = "dreamitate", frozen, get_all)]
pub struct Dataset {
    /// The dataset folder (``annotations.json``, ``images/``, ``depth/``).
    path: PathBuf,
    /// The COCO annotation file.
    annotations_file: PathBuf,
    images: u64,
    annotations: u64,
    /// Pasted objects whose label was dropped for being hidden beyond the occlusion limit.
    dropped_occluded: u64,
    labels: Vec<String>,
    width: u32,
    height: u32,
}

#[pymethods]
impl Dataset {
    fn __repr__(&self) -> String {
        format!(
            "Dataset(path='{}', images={}, annotations={}, size={}x{})",
            self.path.display(),
            self.images,
            self.annotations,
            self.width,
            self.height
        )
    }
}

/// The bank folder of ``bank`` (an :class:`ObjectBank` or a path).
pub(crate) fn bank_dir(bank: &Bound<'_, PyAny>) -> PyResult<PathBuf> {
    existing_path(bank, "object bank")
}

/// Background folders of ``backgrounds`` (episodes, image folders or PNG files).
pub(crate) fn background_dirs(backgrounds: &Bound<'_, PyAny>) -> PyResult<Vec<PathBuf>> {
    let single = backgrounds.hasattr("path")?
        || backgrounds.hasattr("__fspath__")?
        || backgrounds.is_instance_of::<pyo3::types::PyString>();
    let items: Vec<Bound<'_, PyAny>> = if single {
        vec![backgrounds.clone()]
    } else {
        backgrounds.try_iter()?.collect::<PyResult<_>>()?
    };
    if items.is_empty() {
        return Err(PyValueError::new_err("give at least one background"));
    }
    items
        .iter()
        .map(|b| existing_path(b, "background"))
        .collect()
}

/// Dream settings: the library's defaults, or a TOML file of `DreamConfig` fields.
pub(crate) fn dream_config(path: Option<PathBuf>) -> PyResult<DreamConfig> {
    match path {
        None => Ok(DreamConfig::default()),
        Some(p) => {
            crate::must_exist(&p, "dream settings")?;
            DreamConfig::load(&p).map_err(crate::err)
        }
    }
}

/// Dreams ``count`` training images from ``bank`` (an :class:`ObjectBank` or its folder) pasted
/// onto ``backgrounds`` (episodes, image folders or PNG files; frames ``background_frames`` of
/// ``view`` from episodes) and writes them as a COCO dataset at ``out``; returns it. The
/// dataset is the same for a seed whatever the thread count and appears only when complete.
/// ``progress(stage, done, total)`` is called as images are written.
#[pyfunction]
#[pyo3(signature = (
    bank, backgrounds, out, *, count, seed = 0, background_frames = vec![0], view = 0,
    resize = false, config = None, overwrite = false, progress = None
))]
#[allow(clippy::too_many_arguments)]
pub fn dream(
    py: Python<'_>,
    bank: &Bound<'_, PyAny>,
    backgrounds: &Bound<'_, PyAny>,
    out: PathBuf,
    count: u64,
    seed: u64,
    background_frames: Vec<usize>,
    view: usize,
    resize: bool,
    config: Option<PathBuf>,
    overwrite: bool,
    progress: Option<&Bound<'_, PyAny>>,
) -> PyResult<Dataset> {
    let bank = bank_dir(bank)?;
    let backgrounds = background_dirs(backgrounds)?;
    let config = dream_config(config)?;
    must_not_exist(&out, overwrite)?;
    let summary = work::run(py, progress, |hook| -> Result<_, String> {
        let mut inputs = vec![bank.as_path()];
        inputs.extend(backgrounds.iter().map(PathBuf::as_path));
        io::check_output_apart(&out, &inputs).map_err(|e| e.to_string())?;
        let b = dreamitate_dream::ObjectBank::load(&bank).map_err(|e| e.to_string())?;
        let frames = load_backgrounds(&backgrounds, &background_frames, view, resize)
            .map_err(|e| e.to_string())?;
        let dreamer = Dreamer::new(b, frames, config, seed).map_err(|e| e.to_string())?;
        dreamitate_dream::write_dataset(
            &out,
            &dreamer,
            count,
            io::Existing::replace_if(overwrite),
            &|done| hook.progress("dream", done, Some(count)),
        )
        .map_err(|e| e.to_string())
    })?;
    Ok(Dataset {
        annotations_file: summary.dir.join("annotations.json"),
        path: summary.dir,
        images: summary.images,
        annotations: summary.annotations,
        dropped_occluded: summary.dropped_occluded,
        labels: summary.labels,
        width: summary.width,
        height: summary.height,
    })
}
