//! A page a person looks at instead of reading numbers: `report.html` in a run folder, built
//! from the files the run wrote there (stage records, episodes, the object bank, the detector,
//! reward and learning records), with the episodes as animated PNGs and the plots as SVG in
//! the page.
//!
//! The page is self-contained in its folder: every link is relative (the page's own images
//! go to [`FILES`] beside it), nothing is fetched from the network and the only script is a
//! few lines that record images that failed to load (a browser test reads them back).
//!
//! - [`anim`]: animated PNGs of frame sequences;
//! - [`html`]: the page builder;
//! - [`episode`]: an episode's page and its animations;
//! - [`quickstart`]: the page of a quickstart run folder;
//! - [`experiment`]: the page of an `experiment` output folder;
//! - [`run`]: the page of a learning run folder (`learn`, `evaluate`);
//! - [`detector`]: the page of a detector evaluation (`detector eval --report`);
//! - [`links`]: the relative links of a written page, for checking them;
//! - [`track`]: tracked centroids and coasted / re-acquired frames drawn over the frames;
//! - [`browser`]: a page opened in headless Chromium (what loaded, the console, a screenshot).

pub mod anim;
pub mod browser;
pub mod detector;
pub mod episode;
pub mod experiment;
pub mod html;
pub mod links;
pub mod quickstart;
pub mod run;
pub mod track;

use std::path::{Path, PathBuf};

/// The page's file name in its folder.
pub const PAGE: &str = "report.html";
/// The folder beside the page that holds the images made for it.
pub const FILES: &str = "report-files";

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Core(#[from] dreamitate_core::CoreError),
    #[error(transparent)]
    Plot(#[from] dreamitate_plot::PlotError),
    #[error(transparent)]
    Detect(#[from] dreamitate_detect::DetectError),
    #[error(transparent)]
    Dream(#[from] dreamitate_dream::DreamError),
    #[error(transparent)]
    Pipeline(#[from] dreamitate_pipeline::PipelineError),
    #[error("{}: {what}", path.display())]
    Input { path: PathBuf, what: String },
}

impl ReportError {
    fn input(path: &Path, what: impl Into<String>) -> Self {
        ReportError::Input {
            path: path.to_owned(),
            what: what.into(),
        }
    }
}

pub type Result<T, E = ReportError> = std::result::Result<T, E>;

/// Writes a page into `dir`: `build` fills the staging folder of [`FILES`] (its images) and
/// returns the page's HTML; the files are moved into place and the page written atomically
/// after it, so a failed build leaves any earlier page and its files as they were.
pub(crate) fn write_page(
    dir: &Path,
    build: impl FnOnce(&Path) -> Result<String>,
) -> Result<PathBuf> {
    use dreamitate_core::io::{Existing, StagedDir};
    let staged = StagedDir::create(&dir.join(FILES), Existing::Replace)?;
    let html = build(staged.path())?;
    let _lock = staged.commit()?;
    let page = dir.join(PAGE);
    dreamitate_core::io::write_atomic(&page, html.as_bytes())?;
    Ok(page)
}

/// Reads a JSON file the run wrote, typed.
pub(crate) fn read<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    Ok(dreamitate_core::io::read_json(path)?)
}
