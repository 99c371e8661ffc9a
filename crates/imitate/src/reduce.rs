//! Fewer appearance dimensions in the learner's state: φ's appearance entries projected on
//! their leading principal components along the demonstration, the other entries unchanged.
//!
//! Why (beyond the paper): PILQR fits linear dynamics per step from one iteration's rollouts
//! (15 × 20 points). With two 32-d object embeddings the state has 82 entries and the fit
//! predicts φ's spatial part worse than "nothing moves" (one-step error 1.3–2.0 on
//! Block-on-Block, detector perception); without them (18 entries) 0.75, and held-out success
//! rose from 30 ± 16 % to 70–100 %. The demonstration's appearance changes along a few
//! directions (the time-contrastive embedding orders time), which a handful of components
//! keep for the cost.
//!
//! The frame-wide TCN baseline's φ (one frame embedding, [`BlockKind::Frame`]) is reduced the
//! same way, so the baseline gets the same treatment of its time-contrastive features as the
//! method (issue "fair baselines").

use crate::error::{ImitateError, Result};
use dreamitate_embed::state::BlockKind;
use nalgebra::{DMatrix, DVector, SymmetricEigen};

/// φ' = [the other entries as they are, Wᵀ(a − μ)] with a φ's embedding entries (the objects'
/// appearance, or the frame-wide embedding), μ their mean along the demonstration and W its
/// leading principal directions.
#[derive(Debug, Clone, PartialEq)]
pub struct PhiReduction {
    /// Indices of φ's entries that pass through, in order.
    keep: Vec<usize>,
    /// Indices of the appearance entries.
    appearance: Vec<usize>,
    mean: DVector<f64>,
    /// One column per component.
    basis: DMatrix<f64>,
    kinds: Vec<BlockKind>,
}

/// The kind of φ's time-contrastive embedding entries, where it has some: the objects'
/// appearance, else the frame-wide baseline's frame embedding.
pub fn embedding_kind(kinds: &[BlockKind]) -> Option<BlockKind> {
    [BlockKind::Appearance, BlockKind::Frame]
        .into_iter()
        .find(|k| kinds.contains(k))
}

impl PhiReduction {
    /// Fits the projection on the demonstration's φ (one row per step) whose entries have
    /// `kinds`, keeping `components` directions of its embedding entries (at most the number
    /// of entries; see [`embedding_kind`]); the reduced entries keep their kind.
    pub fn fit(phi: &DMatrix<f64>, kinds: &[BlockKind], components: usize) -> Result<Self> {
        if phi.ncols() != kinds.len() || phi.nrows() < 2 {
            return Err(ImitateError::Config(format!(
                "appearance reduction needs ≥ 2 rows of {} entries, got {}×{}",
                kinds.len(),
                phi.nrows(),
                phi.ncols()
            )));
        }
        let reduced = embedding_kind(kinds).unwrap_or(BlockKind::Appearance);
        if kinds.contains(&BlockKind::Appearance) && kinds.contains(&BlockKind::Frame) {
            return Err(ImitateError::Config(
                "φ holds both object appearance and a frame embedding: reduce one".into(),
            ));
        }
        let appearance: Vec<usize> = (0..kinds.len()).filter(|&i| kinds[i] == reduced).collect();
        let keep: Vec<usize> = (0..kinds.len()).filter(|&i| kinds[i] != reduced).collect();
        let k = components.min(appearance.len());
        let a = DMatrix::from_fn(phi.nrows(), appearance.len(), |r, c| {
            phi[(r, appearance[c])]
        });
        let mean = DVector::from_fn(appearance.len(), |c, _| a.column(c).mean());
        let mut centred = a;
        for mut row in centred.row_iter_mut() {
            row -= mean.transpose();
        }
        let cov = centred.transpose() * &centred / (phi.nrows() - 1) as f64;
        let eig = SymmetricEigen::new(cov);
        let mut order: Vec<usize> = (0..eig.eigenvalues.len()).collect();
        order.sort_by(|&i, &j| eig.eigenvalues[j].total_cmp(&eig.eigenvalues[i]));
        let basis = DMatrix::from_fn(appearance.len(), k, |r, c| eig.eigenvectors[(r, order[c])]);
        let kinds = keep
            .iter()
            .map(|&i| kinds[i])
            .chain(std::iter::repeat_n(reduced, k))
            .collect();
        Ok(Self {
            keep,
            appearance,
            mean,
            basis,
            kinds,
        })
    }

