//! Python bindings of dreamitate: the native module `dreamitate._native` that the `dreamitate`
//! package (python/) re-exports.
//!
//! The bindings are deliberately thin: every format and stage is the Rust crates' own
//! ([`dreamitate_core::Episode`] and [`dreamitate_core::EpisodeWriter`] for episodes,
//! [`dreamitate_detect::Detector`] for detection, [`dreamitate_imitate::robot::SimRobot`] for
//! the simulated tasks), and this crate only converts between them and NumPy arrays. Long work
//! (reading and writing frames, running the network, stepping physics and rendering) runs with
//! the interpreter detached, so Python threads keep running meanwhile.
//!
//! - [`episode`]: `Episode.open` / `Episode.write`;
//! - [`detector`]: `Detector.load`, `detector(rgb, depth=None)`;
//! - [`record`]: `record_demo`, the simulated demonstration;
//! - [`env`]: `SimEnv` and `SimVecEnv`, what the Gymnasium environments of `dreamitate.gym`
//!   step;
//! - [`bank`]: `record_background`, `ObjectBank`, `dream` (a COCO dataset);
//! - [`phi`]: `states` (φ along a user's frames) and `reward` (Eq. 1 against a
//!   demonstration);
//! - [`learning`]: `train_detector`, `train_embedding`, `learn`, `evaluate`, run by
//!   [`work`] (progress callback, Ctrl-C) on the simulator or a Python [`robot`].

mod arrays;
mod bank;
mod detector;
mod env;
mod episode;
mod learning;
mod phi;
mod record;
mod robot;
mod work;

use pyo3::prelude::*;

pyo3::create_exception!(
    dreamitate,
    DreamitateError,
    pyo3::exceptions::PyException,
    "An error reported by dreamitate's Rust crates (an unreadable episode, a bad model \
     directory, a simulator that cannot be built...), with their message."
);

/// Turns any Rust error into a [`DreamitateError`] carrying its message.
pub(crate) fn err(e: impl std::fmt::Display) -> PyErr {
    DreamitateError::new_err(e.to_string())
}

/// The folder an argument names: an object with a `path` (an `Episode`, an `ObjectBank`, a
/// training's result) or a path itself; a missing one is a `FileNotFoundError` naming it.
pub(crate) fn existing_path(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<std::path::PathBuf> {
    let path: std::path::PathBuf =
        if obj.hasattr("path")? && !obj.is_instance_of::<pyo3::types::PyString>() {
            obj.getattr("path")?.extract()?
        } else {
            obj.extract().map_err(|_| {
                pyo3::exceptions::PyTypeError::new_err(format!(
                    "{what} must be a path (str or os.PathLike) or an object with a .path"
                ))
            })?
        };
    must_exist(&path, what)?;
    Ok(path)
}

/// A `FileNotFoundError` (errno, message, filename) unless `path` exists.
pub(crate) fn must_exist(path: &std::path::Path, what: &str) -> PyResult<()> {
    if path.exists() {
        return Ok(());
    }
    Err(pyo3::exceptions::PyFileNotFoundError::new_err((
        2,
        format!("{what} {} does not exist", path.display()),
        path.display().to_string(),
    )))
}

/// A `FileExistsError` when `out` exists and may not be replaced: refused before any work.
pub(crate) fn must_not_exist(out: &std::path::Path, overwrite: bool) -> PyResult<()> {
    if overwrite || !out.exists() {
        return Ok(());
    }
    Err(pyo3::exceptions::PyFileExistsError::new_err((
        17,
        format!(
            "{} already exists; pass overwrite=True to replace it",
            out.display()
        ),
        out.display().to_string(),
    )))
}

/// The native half of the `dreamitate` package.
#[pymodule(name = "_native")]
fn native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("DreamitateError", m.py().get_type::<DreamitateError>())?;
    m.add_class::<episode::Episode>()?;
    m.add_class::<detector::Detector>()?;
    m.add_class::<detector::Detection>()?;
    m.add_class::<env::SimEnv>()?;
    m.add_class::<env::SimVecEnv>()?;
    m.add_function(wrap_pyfunction!(record::record_demo, m)?)?;
    m.add_class::<bank::Background>()?;
    m.add_class::<bank::ObjectBank>()?;
    m.add_class::<bank::Dataset>()?;
    m.add_function(wrap_pyfunction!(bank::record_background, m)?)?;
    m.add_function(wrap_pyfunction!(bank::dream, m)?)?;
    m.add_class::<phi::States>()?;
    m.add_class::<phi::Reward>()?;
    m.add_function(wrap_pyfunction!(phi::states, m)?)?;
    m.add_function(wrap_pyfunction!(phi::reward, m)?)?;
    m.add_class::<learning::DetectorTraining>()?;
    m.add_class::<learning::DetectorRound>()?;
    m.add_class::<learning::Redream>()?;
    m.add_class::<learning::EmbeddingTraining>()?;
    m.add_class::<learning::Iteration>()?;
    m.add_class::<learning::LearnResult>()?;
    m.add_class::<learning::Rollout>()?;
    m.add_class::<learning::Evaluation>()?;
    m.add_function(wrap_pyfunction!(learning::train_detector, m)?)?;
    m.add_function(wrap_pyfunction!(learning::train_embedding, m)?)?;
    m.add_function(wrap_pyfunction!(learning::learn, m)?)?;
    m.add_function(wrap_pyfunction!(learning::evaluate, m)?)?;
    m.add(
        "TASKS",
        dreamitate_sim::tasks::TaskKind::ALL
            .iter()
            .map(|t| t.name())
            .collect::<Vec<_>>(),
    )?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
