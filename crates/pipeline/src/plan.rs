//! How one task's artefacts are made: a [`TaskPlan`], read from the task's recipe (a TOML data
//! file in `recipes/`, or a user's own) plus the budgets a command sets.

use crate::error::{PipelineError, Result};
use dreamitate_core::{SensorInfo, SensorModel};
use dreamitate_detect::Budget;
use dreamitate_dream::DreamConfig;
use dreamitate_imitate::run::Room;
use dreamitate_sim::env::EnvConfig;
use dreamitate_sim::record::RecordConfig;
use dreamitate_sim::surfaces::SceneStyle;
use dreamitate_sim::tasks::{BlackOut, Occlusion, TaskKind, TaskOptions};
use dreamitate_sim::world::EffectorKind;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Views of the demonstration: the default view plus random ones, for multi-view TCN tubes
/// (the last is held out to measure time ordering).
pub const DEMO_VIEWS: usize = 3;
/// Frames per simulated second of the demonstration (control runs at 2 Hz): dense enough
/// that the TCN's positive window (4 frames) spans half a control step.
pub const DEMO_FPS: f64 = 8.0;
/// The detector's training budget in optimizer steps, both rounds together: steps, not
/// minutes, so that the detector, and every figure after it, is the same on a quiet and on a
/// loaded machine.
pub const DETECTOR_STEPS: u64 = 2_400;
/// Steps of the first round, on the object bank alone over the empty scene: enough for the
/// detector to find the task objects in the demonstration, so that what else moves there
/// (arm, hand, clutter) can be cut out as distractors for the second round. Not tuned.
pub const FIRST_ROUND_STEPS: u64 = 800;
/// The cap on the detector's wall-clock time over both rounds, the safety net of the step
/// budget on a slow or loaded machine: past it, a round stops at its last checkpoint and the
/// stage's figures say it was cut short.
pub const DETECTOR_MAX_MINUTES: f64 = 12.0;
/// Fine-tuning steps of one re-dreaming round.
pub const REDREAM_STEPS: u64 = 200;
/// Training steps of the time-contrastive networks.
pub const EMBED_STEPS: usize = 300;
/// Seeds of the extra demonstrations a plan may ask for start here, far from every
/// demonstration, trial and evaluation seed the commands use.
pub const EXTRA_DEMO_SEED: u64 = 300;

/// The per-task part of a plan, as a recipe file gives it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Recipe {
    pub task: TaskKind,
    /// Who demonstrates: the robot, or the hand (the human stand-in).
    pub demonstrator: EffectorKind,
    /// Black-out patches in the demonstration's frames.
    #[serde(default)]
    pub blackout: Option<BlackOut>,
    /// Partial occlusion (the paper's), or `full` / `full-late`: a moving screen hides the
    /// carried object completely from the default camera mid-carry / over the placement.
    #[serde(default, skip_serializing_if = "Occlusion::is_partial")]
    pub occlusion: Occlusion,
    /// How the detector's training images are dreamed; omitted keys take the library's
    /// defaults.
    #[serde(default)]
    pub dream: DreamConfig,
    /// What the clutter stage takes an object the effector never carries to be in a
    /// demonstration frame where the first-round detector loses it at its rest.
    #[serde(default, skip_serializing_if = "LostRest::is_skip")]
    pub lost_rest: LostRest,
}

impl Recipe {
    /// The built-in recipe of `task` (`recipes/<task>.toml`).
    pub fn builtin(task: TaskKind) -> Result<Self> {
        let text = match task {
            TaskKind::BlockOnBlock => include_str!("../recipes/block-on-block.toml"),
            TaskKind::BlockInBowl => include_str!("../recipes/block-in-bowl.toml"),
            TaskKind::RingOnTower => include_str!("../recipes/ring-on-tower.toml"),
        };
        let recipe = Self::parse(task.name(), text)?;
        if recipe.task != task {
            return Err(PipelineError::Recipe {
                name: task.name().into(),
                message: format!("names the task {}", recipe.task.name()),
            });
        }
        Ok(recipe)
    }

    /// A recipe file of the user's.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| PipelineError::Recipe {
            name: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::parse(&path.display().to_string(), &text)
    }

    fn parse(name: &str, text: &str) -> Result<Self> {
        let recipe: Recipe = toml::from_str(text).map_err(|e| PipelineError::Recipe {
            name: name.into(),
            message: e.to_string(),
        })?;
        recipe.dream.validate().map_err(|e| PipelineError::Recipe {
            name: name.into(),
            message: e.to_string(),
        })?;
        Ok(recipe)
    }
}

