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
        let c = &self.config;
        let mut input = Vec::with_capacity(
            frames.len() * c.in_channels() * (c.input_width * c.input_height) as usize,
        );
        for f in frames {
            input.extend(encode_input(c, f));
        }
        let x = Tensor::<4>::from_data(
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
        );
        let raw = RawOutput::from(self.net.forward(x));
        frames
            .iter()
            .enumerate()
            .map(|(b, f)| self.decode(&raw, b, f.width(), f.height()))
            .collect()
    }

    /// Reads the peak, the box at the peak and the mask of every label of batch item `b`.
    fn decode(&self, raw: &RawOutput, b: usize, width: u32, height: u32) -> Vec<Detection> {
        let c = &self.config;
        let k = c.labels.len();
        let [hh, wh] = c.head_size();
        let [hm, wm] = c.mask_size();
        let cell = hh * wh;
        let sx = width as f32 / c.input_width as f32;
        let sy = height as f32 / c.input_height as f32;
        let stride = c.head_stride as f32;
        (0..k)
            .map(|l| {
                let heat = &raw.heat[(b * k + l) * cell..(b * k + l + 1) * cell];
                let (peak, logit) =
                    heat.iter()
                        .copied()
                        .enumerate()
                        .fold((0, f32::NEG_INFINITY), |best, cur| {
                            if cur.1 > best.1 { cur } else { best }
                        });
                let (ix, iy) = ((peak % wh) as f32, (peak / wh) as f32);
                let at = |ch: usize| {
                    raw.boxes[(b * BOX_CHANNELS * k + BOX_CHANNELS * l + ch) * cell + peak]
                };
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
            })
            .collect()
    }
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
