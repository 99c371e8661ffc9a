//! The paper's reward experiments (Fig. 3 and 4): how clearly a reward tells a correct
//! execution of a task from a wrong one, and the part weights that keep one part of φ from
//! drowning the other.

use crate::error::{EmbedError, Result};
use crate::state::{BlockKind, FrameState};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Mean, spread and last value of one execution's per-step reward curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CurveStats {
    pub mean: f64,
    /// Population standard deviation over the steps.
    pub std: f64,
    pub last: f64,
    pub steps: usize,
}

/// Statistics of a reward curve; an empty or non-finite curve is an error.
pub fn curve_stats(rewards: &[f64]) -> Result<CurveStats> {
    if rewards.is_empty() || rewards.iter().any(|r| !r.is_finite()) {
        return Err(EmbedError::NotEnoughData(
            "a reward curve needs at least one step and finite rewards".into(),
        ));
    }
    let n = rewards.len() as f64;
    let mean = rewards.iter().sum::<f64>() / n;
    let var = rewards.iter().map(|r| (r - mean) * (r - mean)).sum::<f64>() / n;
    Ok(CurveStats {
        mean,
        std: var.sqrt(),
        last: rewards[rewards.len() - 1],
        steps: rewards.len(),
    })
}

/// How clearly one reward separates a correct execution from a wrong one.
///
/// Both executions are scored against the same demonstration, one reward per control step
/// (Eq. 1). With `m` the mean over an execution's steps and `σ` the population standard
/// deviation of its per-step rewards about that mean (the spread *within* one execution),
///
/// `score = (m_correct − m_wrong) / spread`, `spread = sqrt((σ_correct² + σ_wrong²) / 2)`,
///
/// the pooled within-execution standard deviation (Cohen's d over steps). The score has no
/// unit, so rewards of different scales (appearance in embedding units, spatial in metres)
/// compare: above 1 the gap between the executions is larger than the reward's own swing over
/// an episode; at or below 0 the wrong execution is rewarded as much or more.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Discrimination {
    pub correct: CurveStats,
    pub wrong: CurveStats,
    /// `m_correct − m_wrong`.
    pub gap: f64,
    pub spread: f64,
    /// `gap / spread`; infinite (with the gap's sign) when both curves are flat.
    pub score: f64,
}

pub fn discrimination(correct: &[f64], wrong: &[f64]) -> Result<Discrimination> {
    let (c, w) = (curve_stats(correct)?, curve_stats(wrong)?);
    let gap = c.mean - w.mean;
    let spread = (0.5 * (c.std * c.std + w.std * w.std)).sqrt();
    let score = if spread > 0.0 {
        gap / spread
    } else if gap == 0.0 {
        0.0
    } else {
        gap.signum() * f64::INFINITY
    };
    Ok(Discrimination {
        correct: c,
        wrong: w,
        gap,
        spread,
        score,
    })
}

