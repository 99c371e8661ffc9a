//! Sample sources over the dreaming stage: the on-the-fly stream (the default) and a dreamed
//! COCO dataset on disk.

use crate::data::{SampleObject, SampleSource, TrainSample};
use crate::error::DetectError;
use dreamitate_dream::{Dataset, DreamedSample, Dreamer};

fn convert(sample: DreamedSample) -> TrainSample {
    TrainSample {
        objects: sample
            .objects
            .into_iter()
            .map(|o| SampleObject {
                label: o.category,
                amodal_bbox: o.amodal_bbox,
                visible_mask: o.visible_mask,
                occluded_fraction: o.occluded_fraction,
            })
            .collect(),
        frame: sample.frame,
    }
}

/// Dreams every training image on demand: an endless stream, never the same image twice.
pub struct DreamSource {
    dreamer: Dreamer,
}

impl DreamSource {
    pub fn new(dreamer: Dreamer) -> Self {
        Self { dreamer }
    }

    pub fn dreamer(&self) -> &Dreamer {
        &self.dreamer
    }
}

impl SampleSource for DreamSource {
    fn labels(&self) -> &[String] {
        self.dreamer.labels()
    }

    fn sample(&self, index: u64) -> Result<TrainSample, DetectError> {
        Ok(convert(self.dreamer.sample(index)))
    }
}

/// A dreamed dataset on disk, visited epoch after epoch, each epoch in a different order.
pub struct DatasetSource {
    dataset: Dataset,
    seed: u64,
}

impl DatasetSource {
    pub fn new(dataset: Dataset, seed: u64) -> Result<Self, DetectError> {
        if dataset.is_empty() {
            return Err(DetectError::Source("the dataset has no images".into()));
        }
        Ok(Self { dataset, seed })
    }
}

/// Image visited at stream position `index` of an `n`-image set: epoch `e = index / n` visits
/// the images in the order `(a·i + b) mod n`, with `a` coprime to `n` and `(a, b)` drawn from
/// `(seed, e)` — a different shuffle every epoch that needs no table.
pub fn shuffled(index: u64, n: u64, seed: u64) -> u64 {
    let epoch = index / n;
    let pos = index % n;
    let mix = |v: u64| {
        let mut z = v.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    let h = mix(seed ^ mix(epoch));
    let mut a = (h % n) | 1;
    while gcd(a, n) != 1 {
        a += 2;
    }
    ((a % n) * pos + (h >> 32) % n) % n
}

fn gcd(mut a: u64, mut b: u64) -> u64 {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a
}

impl SampleSource for DatasetSource {
    fn labels(&self) -> &[String] {
        self.dataset.labels()
    }

    fn sample(&self, index: u64) -> Result<TrainSample, DetectError> {
        let i = shuffled(index, self.dataset.len() as u64, self.seed) as usize;
        self.dataset
            .get(i)
            .map(convert)
            .map_err(|e| DetectError::Source(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_epoch_is_a_permutation_and_epochs_differ() {
        for n in [1u64, 2, 7, 12, 100] {
            let epoch =
                |e: u64| -> Vec<u64> { (0..n).map(|p| shuffled(e * n + p, n, 3)).collect() };
            for e in 0..4 {
                let mut order = epoch(e);
                order.sort_unstable();
                assert_eq!(order, (0..n).collect::<Vec<_>>(), "n={n} epoch={e}");
            }
            if n >= 7 {
                assert!(
                    (1..4).any(|e| epoch(e) != epoch(0)),
                    "n={n}: every epoch the same"
                );
            }
        }
    }
}
