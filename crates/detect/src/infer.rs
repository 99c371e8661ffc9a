//! Inference: frames in, one [`Detection`] per label out.

use crate::Detection;
use crate::data::encode_input;
use crate::error::DetectError;
use crate::model::{BOX_CHANNELS, ModelConfig, Net, NetOutput};
use crate::store;
use burn::module::Module;
use burn::store::ModuleSnapshot;
use burn::tensor::{Device, Tensor, TensorData};
use dreamitate_core::{BBox, Frame, Mask, io};
use std::path::Path;

/// Pixels of slack around the predicted box inside which mask pixels are kept: the box and the
/// mask come from different heads and can disagree by a pixel or two.
const MASK_BOX_MARGIN: f32 = 2.0;

/// A trained detector ready to run on frames.
#[derive(Debug, Clone)]
pub struct Detector {
    config: ModelConfig,
    net: Net,
    device: Device,
}

impl Detector {
    /// Loads a model directory (`config.json` + `model.safetensors`), finished or not (see
    /// [`Detector::load_finished`]).
    pub fn load(dir: impl AsRef<Path>) -> Result<Self, DetectError> {
        let dir = dir.as_ref();
        let (config, _) = store::read_config(dir)?;
        let device = crate::device();
        let net = store::load_weights(dir, &config, 0, &device)?.valid();
        Ok(Self {
            config,
            net,
            device,
        })
    }

    /// Loads a model directory whose training finished; the checkpoint of a stopped training
    /// is refused with [`DetectError::Incomplete`] (use [`Detector::load`] to accept it).
    pub fn load_finished(dir: impl AsRef<Path>) -> Result<Self, DetectError> {
        let dir = dir.as_ref();
        if let store::Completion::Interrupted { step, total_steps } = store::completion(dir)? {
            return Err(DetectError::Incomplete {
                path: dir.to_owned(),
                step,
                total_steps,
            });
        }
        Self::load(dir)
    }

    /// Wraps a network already in memory (e.g. straight after training).
    pub fn from_net(config: ModelConfig, net: &Net) -> Self {
        let device = crate::device();
        Self {
            config,
            net: net.valid().to_device(&device),
            device,
        }
    }

    /// Writes the detector as a model directory (without training state), replacing an
    /// existing one only once the new one is complete.
    pub fn save(&self, dir: impl AsRef<Path>) -> Result<(), DetectError> {
        let lock = io::OutputLock::acquire(dir.as_ref(), io::Existing::Replace)?;
        store::save_checkpoint(lock, &self.config, &self.net, None)?;
        Ok(())
    }

    /// Every weight tensor as `(name, raw little-endian bytes)`, sorted by name: what two models
    /// are compared by (the safetensors header's metadata order is not stable, the tensors are).
    pub fn weights(&self) -> Result<Vec<(String, Vec<u8>)>, DetectError> {
        let mut out = self
            .net
            .collect(None, None, false)
            .into_iter()
            .map(|t| {
                let (name, _, _, _, bytes) = t
                    .into_parts()
                    .map_err(|e| DetectError::Setup(format!("cannot read weights: {e}")))?;
                Ok((name, bytes.to_vec()))
            })
            .collect::<Result<Vec<_>, DetectError>>()?;
        out.sort_by(|a, b| a.0.cmp(&b.0));
        Ok(out)
    }

    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// Labels in task order, as the detections come out.
    pub fn labels(&self) -> &[String] {
        &self.config.labels
    }

    /// Detects every label in one frame; the result is in label order, one entry per label.
    pub fn detect(&self, frame: &Frame) -> Vec<Detection> {
        self.detect_batch(std::slice::from_ref(frame))
            .pop()
            .unwrap_or_default()
    }

    /// Detects every label in each frame, running the network once over the whole batch.
    /// Frames may differ in size; each is resized to the network's input size.
    pub fn detect_batch(&self, frames: &[Frame]) -> Vec<Vec<Detection>> {
        if frames.is_empty() {
            return Vec::new();
        }
        let raw = RawOutput::from(self.net.forward(self.input(frames)));
        frames
            .iter()
            .enumerate()
            .map(|(b, f)| self.decode(&raw, b, f.width(), f.height()))
            .collect()
    }

    /// Up to `per_label` detections of every label in one frame, best first: the label's
    /// strongest peak (what [`Detector::detect`] returns) and then the next local maxima of its
    /// centre heat map whose centre lies outside every box already taken. Each label is one
    /// object, so at most one candidate is right; the others say where else the detector sees
    /// that label, which a caller that must not mistake the object for something else (the
    /// pipeline's clutter stage, where a white arm scored as the bowl and the bowl itself was
    /// then cut out as "not an object") needs to know. The result is in label order.
    pub fn candidates(&self, frame: &Frame, per_label: usize) -> Vec<Vec<Detection>> {
        let c = &self.config;
        let raw = RawOutput::from(self.net.forward(self.input(std::slice::from_ref(frame))));
        (0..c.labels.len())
            .map(|l| {
                let mut taken: Vec<Detection> = Vec::new();
                for peak in local_maxima(self.heat(&raw, 0, l), c.head_size()[1]) {
                    if taken.len() >= per_label {
                        break;
                    }
                    let d = self.detection_at(&raw, 0, l, peak, frame.width(), frame.height());
                    let [x, y] = d.bbox.centre();
                    let inside = |t: &Detection| {
                        let b = &t.bbox;
                        x >= b.x && x <= b.x1() && y >= b.y && y <= b.y1()
                    };
                    if !taken.iter().any(inside) {
                        taken.push(d);
                    }
                }
                taken
            })
            .collect()
    }

