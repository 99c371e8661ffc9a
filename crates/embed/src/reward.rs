//! The perceptual reward of the paper's Eq. 1 between a trial state and the demonstration's.
//!
//! R = −α·½‖Δ‖² − β·√(‖Δ‖² + γ), Δ = W(φ(x) − φ(x_d)), where W scales each named block of the
//! state. The squared term shapes the reward far from the demonstration; the square-root
//! ("l1-like") term keeps a useful gradient close to it, and γ keeps that term smooth at Δ = 0.

use crate::error::{EmbedError, Result};
use crate::state::{BlockKind, State};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// α, β, γ of Eq. 1 and per-block weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RewardConfig {
    pub alpha: f64,
    pub beta: f64,
    pub gamma: f64,
    /// Weight of each state block by kind; a missing kind weighs 1. A weight of 0 removes
    /// that block from the reward. Keyed by [`BlockKind`] so that a misspelt kind in a file is
    /// an error when it is read, not a weight that silently applies to nothing.
    #[serde(default)]
    pub block_weights: BTreeMap<BlockKind, f64>,
}

impl Default for RewardConfig {
    /// The paper's values. (The authors' simulation config used α = 0.001, β = 1, γ = 1e-6.)
    fn default() -> Self {
        Self {
            alpha: 10.0,
            beta: 0.001,
            gamma: 1e-5,
            block_weights: BTreeMap::new(),
        }
    }
}

impl RewardConfig {
    pub fn validate(&self) -> Result<()> {
        let ok = [self.alpha, self.beta, self.gamma]
            .iter()
            .all(|v| v.is_finite() && *v >= 0.0)
            && self
                .block_weights
                .values()
                .all(|w| w.is_finite() && *w >= 0.0);
        if ok {
            Ok(())
        } else {
            Err(EmbedError::Config(
                "alpha, beta, gamma and block weights must be finite and non-negative".into(),
            ))
        }
    }

    /// The weight of blocks of `kind` (1 where none is set).
    pub fn weight(&self, kind: BlockKind) -> f64 {
        self.block_weights.get(&kind).copied().unwrap_or(1.0)
    }

    /// Eq. 1 for an already-weighted squared distance ‖Δ‖².
    pub fn reward_from_sq_dist(&self, d2: f64) -> f64 {
        -self.alpha * 0.5 * d2 - self.beta * (d2 + self.gamma).sqrt()
    }

    /// ‖W(φ(x) − φ(x_d))‖² over blocks matched by name; the layouts must agree.
    pub fn sq_dist(&self, trial: &State, demo: &State) -> Result<f64> {
        if trial.blocks.len() != demo.blocks.len() {
            return Err(EmbedError::Layout(format!(
                "{} blocks vs {} blocks",
                trial.blocks.len(),
                demo.blocks.len()
            )));
        }
        let mut d2 = 0.0;
        for (a, b) in trial.blocks.iter().zip(&demo.blocks) {
            if a.name != b.name || a.values.len() != b.values.len() {
                return Err(EmbedError::Layout(format!(
                    "block '{}' ({} values) vs '{}' ({} values)",
                    a.name,
                    a.values.len(),
                    b.name,
                    b.values.len()
                )));
            }
            let w = self.weight(a.kind);
            d2 += w
                * w
                * a.values
                    .iter()
                    .zip(&b.values)
                    .map(|(x, y)| (x - y) * (x - y))
                    .sum::<f64>();
        }
        Ok(d2)
    }

    /// The reward of one trial state against the demonstration state of the same step.
    pub fn reward(&self, trial: &State, demo: &State) -> Result<f64> {
        Ok(self.reward_from_sq_dist(self.sq_dist(trial, demo)?))
    }
}

