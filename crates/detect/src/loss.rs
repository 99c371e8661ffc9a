//! The training loss and its gradient with respect to the network's three outputs, written
//! out by hand for the [`engine`](crate::engine):
//!
//! * heatmap: CenterNet's penalty-reduced focal loss, normalised by the number of objects;
//! * box: L1 on offsets and log sizes around each centre, weighted by the Gaussian target;
//! * mask: binary cross-entropy plus a soft Dice term, which keeps small objects from being
//!   drowned by the background, over the whole image or per object ([`MaskLoss`]).

use crate::engine::Outputs;
use crate::kernels::Maps;
use crate::train::MaskLoss;
use rayon::prelude::*;

/// Dense targets of a batch, laid out as the outputs they supervise.
pub struct Targets<'a> {
    /// Gaussian centre target and its peaks (1 at each object's centre cell), `[b, k, hh, wh]`.
    pub heat: &'a [f32],
    pub peak: &'a [f32],
    /// Box regression targets and weights, `[b, 4k, hh, wh]`.
    pub boxes: &'a [f32],
    pub box_weight: &'a [f32],
    /// Visible-mask target and the box region each object's mask is judged in, `[b, k, hm, wm]`.
    pub mask: &'a [f32],
    pub mask_region: &'a [f32],
    /// 1 where label `k` is in image `b`, `[b, k]`.
    pub mask_objects: &'a [f32],
}

/// The loss terms of one batch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossValue {
    pub total: f32,
    pub heat: f32,
    pub boxes: f32,
    pub mask: f32,
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// `log(1 + e^x)`, stable for large |x|.
fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

fn like(m: &Maps) -> Maps {
    Maps::zeros(m.b, m.c, m.h, m.w)
}

/// Cells per parallel task of the element-wise terms; sums are taken chunk by chunk in
/// order, so the value does not depend on the thread count.
const CHUNK: usize = 4096;

/// `Σ term(i)` over every element and `grad[i]` for each, in parallel chunks.
fn elementwise(grad: &mut Maps, term: impl Fn(usize) -> (f32, f32) + Sync) -> f64 {
    let parts: Vec<f64> = grad
        .data
        .par_chunks_mut(CHUNK)
        .enumerate()
        .map(|(c, g)| {
            let mut sum = 0.0f64;
            for (j, g) in g.iter_mut().enumerate() {
                let (v, d) = term(c * CHUNK + j);
                sum += f64::from(v);
                *g = d;
            }
            sum
        })
        .collect();
    parts.iter().sum()
}

/// The loss of `out` against `t` and its gradient with respect to each output.
pub fn loss_and_grad(out: &Outputs, t: &Targets<'_>, mask_loss: MaskLoss) -> (LossValue, Outputs) {
    let n_pos = t.peak.iter().sum::<f32>().max(1.0);
    let mut d_heat = like(&out.heat);
    let heat = elementwise(&mut d_heat, |i| {
        let x = out.heat.data[i];
        let p = sigmoid(x);
        let (peak, target) = (t.peak[i], t.heat[i]);
        // pos = softplus(−x)·(1−p)²·peak, neg = softplus(x)·p²·(1−heat)⁴·(1−peak).
        let neg_w = (1.0 - target).powi(4) * (1.0 - peak);
        let (a, c) = (softplus(-x), softplus(x));
        let value = a * (1.0 - p).powi(2) * peak + c * p * p * neg_w;
        let d_pos = -(1.0 - p).powi(2) * ((1.0 - p) + 2.0 * p * a);
        let d_neg = p * p * (p + 2.0 * (1.0 - p) * c);
        (value, (d_pos * peak + d_neg * neg_w) / n_pos)
    }) as f32
        / n_pos;

    let box_norm = (t.box_weight.iter().sum::<f32>() / 4.0).max(1.0);
    let mut d_boxes = like(&out.boxes);
    let boxes = elementwise(&mut d_boxes, |i| {
        let (diff, w) = (out.boxes.data[i] - t.boxes[i], t.box_weight[i]);
        let d = if diff == 0.0 {
            0.0
        } else {
            diff.signum() * w / box_norm
        };
        (diff.abs() * w, d)
    }) as f32
        / box_norm;

    let (mask, d_mask) = mask_term(&out.mask, t, mask_loss);
    let total = heat + boxes + mask;
    (
        LossValue {
            total,
            heat,
            boxes,
            mask,
        },
        Outputs {
            heat: d_heat,
            boxes: d_boxes,
            mask: d_mask,
        },
    )
}