    /// Kind of each reduced entry.
    pub fn kinds(&self) -> &[BlockKind] {
        &self.kinds
    }

    /// The reduced φ of one full φ vector.
    pub fn apply(&self, phi: &[f64]) -> Vec<f64> {
        let a = DVector::from_iterator(
            self.appearance.len(),
            self.appearance.iter().map(|&i| phi[i]),
        ) - &self.mean;
        let p = self.basis.transpose() * a;
        self.keep
            .iter()
            .map(|&i| phi[i])
            .chain(p.iter().copied())
            .collect()
    }

    /// Every row of `phi` reduced.
    pub fn apply_rows(&self, phi: &DMatrix<f64>) -> DMatrix<f64> {
        let rows: Vec<Vec<f64>> = phi
            .row_iter()
            .map(|r| self.apply(&r.iter().copied().collect::<Vec<_>>()))
            .collect();
        DMatrix::from_fn(rows.len(), self.kinds.len(), |r, c| rows[r][c])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_spatial_entries_and_the_direction_appearance_moves_along() {
        // Appearance moves along (1, 1, 0)/√2 over time; spatial entries pass through.
        use BlockKind::{Appearance, Spatial};
        let kinds = [Appearance, Spatial, Appearance, Appearance];
        let phi = DMatrix::from_fn(5, 4, |r, c| match c {
            1 => 0.1 * r as f64,
            3 => 0.5,
            _ => r as f64,
        });
        let red = PhiReduction::fit(&phi, &kinds, 1).unwrap();
        assert_eq!(red.kinds(), &[Spatial, Appearance]);
        let out = red.apply_rows(&phi);
        for r in 0..5 {
            assert!((out[(r, 0)] - 0.1 * r as f64).abs() < 1e-12);
            // Distance along the direction from the mean (row 2), up to the sign.
            let want = (r as f64 - 2.0) * 2f64.sqrt();
            assert!((out[(r, 1)].abs() - want.abs()).abs() < 1e-9, "{out}");
        }
        assert!(PhiReduction::fit(&phi, &kinds[..3], 1).is_err());
    }

    #[test]
    fn the_frame_embedding_is_reduced_as_the_objects_appearance_is() {
        use BlockKind::{Appearance, Frame, Spatial};
        // Four 3-d frame embeddings: (t, 2t, 0) plus a small wobble along (0, 0, 1), uncorrelated
        // with t.
        let phi = DMatrix::from_row_slice(
            4,
            3,
            &[0.0, 0.0, 0.1, 1.0, 2.0, -0.1, 2.0, 4.0, -0.1, 3.0, 6.0, 0.1],
        );
        let frame = PhiReduction::fit(&phi, &[Frame; 3], 1).unwrap();
        assert_eq!(frame.kinds(), &[Frame]);
        let out = frame.apply_rows(&phi);
        // The leading direction is (1, 2, 0)/√5; row r lies (r − 1.5)·√5 along it from the
        // mean, up to the sign.
        for r in 0..4 {
            let want = (r as f64 - 1.5) * 5f64.sqrt();
            assert!((out[(r, 0)].abs() - want.abs()).abs() < 1e-9, "{out}");
        }
        // Exactly what the same numbers give as object appearance.
        let app = PhiReduction::fit(&phi, &[Appearance; 3], 1).unwrap();
        assert_eq!(app.apply_rows(&phi), out);
        assert_eq!(embedding_kind(&[Spatial, Frame]), Some(Frame));
        assert_eq!(embedding_kind(&[Appearance, Spatial]), Some(Appearance));
        assert_eq!(embedding_kind(&[Spatial]), None);
        assert!(PhiReduction::fit(&phi, &[Frame, Appearance, Spatial], 1).is_err());
    }
}