/// How one task's artefacts are made.
#[derive(Debug, Clone)]
pub struct TaskPlan {
    pub recipe: Recipe,
    /// Seed of the demonstration and the background, and of every random choice but the
    /// detector's.
    pub seed: u64,
    /// Seed of the detector's weights and dreamed images: varied apart from `seed` so that a
    /// figure can show the spread one detector instance against another gives.
    pub detector_seed: u64,
    /// Steps of the detector's first round (bank alone, empty scene).
    pub first_round_steps: u64,
    /// The detector's second round, with the demonstration's clutter.
    pub detector_budget: Budget,
    /// A wall-clock cap on the detector's training over both rounds (see
    /// [`DETECTOR_MAX_MINUTES`]); `None`: no cap.
    pub detector_max_minutes: Option<f64>,
    pub embed_steps: usize,
    /// Extra demonstrations recorded camera-only and cut into clutter like the demonstration
    /// (0: the demonstration alone, as the method has).
    pub extra_demos: usize,
    /// Rounds of re-dreaming on the demonstration after the detector's training (0: none).
    /// Off by default until its effect is measured against a control out of sample.
    pub redream_rounds: usize,
    /// Fine-tuning steps of each re-dreaming round.
    pub redream_steps: u64,
    /// The sensor model the recordings' images pass through (ideal: the renderer's exact
    /// images); the learner's rollouts see through the demonstration's, so both match.
    pub sensor: SensorInfo,
    /// The table, wall and light of the recordings (flat: the plain scene the imitation
    /// figures are measured on; textured: photographs and a seeded light, drawn from `seed`).
    pub scene: SceneStyle,
}

/// The clutter stage's rule for a task object the effector never carries, in a frame where
/// the first-round detector has no confident candidate at the object's rest (see
/// `artefacts::clutter`). Such frames are where the arm reaches over the object: a bank-only
/// detector loses a bowl under the arm, and skipping those frames leaves the second round
/// without the arm's crops and scenes of the placement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LostRest {
    /// The frame gives nothing (the rule every reported detector was trained with).
    #[default]
    Skip,
    /// The object still stands at its rest: the rest's region explains it, and the frame
    /// gives its scene and crops.
    Stays,
}

impl LostRest {
    fn is_skip(&self) -> bool {
        *self == Self::Skip
    }
}

impl std::str::FromStr for LostRest {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "skip" => Ok(Self::Skip),
            "stays" => Ok(Self::Stays),
            _ => Err(format!("unknown rule '{s}' (choices: skip, stays)")),
        }
    }
}

impl TaskPlan {
    /// The built-in recipe of `task` with the default budgets.
    pub fn for_task(task: TaskKind, seed: u64) -> Result<Self> {
        Ok(Self {
            recipe: Recipe::builtin(task)?,
            seed,
            detector_seed: seed,
            first_round_steps: FIRST_ROUND_STEPS,
            detector_budget: Budget::Steps(DETECTOR_STEPS - FIRST_ROUND_STEPS),
            detector_max_minutes: Some(DETECTOR_MAX_MINUTES),
            embed_steps: EMBED_STEPS,
            extra_demos: 0,
            redream_rounds: 0,
            redream_steps: REDREAM_STEPS,
            sensor: SensorInfo {
                model: SensorModel::Ideal,
                jpeg_quality: None,
            },
            scene: SceneStyle::Flat,
        })
    }

    pub fn task(&self) -> TaskKind {
        self.recipe.task
    }

    /// Splits a total step budget over the two rounds, the first keeping its share of the
    /// default split (a third), at least one step each.
    pub fn set_detector_steps(&mut self, total: u64) -> Result<()> {
        if total < 2 {
            return Err(PipelineError::Invalid(format!(
                "the detector needs at least 2 steps (one per round), not {total}"
            )));
        }
        let first = (total * FIRST_ROUND_STEPS / DETECTOR_STEPS).clamp(1, total - 1);
        self.first_round_steps = first;
        self.detector_budget = Budget::Steps(total - first);
        Ok(())
    }

    /// `rec` recording in the plan's room: its scene style, with the table, wall and light
    /// drawn from the plan's seed whatever the episode's own (a trial, an extra demonstration
    /// of another seed), as every recording of one session is made at one table. Flat leaves
    /// the pixels as they were.
    pub fn in_room(&self, rec: RecordConfig) -> RecordConfig {
        RecordConfig {
            scene: self.scene,
            scene_seed: Some(self.seed),
            ..rec
        }
    }

    /// The room a learner's rollouts are seen in, for its [`RunSpec`]'s `scene`: the
    /// recordings' room where they are textured (a camera-only demonstration keeps no record
    /// of it), `None` for flat, so a flat run's `run.json` is written as before.
    ///
    /// [`RunSpec`]: dreamitate_imitate::run::RunSpec
    pub fn room(&self) -> Option<Room> {
        (self.scene != SceneStyle::Flat).then_some(Room {
            style: self.scene,
            seed: self.seed,
        })
    }

    /// The simulated scene a demonstrator of `effector` acts in.
    pub fn scene(&self, effector: EffectorKind) -> EnvConfig {
        EnvConfig {
            effector,
            options: TaskOptions {
                blackout: self.recipe.blackout,
                occlusion: self.recipe.occlusion,
                ..TaskOptions::default()
            },
            ..EnvConfig::default()
        }
    }
}