    /// The network input of a batch of frames, each resized to the input size.
    fn input(&self, frames: &[Frame]) -> Tensor<4> {
        let c = &self.config;
        let mut input = Vec::with_capacity(
            frames.len() * c.in_channels() * (c.input_width * c.input_height) as usize,
        );
        for f in frames {
            input.extend(encode_input(c, f));
        }
        Tensor::<4>::from_data(
            TensorData::new(
                input,
                [
                    frames.len(),
                    c.in_channels(),
                    c.input_height as usize,
                    c.input_width as usize,
                ],
            ),
            &self.device,
        )
    }

    /// Label `l`'s centre heat-map logits of batch item `b`.
    fn heat<'a>(&self, raw: &'a RawOutput, b: usize, l: usize) -> &'a [f32] {
        let k = self.config.labels.len();
        let [hh, wh] = self.config.head_size();
        let cell = hh * wh;
        &raw.heat[(b * k + l) * cell..(b * k + l + 1) * cell]
    }

    /// Reads the peak, the box at the peak and the mask of every label of batch item `b`.
    fn decode(&self, raw: &RawOutput, b: usize, width: u32, height: u32) -> Vec<Detection> {
        (0..self.config.labels.len())
            .map(|l| {
                let (peak, _) = self.heat(raw, b, l).iter().copied().enumerate().fold(
                    (0, f32::NEG_INFINITY),
                    |best, cur| {
                        if cur.1 > best.1 { cur } else { best }
                    },
                );
                self.detection_at(raw, b, l, peak, width, height)
            })
            .collect()
    }

    /// Label `l`'s detection at heat-map cell `peak` of batch item `b`: its score, the box
    /// regressed there and the label's mask inside that box, in a `width` × `height` frame.
    fn detection_at(
        &self,
        raw: &RawOutput,
        b: usize,
        l: usize,
        peak: usize,
        width: u32,
        height: u32,
    ) -> Detection {
        let c = &self.config;
        let k = c.labels.len();
        let [hh, wh] = c.head_size();
        let [hm, wm] = c.mask_size();
        let cell = hh * wh;
        let sx = width as f32 / c.input_width as f32;
        let sy = height as f32 / c.input_height as f32;
        let stride = c.head_stride as f32;
        let logit = self.heat(raw, b, l)[peak];
        let (ix, iy) = ((peak % wh) as f32, (peak / wh) as f32);
        let at =
            |ch: usize| raw.boxes[(b * BOX_CHANNELS * k + BOX_CHANNELS * l + ch) * cell + peak];
        let cx = (ix + at(0)) * stride * sx;
        let cy = (iy + at(1)) * stride * sy;
        let bw = at(2).clamp(-4.0, 6.0).exp() * stride * sx;
        let bh = at(3).clamp(-4.0, 6.0).exp() * stride * sy;
        let bbox = BBox::new(cx - 0.5 * bw, cy - 0.5 * bh, bw, bh).clip(width, height);
        let logits = &raw.mask[(b * k + l) * hm * wm..(b * k + l + 1) * hm * wm];
        let mask = upsample_mask(logits, wm, hm, width, height, &bbox);
        Detection {
            label: c.labels[l].clone(),
            score: 1.0 / (1.0 + (-logit).exp()),
            bbox,
            mask,
        }
    }
}

/// Cells of a row-major heat map `width` cells wide that are at least as high as their eight
/// neighbours, highest first (ties by cell index, so the order is deterministic).
fn local_maxima(heat: &[f32], width: usize) -> Vec<usize> {
    let height = heat.len() / width.max(1);
    let mut peaks: Vec<usize> = (0..width * height)
        .filter(|&i| {
            let (x, y) = ((i % width) as isize, (i / width) as isize);
            (-1..=1).all(|dy| {
                (-1..=1).all(|dx| {
                    let (nx, ny) = (x + dx, y + dy);
                    (dx, dy) == (0, 0)
                        || nx < 0
                        || ny < 0
                        || nx >= width as isize
                        || ny >= height as isize
                        || heat[(ny as usize) * width + nx as usize] <= heat[i]
                })
            })
        })
        .collect();
    peaks.sort_by(|&a, &b| heat[b].total_cmp(&heat[a]).then(a.cmp(&b)));
    peaks
}

