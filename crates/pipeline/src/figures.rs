//! What each stage leaves in its `stage.json` as its figures, one type per stage: the stages
//! write these and the quickstart's text report, its page and the later stages read them
//! back, so a figure renamed or dropped on one side fails to compile on the other instead of
//! reading as a missing value at run time.
//!
//! The JSON is the one the stages wrote as untyped maps before these types existed (the
//! same keys; [`crate::StageRecord`] keeps figures as a JSON map, whose keys are written in
//! sorted order whatever a type's field order), so a run folder made by the build before
//! them resumes and reports as it did. Each type refuses keys it does not know: a figure
//! file of another shape is an error that names its stage rather than a silent default.
//!
//! The quickstart's own stages (trials, evaluations, reward, learning; their names are in
//! `dreamitate_report::quickstart::stage`) are here too, beside the pipeline's, so every
//! stage's figures are defined in one place.

use crate::artefacts::Click;
use dreamitate_imitate::run::PerceptionKind;
use dreamitate_sim::tasks::BlackOut;
use dreamitate_sim::world::EffectorKind;
use serde::{Deserialize, Deserializer, Serialize};
use std::path::PathBuf;

/// A float figure that may not be finite (a loss that diverged, a spread of zero): JSON has
/// no such number and serde_json writes it as null, which reads back here as NaN.
fn nan_if_null<'de, D: Deserializer<'de>, T: Deserialize<'de> + Float>(
    d: D,
) -> Result<T, D::Error> {
    Ok(Option::<T>::deserialize(d)?.unwrap_or(T::NAN))
}

/// The float types of figures.
trait Float {
    const NAN: Self;
}

impl Float for f32 {
    const NAN: Self = f32::NAN;
}

impl Float for f64 {
    const NAN: Self = f64::NAN;
}

/// The demonstration's recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemoFigures {
    pub frames: usize,
    pub views: usize,
    pub success: Option<bool>,
    pub demonstrator: EffectorKind,
    pub blackout: Option<BlackOut>,
    /// Where the simulator set the task objects at the start, (x, y) each: the scene the
    /// quickstart's trials are set up around (not an input of any stage).
    pub start_xy: Option<Vec<[f64; 2]>>,
}

/// The background episode and the clicks that name its objects.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BackgroundFigures {
    pub frames: usize,
    pub views: usize,
    pub clicks: Vec<Click>,
}

/// The object bank cut out by background subtraction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BankFigures {
    pub crops: usize,
    pub labels: Vec<String>,
    /// The naming overlay (which object got which name).
    pub overlay: PathBuf,
}

/// A detector training round: the first (`detector-bank`, on the bank alone) or the second
/// (`detector`, with the demonstration's clutter), which adds the fields marked second-round.
///
/// One type for both rounds, the second-round fields optional and left out of the first
/// round's JSON, because the report reads the rounds alike (steps, time, losses, cap).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorFigures {
    /// The step of the checkpoint the model folder holds.
    pub steps: u64,
    pub planned_steps: u64,
    /// The steps this session's training reached (past `steps` when a cap stopped it after
    /// its last checkpoint).
    pub reached_steps: u64,
    /// The time cap stopped the run before its planned steps.
    pub cut_short: bool,
    /// The cap this round ran under, minutes (what the earlier rounds left of the plan's).
    pub max_minutes: Option<f64>,
    /// Training time over every session of the run, seconds.
    #[serde(deserialize_with = "nan_if_null")]
    pub train_seconds: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub first_loss: f32,
    #[serde(deserialize_with = "nan_if_null")]
    pub last_loss: f32,
    /// Background images dreamed over.
    pub backgrounds: usize,
    /// Second round: the first round's step budget.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub first_round_steps: Option<u64>,
    /// Second round: the first round's training time, seconds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub first_round_seconds: Option<f64>,
    /// Second round: the recipe's probability that a dreamed object is held.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held_probability: Option<f32>,
    /// Second round: the labels that may be dreamed held.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held_labels: Option<Vec<String>>,
    /// Second round: holder crops (arm or hand) in the bank.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub holder_crops: Option<usize>,
}

/// The clutter cut from the demonstration for the second round.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClutterFigures {
    pub extra_demos: usize,
    /// Frames cut (a task object found confidently in each).
    pub frames: usize,
    /// Frames skipped: some task object not found confidently.
    pub skipped_frames: usize,
    /// Distractor crops that touched a task object.
    pub holders: usize,
    /// Distractor crops that touched none.
    pub clutter: usize,
    /// `holders + clutter`.
    pub distractors: usize,
    /// Painted-out scenes written.
    pub scenes: usize,
    /// Confident detections of an object the effector never carries that lay away from where
    /// it rests (the arm scored as the bowl): left in the foreground and cut as distractors
    /// (`None` in figures of builds before the rule).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub elsewhere: Option<usize>,
}

