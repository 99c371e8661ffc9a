//! Time-contrastive triplets: an anchor frame, a positive close to it in time and a negative
//! far from it, all from the same tube (one object, one view).

use crate::error::{EmbedError, Result};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Windows (in frames) and margin of the triplet loss.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TripletConfig {
    /// A positive is 1..=`positive_window` frames from the anchor (paper: 4).
    pub positive_window: usize,
    /// A negative is at least this many frames from the anchor (paper: 8).
    pub negative_min_gap: usize,
    /// Margin on squared L2 distances (paper: 2.0).
    pub margin: f32,
}

impl Default for TripletConfig {
    fn default() -> Self {
        Self {
            positive_window: 4,
            negative_min_gap: 8,
            margin: 2.0,
        }
    }
}

impl TripletConfig {
    pub fn validate(&self) -> Result<()> {
        if self.positive_window == 0
            || self.negative_min_gap <= self.positive_window
            || !crate::positive(self.margin as f64)
        {
            return Err(EmbedError::Config(format!(
                "need 0 < positive window < negative gap and margin > 0, got {self:?}"
            )));
        }
        Ok(())
    }
}

/// Positions (not frame numbers) inside one tube.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Triplet {
    pub tube: usize,
    pub anchor: usize,
    pub positive: usize,
    pub negative: usize,
}

/// Draws triplets uniformly over anchors that have both a positive and a negative.
#[derive(Debug, Clone)]
pub struct TripletSampler {
    config: TripletConfig,
    /// Per tube, the frame number of each position.
    frames: Vec<Vec<usize>>,
    /// (tube, anchor position) pairs that admit a triplet.
    anchors: Vec<(usize, usize)>,
}

impl TripletSampler {
    /// `frames[t][i]` is the frame number of position `i` of tube `t`.
    pub fn new(frames: Vec<Vec<usize>>, config: TripletConfig) -> Result<Self> {
        config.validate()?;
        let mut anchors = Vec::new();
        for (t, fr) in frames.iter().enumerate() {
            for (i, &fa) in fr.iter().enumerate() {
                let has_pos = fr.iter().any(|&f| is_positive(&config, fa, f));
                let has_neg = fr.iter().any(|&f| is_negative(&config, fa, f));
                if has_pos && has_neg {
                    anchors.push((t, i));
                }
            }
        }
        if anchors.is_empty() {
            return Err(EmbedError::NotEnoughData(format!(
                "no tube is long enough for a triplet (positives within {} frames, negatives at \
                 least {} frames away)",
                config.positive_window, config.negative_min_gap
            )));
        }
        Ok(Self {
            config,
            frames,
            anchors,
        })
    }

    pub fn num_anchors(&self) -> usize {
        self.anchors.len()
    }

    pub fn sample(&self, rng: &mut impl Rng) -> Triplet {
        let (tube, anchor) = self.anchors[rng.random_range(0..self.anchors.len())];
        let fr = &self.frames[tube];
        let fa = fr[anchor];
        let pick = |rng: &mut dyn rand::RngCore, ok: &dyn Fn(usize) -> bool| {
            let c: Vec<usize> = (0..fr.len()).filter(|&i| ok(fr[i])).collect();
            // Non-empty: `new` kept only anchors with both kinds of partner.
            c[rng.random_range(0..c.len())]
        };
        let positive = pick(rng, &|f| is_positive(&self.config, fa, f));
        let negative = pick(rng, &|f| is_negative(&self.config, fa, f));
        Triplet {
            tube,
            anchor,
            positive,
            negative,
        }
    }
}

fn is_positive(c: &TripletConfig, anchor: usize, f: usize) -> bool {
    let d = anchor.abs_diff(f);
    d >= 1 && d <= c.positive_window
}

fn is_negative(c: &TripletConfig, anchor: usize, f: usize) -> bool {
    anchor.abs_diff(f) >= c.negative_min_gap
}

/// Fraction of sampled triplets whose embeddings put the positive nearer the anchor than the
/// negative: how well an embedding orders frames in time (0.5 = chance).
pub fn time_order_accuracy(
    sampler: &TripletSampler,
    embeddings: &[Vec<Vec<f32>>],
    samples: usize,
    rng: &mut impl Rng,
) -> f64 {
    let d2 =
        |a: &[f32], b: &[f32]| -> f32 { a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum() };
    let mut right = 0.0;
    for _ in 0..samples {
        let t = sampler.sample(rng);
        let e = &embeddings[t.tube];
        let (dp, dn) = (
            d2(&e[t.anchor], &e[t.positive]),
            d2(&e[t.anchor], &e[t.negative]),
        );
        right += if dp < dn {
            1.0
        } else if dp == dn {
            0.5
        } else {
            0.0
        };
    }
    right / samples.max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn positives_inside_negatives_outside_the_windows() {
        // Tubes with gaps (missed frames) and one too short for any triplet.
        let frames = vec![
            (0..40).collect::<Vec<_>>(),
            vec![0, 1, 2, 5, 9, 10, 11, 20, 21, 30],
            vec![0, 1],
        ];
        for (pw, ng) in [(4, 8), (1, 2), (3, 12)] {
            let cfg = TripletConfig {
                positive_window: pw,
                negative_min_gap: ng,
                margin: 2.0,
            };
            let s = TripletSampler::new(frames.clone(), cfg).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            for _ in 0..5000 {
                let t = s.sample(&mut rng);
                assert_ne!(t.tube, 2, "the short tube has no negatives");
                let f = &frames[t.tube];
                let dp = f[t.anchor].abs_diff(f[t.positive]);
                let dn = f[t.anchor].abs_diff(f[t.negative]);
                assert!((1..=pw).contains(&dp), "positive {dp} frames away");
                assert!(dn >= ng, "negative {dn} frames away");
            }
        }
    }

    #[test]
    fn same_seed_same_triplets_and_bad_configs() {
        let s = TripletSampler::new(vec![(0..20).collect()], TripletConfig::default()).unwrap();
        let draw = |seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            (0..10).map(|_| s.sample(&mut rng)).collect::<Vec<_>>()
        };
        assert_eq!(draw(1), draw(1));
        assert!(TripletSampler::new(vec![(0..5).collect()], TripletConfig::default()).is_err());
        let bad = TripletConfig {
            positive_window: 8,
            negative_min_gap: 8,
            margin: 2.0,
        };
        assert!(bad.validate().is_err());
    }
}