/// Network outputs copied to host memory.
struct RawOutput {
    heat: Vec<f32>,
    boxes: Vec<f32>,
    mask: Vec<f32>,
}

impl From<NetOutput> for RawOutput {
    fn from(o: NetOutput) -> Self {
        let v = |t: Tensor<4>| t.into_data().try_into_vec::<f32>().unwrap_or_default();
        Self {
            heat: v(o.heat),
            boxes: v(o.boxes),
            mask: v(o.mask),
        }
    }
}

/// Bilinearly upsamples mask logits to the frame and thresholds them at 0 (probability ½),
/// inside the box grown by a small margin.
fn upsample_mask(
    logits: &[f32],
    wm: usize,
    hm: usize,
    width: u32,
    height: u32,
    bbox: &BBox,
) -> Mask {
    let mut mask = Mask::new(width, height);
    let x0 = (bbox.x - MASK_BOX_MARGIN).floor().max(0.0) as u32;
    let y0 = (bbox.y - MASK_BOX_MARGIN).floor().max(0.0) as u32;
    let x1 = ((bbox.x1() + MASK_BOX_MARGIN).ceil() as u32).min(width);
    let y1 = ((bbox.y1() + MASK_BOX_MARGIN).ceil() as u32).min(height);
    // Frame pixel → mask cell, with the input resize folded in.
    let fx = wm as f32 / width as f32;
    let fy = hm as f32 / height as f32;
    for y in y0..y1 {
        let my = ((y as f32 + 0.5) * fy - 0.5).clamp(0.0, (hm - 1) as f32);
        let (r0, ay) = (my.floor() as usize, my.fract());
        let r1 = (r0 + 1).min(hm - 1);
        for x in x0..x1 {
            let mx = ((x as f32 + 0.5) * fx - 0.5).clamp(0.0, (wm - 1) as f32);
            let (c0, ax) = (mx.floor() as usize, mx.fract());
            let c1 = (c0 + 1).min(wm - 1);
            let v = (1.0 - ay) * ((1.0 - ax) * logits[r0 * wm + c0] + ax * logits[r0 * wm + c1])
                + ay * ((1.0 - ax) * logits[r1 * wm + c0] + ax * logits[r1 * wm + c1]);
            if v > 0.0 {
                mask.set(x, y, true);
            }
        }
    }
    mask
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn local_maxima_are_the_peaks_highest_first() {
        // A 5 × 3 heat map with peaks 0.9 at (1, 1) and 0.7 at (4, 0); the 0.8 beside the 0.9
        // is a shoulder, not a peak, and no other cell is as high as all its neighbours.
        #[rustfmt::skip]
        let heat = [
            0.1, 0.2, 0.1, 0.3, 0.7,
            0.2, 0.9, 0.8, 0.2, 0.1,
            0.0, 0.1, 0.1, 0.2, 0.1,
        ];
        let peaks = local_maxima(&heat, 5);
        assert_eq!(peaks, vec![6, 4]);
        // Equal neighbours count as peaks, in cell order.
        assert_eq!(local_maxima(&[0.5, 0.5], 2), vec![0, 1]);
        assert!(local_maxima(&[], 4).is_empty());
    }

    #[test]
    fn the_first_candidate_is_the_detection_and_the_others_lie_outside_its_box() {
        use dreamitate_core::{DepthImage, Rgb, RgbImage};
        // An untrained network over a patterned frame: many peaks, none meaningful, which is
        // all the rule needs.
        let config = ModelConfig::new(vec!["a".into(), "b".into()], 64, 48);
        let device = crate::device();
        let detector = Detector::from_net(config.clone(), &Net::new(&config, 7, &device));
        let rgb = RgbImage::from_fn(96, 72, |x, y| {
            Rgb([
                (x * 9 % 256) as u8,
                (y * 13 % 256) as u8,
                ((x + y) * 5 % 256) as u8,
            ])
        });
        let frame = Frame::new(rgb, DepthImage::new(96, 72)).unwrap();
        let one = detector.detect(&frame);
        let many = detector.candidates(&frame, 4);
        assert_eq!(many.len(), 2);
        assert!(many.iter().any(|c| c.len() > 1), "no second peak to check");
        for (d, c) in one.iter().zip(&many) {
            assert!(!c.is_empty() && c.len() <= 4);
            assert_eq!(
                (&c[0].label, c[0].score, c[0].bbox),
                (&d.label, d.score, d.bbox)
            );
            assert_eq!(c[0].mask, d.mask);
            for (k, later) in c.iter().enumerate().skip(1) {
                assert!(later.score <= c[k - 1].score);
                let [x, y] = later.bbox.centre();
                for earlier in &c[..k] {
                    let b = &earlier.bbox;
                    assert!(!(x >= b.x && x <= b.x1() && y >= b.y && y <= b.y1()));
                }
            }
        }
        assert_eq!(detector.candidates(&frame, 1)[0].len(), 1);
    }
}