/// The re-dreaming loop on the demonstration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RedreamFigures {
    pub rounds: usize,
    /// Crops cut into the bank over every round.
    pub crops: usize,
    /// Per label, frames with a confident detection before the first round (`None`: no
    /// round ran).
    pub confident_frames_before: Option<Vec<(String, usize)>>,
    pub confident_frames_after: Vec<(String, usize)>,
    /// Frames of the view the coverage counts.
    pub frames: Option<usize>,
}

/// A time-contrastive network (the object embedding or the frame-wide one).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EmbeddingFigures {
    pub steps: usize,
    #[serde(deserialize_with = "nan_if_null")]
    pub first_loss: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub final_loss: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub train_order_accuracy: f64,
    pub heldout_order_accuracy: Option<f64>,
    pub heldout_view: usize,
    pub tubes: usize,
}

/// The quickstart's evaluation of the bank's masks against ground truth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BankEvalFigures {
    #[serde(deserialize_with = "nan_if_null")]
    pub iou_mean: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub iou_min: f64,
}

/// One recorded trial of the quickstart.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrialFigures {
    pub frames: usize,
    pub success: Option<bool>,
}

/// The quickstart's correct and wrong trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrialsFigures {
    pub trial_correct: TrialFigures,
    pub trial_wrong: TrialFigures,
}

/// The detector on the quickstart's held-out trial frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalFigures {
    pub images: usize,
    /// The AP table as printed.
    pub table: String,
    #[serde(deserialize_with = "nan_if_null")]
    pub overall_box_ap: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub overall_box_ap50: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub overall_mask_ap: f64,
    /// Overlay images on the demonstration, relative to the run folder.
    pub overlays: Vec<String>,
}

/// One trial's reward per step against the demonstration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardCurve {
    #[serde(deserialize_with = "nan_if_null")]
    pub mean: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub std: f64,
    /// The reward at the last step, where the placement shows.
    #[serde(rename = "final")]
    #[serde(deserialize_with = "nan_if_null")]
    pub last: f64,
}

/// The reward of the correct and the wrong trial under one perception.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerceptionReward {
    pub correct: RewardCurve,
    pub wrong: RewardCurve,
    /// Mean reward of the correct trial minus the wrong one's.
    #[serde(deserialize_with = "nan_if_null")]
    pub gap: f64,
    /// The gap over the pooled spread of the two curves.
    #[serde(deserialize_with = "nan_if_null")]
    pub discrimination: f64,
    /// The reward plot, relative to the run folder.
    pub plot: String,
    /// Values of φ per frame.
    pub state_dims: usize,
}

/// The quickstart's state and reward stage, keyed by perception: the detector, the method's
/// only one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardFigures {
    pub detector: PerceptionReward,
}

