//! The stage runner: each stage writes into its own folder under a root and is complete once
//! that folder holds `stage.json` (its time and figures), written last and atomically after
//! every other output, so a later call skips exactly the complete stages and reruns an
//! interrupted one (each library writer being atomic itself).

use crate::error::{PipelineError, Result};
use crate::progress::{Progress, Silent};
use dreamitate_core::io;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The file that marks a stage complete.
pub const MARKER: &str = "stage.json";

/// What a finished stage leaves in its `stage.json`: the marker of completion and the figures
/// a report shows.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StageRecord {
    pub name: String,
    pub seconds: f64,
    /// The stage's figures, one of the types of [`crate::figures`], kept as JSON because one
    /// runner and one list hold every stage's: write them with [`Stages::run`], read them
    /// with [`StageRecord::figures_as`].
    pub figures: serde_json::Value,
    /// Found complete from an earlier call rather than run by this one.
    #[serde(skip)]
    pub skipped: bool,
}

impl StageRecord {
    /// The figures as the stage's own type.
    pub fn figures_as<F: DeserializeOwned>(&self) -> Result<F> {
        F::deserialize(&self.figures).map_err(|e| PipelineError::Figures {
            stage: self.name.clone(),
            reason: e.to_string(),
        })
    }
}

/// Runs stages into folders under one root, skipping the complete ones, and keeps their
/// records in the order they were asked for.
pub struct Stages<'p> {
    root: PathBuf,
    records: Vec<StageRecord>,
    progress: &'p dyn Progress,
}

impl Stages<'static> {
    /// Stages under `root` that report no progress.
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Stages::with_progress(root, &Silent)
    }
}

impl<'p> Stages<'p> {
    /// Stages under `root` whose long work reports to `progress`.
    pub fn with_progress(root: impl Into<PathBuf>, progress: &'p dyn Progress) -> Self {
        Self {
            root: root.into(),
            records: Vec::new(),
            progress,
        }
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn progress(&self) -> &'p dyn Progress {
        self.progress
    }

    /// The folder of stage `name`.
    pub fn dir(&self, name: &str) -> PathBuf {
        self.root.join(name)
    }

    /// Every stage run or skipped so far, in order.
    pub fn records(&self) -> &[StageRecord] {
        &self.records
    }

    /// Takes in the records of stages run under another root (one of this root's folders),
    /// their names prefixed with `prefix`, so one report lists every stage a command ran.
    pub fn absorb(&mut self, other: Stages<'_>, prefix: &str) {
        for mut r in other.records {
            r.name = format!("{prefix}{}", r.name);
            self.records.push(r);
        }
    }

    /// The record of stage `name`, once it ran or was found complete.
    pub fn get(&self, name: &str) -> Option<&StageRecord> {
        self.records.iter().find(|r| r.name == name)
    }

    /// The figures of stage `name` as its type, once it ran or was found complete.
    pub fn figures<F: DeserializeOwned>(&self, name: &str) -> Result<Option<F>> {
        self.get(name).map(StageRecord::figures_as).transpose()
    }

    /// Runs `work` into the folder of stage `name` unless that stage is complete; `work`
    /// returns the stage's figures. A stage asked for twice runs once.
    pub fn run<F: Serialize>(
        &mut self,
        name: &str,
        title: &str,
        work: impl FnOnce(&Path) -> Result<F>,
    ) -> Result<()> {
        if self.get(name).is_some() {
            return Ok(());
        }
        let dir = self.dir(name);
        let marker = dir.join(MARKER);
        if marker.exists() {
            let mut rec: StageRecord =
                io::read_json(&marker).map_err(|e| PipelineError::Marker {
                    stage: name.to_string(),
                    path: marker.clone(),
                    reason: e.to_string(),
                })?;
            rec.skipped = true;
            tracing::info!("[{name}] {title}: complete, kept ({:.1} s)", rec.seconds);
            self.records.push(rec);
            return Ok(());
        }
        tracing::info!("[{name}] {title} …");
        std::fs::create_dir_all(&dir)
            .map_err(|e| PipelineError::Invalid(format!("cannot create {}: {e}", dir.display())))?;
        let start = Instant::now();
        let figures = work(&dir).map_err(|e| PipelineError::Stage {
            stage: name.to_string(),
            title: title.to_string(),
            source: Box::new(e),
        })?;
        let rec = StageRecord {
            name: name.to_string(),
            seconds: start.elapsed().as_secs_f64(),
            figures: serde_json::to_value(&figures).map_err(|e| PipelineError::Figures {
                stage: name.to_string(),
                reason: e.to_string(),
            })?,
            skipped: false,
        };
        io::write_json(&marker, &rec)?;
        tracing::info!("[{name}] {title}: done in {:.1} s", rec.seconds);
        self.records.push(rec);
        Ok(())
    }
}

/// The rows of a markdown table of stage times (`| stage | seconds | note |`, header
/// included) and their sum; `kept_note` marks the stages found complete from an earlier call.
pub fn time_table(records: &[StageRecord], kept_note: &str) -> (String, f64) {
    use std::fmt::Write;
    let mut t = String::from("| stage | seconds | |\n|---|---:|---|\n");
    let mut sum = 0.0;
    for s in records {
        sum += s.seconds;
        let note = if s.skipped { kept_note } else { "" };
        let _ = writeln!(t, "| {} | {:.1} | {note} |", s.name, s.seconds);
    }
    (t, sum)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_complete_stage_is_skipped_and_an_interrupted_one_reruns() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().join("stages");
        let mut s = Stages::new(&root);
        s.run("a", "first", |dir| {
            std::fs::write(dir.join("out.txt"), "a").unwrap();
            Ok(serde_json::json!({"n": 1}))
        })
        .unwrap();
        let err = s
            .run("b", "second", |_| -> Result<serde_json::Value> {
                Err(PipelineError::Invalid("killed".into()))
            })
            .unwrap_err();
        assert!(err.to_string().contains("killed"), "{err}");
        assert!(!root.join("b").join(MARKER).exists());

        let mut again = Stages::new(&root);
        let mut ran = Vec::new();
        again
            .run("a", "first", |_| {
                ran.push("a");
                Ok(serde_json::json!({}))
            })
            .unwrap();
        again
            .run("b", "second", |_| {
                ran.push("b");
                Ok(serde_json::json!({"n": 2}))
            })
            .unwrap();
        // Asked twice in one call: runs once.
        again
            .run("b", "second", |_| {
                ran.push("b again");
                Ok(serde_json::json!({}))
            })
            .unwrap();
        assert_eq!(ran, ["b"]);
        let a = again.get("a").unwrap();
        assert!(a.skipped);
        assert_eq!(a.figures["n"], 1);
        assert!(!again.get("b").unwrap().skipped);
        assert_eq!(again.records().len(), 2);
    }

    #[test]
    fn a_corrupt_marker_is_named_with_what_to_do() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        std::fs::create_dir_all(root.join("a")).unwrap();
        std::fs::write(root.join("a").join(MARKER), "{\"name\": \"a\", \"seco").unwrap();
        let err = Stages::new(root)
            .run("a", "first", |_| -> Result<serde_json::Value> {
                panic!("a stage with a marker is not run")
            })
            .unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.starts_with("stage a: its completion marker") && msg.contains("delete it"),
            "{msg}"
        );
    }
}