/// The mask term: cross-entropy over every cell, plus per [`MaskLoss`] a Dice term over every
/// (image, label) map or cross-entropy and Dice inside each present object's box region.
fn mask_term(x: &Maps, t: &Targets<'_>, mask_loss: MaskLoss) -> (f32, Maps) {
    let cells = x.h * x.w;
    let all = x.data.len() as f32;
    let maps = x.b * x.c;
    let n_obj = t.mask_objects.iter().sum::<f32>().max(1.0);
    let mut d = like(x);
    let per_map: Vec<f32> = d
        .data
        .par_chunks_mut(cells)
        .enumerate()
        .map(|(map, ds)| {
            let range = map * cells..(map + 1) * cells;
            let xs = &x.data[range.clone()];
            let ts = &t.mask[range.clone()];
            let p: Vec<f32> = xs.iter().map(|&v| sigmoid(v)).collect();
            let mut bce = 0.0f64;
            for j in 0..cells {
                bce += f64::from(softplus(xs[j]) - xs[j] * ts[j]);
                ds[j] = (p[j] - ts[j]) / all;
            }
            let mut loss = bce as f32 / all;
            // The region a map's Dice is judged in: the whole map, or the object's box.
            let (region, weight) = match mask_loss {
                MaskLoss::WholeImage => (None, 1.0 / maps as f32),
                MaskLoss::PerObject => (Some(&t.mask_region[range]), t.mask_objects[map] / n_obj),
            };
            if weight == 0.0 {
                return loss;
            }
            let r = |j: usize| region.map_or(1.0, |rs| rs[j]);
            if let Some(rs) = region {
                let area = rs.iter().sum::<f32>().max(1.0);
                let mut region_bce = 0.0f64;
                for j in 0..cells {
                    region_bce += f64::from((softplus(xs[j]) - xs[j] * ts[j]) * rs[j]);
                    ds[j] += (p[j] - ts[j]) * rs[j] / area * weight;
                }
                loss += region_bce as f32 / area * weight;
            }
            // Dice: 1 − (2·Σ p·t·r + 1) / (Σ p·r + Σ t + 1), half weight.
            let (mut inter, mut p_sum, mut t_sum) = (0.0f32, 0.0f32, 0.0f32);
            for j in 0..cells {
                inter += p[j] * ts[j] * r(j);
                p_sum += p[j] * r(j);
                t_sum += ts[j];
            }
            let denom = p_sum + t_sum + 1.0;
            let num = 2.0 * inter + 1.0;
            loss += 0.5 * (1.0 - num / denom) * weight;
            for j in 0..cells {
                let d_p = -(2.0 * ts[j] * r(j) * denom - num * r(j)) / (denom * denom);
                ds[j] += 0.5 * weight * d_p * p[j] * (1.0 - p[j]);
            }
            loss
        })
        .collect();
    (per_map.iter().sum(), d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn maps(
        b: usize,
        c: usize,
        h: usize,
        w: usize,
        rng: &mut ChaCha8Rng,
        lo: f32,
        hi: f32,
    ) -> Maps {
        let data = (0..b * c * h * w)
            .map(|_| rng.random_range(lo..hi))
            .collect();
        Maps::new(data, b, c, h, w)
    }

    /// Every output's gradient equals the loss's central finite difference, for both mask
    /// losses, with peaks, absent objects and cells outside the box regions in the targets.
    #[test]
    fn gradients_equal_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let (b, k, hh, wh, hm, wm) = (2, 2, 3, 4, 6, 8);
        let out = Outputs {
            heat: maps(b, k, hh, wh, &mut rng, -3.0, 3.0),
            boxes: maps(b, 4 * k, hh, wh, &mut rng, -1.0, 1.0),
            mask: maps(b, k, hm, wm, &mut rng, -3.0, 3.0),
        };
        let mut unit =
            |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(0.0..1.0)).collect() };
        let heat = unit(b * k * hh * wh);
        let peak: Vec<f32> = heat
            .iter()
            .map(|&v| if v > 0.9 { 1.0 } else { 0.0 })
            .collect();
        let boxes = unit(b * 4 * k * hh * wh);
        let box_weight: Vec<f32> = unit(b * 4 * k * hh * wh)
            .iter()
            .map(|&v| if v > 0.5 { v } else { 0.0 })
            .collect();
        let mask: Vec<f32> = unit(b * k * hm * wm)
            .iter()
            .map(|&v| if v > 0.6 { 1.0 } else { 0.0 })
            .collect();
        let mask_region: Vec<f32> = unit(b * k * hm * wm)
            .iter()
            .map(|&v| if v > 0.3 { 1.0 } else { 0.0 })
            .collect();
        let mask_objects = vec![1.0, 0.0, 1.0, 1.0];
        assert!(peak.contains(&1.0));
        let t = Targets {
            heat: &heat,
            peak: &peak,
            boxes: &boxes,
            box_weight: &box_weight,
            mask: &mask,
            mask_region: &mask_region,
            mask_objects: &mask_objects,
        };
        for mode in [MaskLoss::WholeImage, MaskLoss::PerObject] {
            let (value, grad) = loss_and_grad(&out, &t, mode);
            assert!(
                value.total.is_finite()
                    && value.heat > 0.0
                    && value.boxes > 0.0
                    && value.mask > 0.0
            );
            let eps = 1e-2f32;
            for field in 0..3 {
                let pick = |o: &Outputs| match field {
                    0 => o.heat.data.clone(),
                    1 => o.boxes.data.clone(),
                    _ => o.mask.data.clone(),
                };
                let n = pick(&out).len();
                for i in (0..n).step_by(3) {
                    let shifted = |delta: f32| {
                        let mut o = Outputs {
                            heat: out.heat.clone(),
                            boxes: out.boxes.clone(),
                            mask: out.mask.clone(),
                        };
                        let m = match field {
                            0 => &mut o.heat,
                            1 => &mut o.boxes,
                            _ => &mut o.mask,
                        };
                        m.data[i] += delta;
                        f64::from(loss_and_grad(&o, &t, mode).0.total)
                    };
                    let numeric = ((shifted(eps) - shifted(-eps)) / (2.0 * f64::from(eps))) as f32;
                    let analytic = pick(&grad)[i];
                    assert!(
                        (numeric - analytic).abs() <= 2e-3 + 0.02 * analytic.abs(),
                        "{mode:?} output {field} [{i}]: analytic {analytic}, numeric {numeric}"
                    );
                }
            }
        }
    }
}