/// Per-step rewards of a trial against a demonstration, over the steps both have.
pub fn reward_curve(config: &RewardConfig, trial: &[State], demo: &[State]) -> Result<Vec<f64>> {
    trial
        .iter()
        .zip(demo)
        .map(|(t, d)| config.reward(t, d))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state::Block;

    fn state(app: Vec<f64>, spatial: Vec<f64>) -> State {
        State {
            blocks: vec![
                Block::new("appearance:red", BlockKind::Appearance, app),
                Block::new("spatial:blue-red", BlockKind::Spatial, spatial),
            ],
            missing: vec![false, false],
        }
    }

    #[test]
    fn matches_eq1_by_hand() {
        let cfg = RewardConfig::default();
        let demo = state(vec![0.0, 0.0], vec![0.0, 0.0, 0.0]);
        // Δ = (3, 4, 0, 0, 0): ‖Δ‖² = 25.
        let trial = state(vec![3.0, 4.0], vec![0.0, 0.0, 0.0]);
        let expected = -10.0 * 0.5 * 25.0 - 0.001 * (25.0f64 + 1e-5).sqrt();
        assert!((cfg.reward(&trial, &demo).unwrap() - expected).abs() < 1e-12);
        // Identical states: only the smoothing term is left.
        let r0 = cfg.reward(&demo, &demo).unwrap();
        assert!((r0 - (-0.001 * 1e-5f64.sqrt())).abs() < 1e-15, "{r0}");
        // Δ = (0.01, 0.02, −0.02) on the spatial block: ‖Δ‖² = 9e-4.
        let trial = state(vec![0.0, 0.0], vec![0.01, 0.02, -0.02]);
        let expected = -5.0 * 9e-4 - 0.001 * (9e-4f64 + 1e-5).sqrt();
        assert!((cfg.reward(&trial, &demo).unwrap() - expected).abs() < 1e-12);
    }

    #[test]
    fn block_weights_and_other_constants() {
        let mut cfg = RewardConfig {
            alpha: 0.001,
            beta: 1.0,
            gamma: 1e-6,
            block_weights: BTreeMap::new(),
        };
        cfg.block_weights.insert(BlockKind::Appearance, 0.0);
        cfg.block_weights.insert(BlockKind::Spatial, 2.0);
        let demo = state(vec![0.0, 0.0], vec![0.0, 0.0, 0.0]);
        let trial = state(vec![100.0, 100.0], vec![0.0, 0.5, 0.0]);
        // Appearance weighs 0; spatial Δ = 2·0.5 = 1.
        let expected = -0.001 * 0.5 - (1.0f64 + 1e-6).sqrt();
        assert!((cfg.reward(&trial, &demo).unwrap() - expected).abs() < 1e-12);
    }

    #[test]
    fn weights_files_keep_their_bytes_and_a_misspelt_kind_is_an_error() {
        // As written when the keys were strings (sorted by name).
        let text = r#"{"alpha":10.0,"beta":0.001,"gamma":1e-5,"block_weights":{"appearance":0.25,"frame":0.5,"spatial":2.0}}"#;
        let cfg: RewardConfig = serde_json::from_str(text).unwrap();
        assert_eq!(cfg.weight(BlockKind::Appearance), 0.25);
        assert_eq!(cfg.weight(BlockKind::Frame), 0.5);
        assert_eq!(cfg.weight(BlockKind::Spatial), 2.0);
        let old: BTreeMap<String, f64> = [("appearance", 0.25), ("frame", 0.5), ("spatial", 2.0)]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect();
        assert_eq!(
            serde_json::to_string(&cfg.block_weights).unwrap(),
            serde_json::to_string(&old).unwrap()
        );
        let typo = text.replace("\"spatial\"", "\"spacial\"");
        let err = serde_json::from_str::<RewardConfig>(&typo).unwrap_err();
        assert!(err.to_string().contains("spacial"), "{err}");
        // The same names on the command line; an unknown one lists the valid ones.
        for k in BlockKind::ALL {
            assert_eq!(k.name().parse::<BlockKind>().unwrap(), k);
            assert_eq!(serde_json::to_string(&k).unwrap(), format!("\"{k}\""));
        }
        let err = "apperance".parse::<BlockKind>().unwrap_err().to_string();
        assert!(
            err.contains("apperance") && err.contains("appearance, frame, spatial"),
            "{err}"
        );
    }

    #[test]
    fn layouts_must_agree() {
        let cfg = RewardConfig::default();
        let a = state(vec![0.0, 0.0], vec![0.0; 3]);
        let b = state(vec![0.0], vec![0.0; 3]);
        assert!(matches!(cfg.reward(&a, &b), Err(EmbedError::Layout(_))));
        let bad = RewardConfig {
            alpha: -1.0,
            ..Default::default()
        };
        assert!(bad.validate().is_err());
    }
}