/// The detector's time cap (minutes) from the command line, refused as the training would
/// refuse it, before any stage runs.
pub fn parse_cap(s: &str) -> std::result::Result<f64, String> {
    check_cap(s.parse().map_err(|e| format!("'{s}': {e}"))?)
}

pub(crate) fn check_cap(m: f64) -> std::result::Result<f64, String> {
    if m.is_finite() && m > 0.0 {
        Ok(m)
    } else {
        Err(format!(
            "the detector's time cap must be a positive number of minutes, not {m}"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plans_follow_the_paper_per_task() {
        let rot = TaskPlan::for_task(TaskKind::RingOnTower, 0).unwrap();
        assert_eq!(rot.recipe.demonstrator, EffectorKind::Hand);
        assert_eq!(rot.recipe.blackout, None);
        let bib = TaskPlan::for_task(TaskKind::BlockInBowl, 0).unwrap();
        assert_eq!(bib.recipe.demonstrator, EffectorKind::Robot);
        assert_eq!(
            bib.scene(EffectorKind::Hand).options.blackout,
            Some(BlackOut {
                count: 4,
                max_size: 16
            })
        );
        let bob = TaskPlan::for_task(TaskKind::BlockOnBlock, 0).unwrap();
        for plan in [&bob, &bib, &rot] {
            assert_eq!(plan.recipe.dream.held_probability, 0.4);
            assert_eq!(plan.recipe.dream.holders, ["holder"]);
            assert_eq!(plan.extra_demos, 0, "the demonstration alone by default");
        }
        // Only the carried object, never the anchor, is dreamed held.
        assert_eq!(bob.recipe.dream.held_labels, ["red_cube"]);
        assert_eq!(bib.recipe.dream.held_labels, ["red_cube"]);
        assert_eq!(rot.recipe.dream.held_labels, ["ring"]);
    }

    #[test]
    fn a_recipe_names_its_occlusion_and_the_scene_takes_it() {
        let text = "task = \"block-in-bowl\"\ndemonstrator = \"robot\"\nocclusion = \"full\"\n";
        let mut plan = TaskPlan::for_task(TaskKind::BlockInBowl, 0).unwrap();
        assert_eq!(plan.recipe.occlusion, Occlusion::Partial);
        plan.recipe = Recipe::parse("mine", text).unwrap();
        assert_eq!(
            plan.scene(EffectorKind::Robot).options.occlusion,
            Occlusion::Full
        );
        assert!(Recipe::parse("mine", &text.replace("full", "most")).is_err());
    }

    #[test]
    fn a_recipe_names_its_lost_rest_rule_and_only_block_in_bowl_keeps_a_lost_bowl() {
        for task in TaskKind::ALL {
            let rule = Recipe::builtin(task).unwrap().lost_rest;
            let measured = task == TaskKind::BlockInBowl;
            assert_eq!(rule == LostRest::Stays, measured, "{task:?}");
        }
        let text = "task = \"block-in-bowl\"\ndemonstrator = \"robot\"\nlost_rest = \"stays\"\n";
        assert_eq!(
            Recipe::parse("mine", text).unwrap().lost_rest,
            LostRest::Stays
        );
        assert!(Recipe::parse("mine", &text.replace("stays", "stay")).is_err());
        assert_eq!("skip".parse::<LostRest>(), Ok(LostRest::Skip));
        assert_eq!("stays".parse::<LostRest>(), Ok(LostRest::Stays));
        let err = "stay".parse::<LostRest>().unwrap_err();
        assert!(err.contains("skip, stays"), "{err}");
    }

    #[test]
    fn a_recipe_with_an_unknown_key_or_task_is_refused_by_name() {
        let err = Recipe::parse(
            "mine",
            "task = \"block-on-block\"\ndemonstrator = \"robot\"\ncolour = 1\n",
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.starts_with("recipe mine:") && err.contains("colour"),
            "{err}"
        );
        let err = Recipe::parse(
            "mine",
            "task = \"block-on-bowl\"\ndemonstrator = \"robot\"\n",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("block-on-bowl"), "{err}");
        let err = Recipe::parse(
            "mine",
            "task = \"block-on-block\"\ndemonstrator = \"robot\"\n[dream]\nheld_probability = 2.0\n",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("held_probability"), "{err}");
    }

    #[test]
    fn a_total_budget_keeps_the_rounds_share() {
        let mut p = TaskPlan::for_task(TaskKind::BlockOnBlock, 0).unwrap();
        p.set_detector_steps(2_400).unwrap();
        assert_eq!(
            (p.first_round_steps, p.detector_budget),
            (800, Budget::Steps(1_600))
        );
        p.set_detector_steps(3).unwrap();
        assert_eq!(
            (p.first_round_steps, p.detector_budget),
            (1, Budget::Steps(2))
        );
        assert!(p.set_detector_steps(1).is_err());
    }
}