/// Part weights that give every kind of block of φ the same variation over the demonstration.
///
/// Appearance vectors are unit length (squared distances up to 4 per object) while spatial
/// offsets are in metres (a few centimetres over a task), so at equal weights the reward is
/// nearly all appearance. For each block kind `k` let `V_k` be the summed variance, over the
/// demonstration's steps, of all values of that kind; the weight of kind `k` is
/// `sqrt(V_ref / V_k)` with `reference` (weight 1) keeping α and β's meaning for it. Only
/// the demonstration is used, so the weights exist before any trial is run and cannot be
/// tuned to the wrong executions they are then judged on. A kind that does not vary over the
/// demonstration gets no weight (it carries no information about the task's progress).
pub fn balanced_part_weights(
    demo: &[FrameState],
    reference: BlockKind,
) -> Result<BTreeMap<BlockKind, f64>> {
    let steps = crate::state::step_states(demo);
    let Some(first) = steps.first() else {
        return Err(EmbedError::NotEnoughData(
            "the demonstration has no frames".into(),
        ));
    };
    let mut variance: BTreeMap<BlockKind, f64> = BTreeMap::new();
    for (b, block) in first.state.blocks.iter().enumerate() {
        let mut v = 0.0;
        for d in 0..block.values.len() {
            let xs: Vec<f64> = steps
                .iter()
                .map(|s| {
                    s.state
                        .blocks
                        .get(b)
                        .and_then(|bl| bl.values.get(d))
                        .copied()
                })
                .collect::<Option<_>>()
                .ok_or_else(|| {
                    EmbedError::Layout("the demonstration's states differ in layout".into())
                })?;
            let n = xs.len() as f64;
            let m = xs.iter().sum::<f64>() / n;
            v += xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n;
        }
        *variance.entry(block.kind).or_default() += v;
    }
    let v_ref = *variance.get(&reference).ok_or_else(|| {
        EmbedError::Config(format!(
            "the state has no '{reference}' blocks to balance against"
        ))
    })?;
    if v_ref <= 0.0 {
        return Err(EmbedError::NotEnoughData(format!(
            "the '{reference}' blocks do not vary over the demonstration"
        )));
    }
    Ok(variance
        .into_iter()
        .map(|(k, v)| {
            let w = if v > 0.0 { (v_ref / v).sqrt() } else { 0.0 };
            (k, w)
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state::{Block, BlockKind, State};

    #[test]
    fn discrimination_is_the_gap_over_the_pooled_spread() {
        // Correct: mean -1, σ = 1; wrong: mean -4, σ = 2 (population).
        let d = discrimination(&[0.0, -2.0], &[-2.0, -6.0]).unwrap();
        assert_eq!((d.correct.mean, d.correct.std), (-1.0, 1.0));
        assert_eq!((d.wrong.mean, d.wrong.std, d.wrong.last), (-4.0, 2.0, -6.0));
        assert!((d.gap - 3.0).abs() < 1e-12);
        assert!((d.spread - 2.5f64.sqrt()).abs() < 1e-12);
        assert!((d.score - 3.0 / 2.5f64.sqrt()).abs() < 1e-12);
        // Rewarding the wrong one more gives a negative score; flat equal curves give 0.
        assert!(discrimination(&[-4.0, -4.0], &[-1.0, -1.0]).unwrap().score == f64::NEG_INFINITY);
        assert_eq!(discrimination(&[1.0], &[1.0]).unwrap().score, 0.0);
        assert!(discrimination(&[], &[1.0]).is_err());
        assert!(discrimination(&[f64::NAN], &[1.0]).is_err());
    }

    fn frame(step: usize, app: f64, spatial: f64) -> FrameState {
        FrameState {
            index: step,
            step,
            time: step as f64,
            state: State {
                blocks: vec![
                    Block::new("appearance:a", BlockKind::Appearance, vec![app, 0.0]),
                    Block::new("spatial:b-a", BlockKind::Spatial, vec![spatial, 0.0, 0.0]),
                ],
                missing: vec![false, false],
            },
        }
    }

    #[test]
    fn balanced_weights_equalise_the_parts_variation() {
        // Appearance swings ±1 (variance 1), spatial ±0.01 (variance 1e-4): weight 100.
        let demo = vec![frame(0, -1.0, -0.01), frame(1, 1.0, 0.01)];
        let w = balanced_part_weights(&demo, BlockKind::Appearance).unwrap();
        assert!((w[&BlockKind::Appearance] - 1.0).abs() < 1e-12);
        assert!((w[&BlockKind::Spatial] - 100.0).abs() < 1e-9, "{w:?}");
        assert!(balanced_part_weights(&demo, BlockKind::Frame).is_err());
        let still = vec![frame(0, 0.5, 0.0), frame(1, 0.5, 0.0)];
        assert!(balanced_part_weights(&still, BlockKind::Appearance).is_err());
    }
}