/// The quickstart's learning with PILQR and its test starts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnFigures {
    pub iterations: usize,
    pub samples: usize,
    /// Test starts evaluated.
    pub starts: usize,
    pub successes: usize,
    #[serde(deserialize_with = "nan_if_null")]
    pub success_rate: f64,
    /// Mean cost and successes per iteration, as printed.
    pub per_iteration: String,
    pub perception: PerceptionKind,
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::de::DeserializeOwned;

    /// `json`, a stage's figures as the build before these types wrote them, reads as `F` and
    /// writes back to the same bytes.
    fn check<F: Serialize + DeserializeOwned>(stage: &str, json: &str) {
        let old: serde_json::Value = serde_json::from_str(json).unwrap();
        let typed: F =
            serde_json::from_value(old.clone()).unwrap_or_else(|e| panic!("{stage}: {e}"));
        let new = serde_json::to_value(&typed).unwrap();
        assert_eq!(
            serde_json::to_string_pretty(&new).unwrap(),
            serde_json::to_string_pretty(&old).unwrap(),
            "{stage}"
        );
    }

    /// Taken from the `stage.json` files of a quickstart made by the build before (the eval
    /// table and the overlays shortened, the bank's folder made relative).
    #[test]
    fn figures_of_the_previous_build_read_and_write_back_byte_identical() {
        check::<DemoFigures>(
            "demo",
            r#"{"blackout":null,"demonstrator":"robot","frames":81,"start_xy":[[0.020706094801425934,0.0010155329946428537],[0.0754004493355751,-0.11766248941421509]],"success":true,"views":3}"#,
        );
        check::<BackgroundFigures>(
            "background",
            r#"{"clicks":[{"label":"blue_cube","x":115,"y":86},{"label":"red_cube","x":50,"y":57}],"frames":5,"views":1}"#,
        );
        check::<BankFigures>(
            "bank",
            r#"{"crops":8,"labels":["blue_cube","red_cube"],"overlay":"qs/bank/bank/naming.png"}"#,
        );
        check::<DetectorFigures>(
            "detector-bank",
            r#"{"backgrounds":1,"cut_short":false,"first_loss":27.037025451660156,"last_loss":12.975702285766602,"max_minutes":12.0,"planned_steps":10,"reached_steps":10,"steps":10,"train_seconds":6.541813656}"#,
        );
        check::<ClutterFigures>(
            "clutter",
            r#"{"clutter":0,"distractors":0,"extra_demos":0,"frames":0,"holders":0,"scenes":0,"skipped_frames":41}"#,
        );
        check::<DetectorFigures>(
            "detector",
            r#"{"backgrounds":1,"cut_short":false,"first_loss":11.263097763061523,"first_round_seconds":6.541813656,"first_round_steps":10,"held_labels":["red_cube"],"held_probability":0.4000000059604645,"holder_crops":0,"last_loss":5.5020904541015625,"max_minutes":11.8909697724,"planned_steps":20,"reached_steps":20,"steps":20,"train_seconds":11.469388632}"#,
        );
        check::<RedreamFigures>(
            "redream",
            r#"{"confident_frames_after":[["blue_cube",23],["red_cube",81]],"confident_frames_before":[["blue_cube",0],["red_cube",5]],"crops":2,"frames":81,"rounds":1}"#,
        );
        check::<EmbeddingFigures>(
            "embedding",
            r#"{"final_loss":0.922559380531311,"first_loss":1.7078931331634521,"heldout_order_accuracy":0.801,"heldout_view":2,"steps":10,"train_order_accuracy":0.8495,"tubes":6}"#,
        );
        check::<BankEvalFigures>("bank-eval", r#"{"iou_mean":1.0,"iou_min":1.0}"#);
        check::<TrialsFigures>(
            "trials",
            r#"{"trial_correct":{"frames":21,"success":true},"trial_wrong":{"frames":21,"success":false}}"#,
        );
        check::<EvalFigures>(
            "detector-eval",
            r#"{"images":84,"overall_box_ap":0.2528125421059641,"overall_box_ap50":0.5437193924526951,"overall_mask_ap":0.4712885815222588,"overlays":["detector-eval/overlays/demo-000000.png","detector-eval/overlays/demo-000016.png"],"table":"label  objs  boxAP\nall  168  0.253\n\n70-100 %  0  NaN\n"}"#,
        );
        check::<RewardFigures>(
            "reward",
            r#"{"detector":{"correct":{"final":-6.885850373259967,"mean":-4.358257836465719,"std":2.8638173793801105},"discrimination":-0.27683785519671805,"gap":-0.7303611680267301,"plot":"reward/reward-detector.png","state_dims":67,"wrong":{"final":-6.386420047292009,"mean":-3.627896668438989,"std":2.391450576026963}}}"#,
        );
        check::<LearnFigures>(
            "learn",
            r#"{"iterations":1,"per_iteration":"0: 2.846, 0/15","perception":"detector","samples":15,"starts":2,"success_rate":1.0,"successes":2}"#,
        );
    }

    #[test]
    fn an_unknown_or_missing_figure_is_refused_by_name() {
        let e =
            serde_json::from_str::<BankEvalFigures>(r#"{"iou_mean":1.0,"iou_min":0.5,"iou":2}"#)
                .unwrap_err()
                .to_string();
        assert!(e.contains("unknown field `iou`"), "{e}");
        let e = serde_json::from_str::<BankEvalFigures>(r#"{"iou_mean":1.0}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing field `iou_min`"), "{e}");
    }

    #[test]
    fn a_float_that_is_not_finite_writes_null_and_reads_back_as_nan() {
        let f = BankEvalFigures {
            iou_mean: f64::NAN,
            iou_min: 0.5,
        };
        let v = serde_json::to_value(&f).unwrap();
        assert!(v["iou_mean"].is_null(), "{v}");
        let back: BankEvalFigures = serde_json::from_value(v).unwrap();
        assert!(back.iou_mean.is_nan());
        assert_eq!(back.iou_min, 0.5);
    }

    #[test]
    fn the_first_detector_round_writes_no_second_round_keys() {
        let first: DetectorFigures = serde_json::from_str(
            r#"{"backgrounds":1,"cut_short":false,"first_loss":2.5,"last_loss":1.5,
                "max_minutes":null,"planned_steps":10,"reached_steps":10,"steps":10,
                "train_seconds":6.5}"#,
        )
        .unwrap();
        assert_eq!(first.first_round_steps, None);
        let keys: Vec<String> = serde_json::to_value(&first)
            .unwrap()
            .as_object()
            .unwrap()
            .keys()
            .cloned()
            .collect();
        assert_eq!(keys.len(), 9, "{keys:?}");
        assert!(
            !keys
                .iter()
                .any(|k| k.starts_with("first_round") || k.starts_with("held"))
        );
    }
}
