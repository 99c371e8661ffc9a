//! A synthetic sample source: coloured rectangles, each label one colour, on a noisy
//! background, partly hidden by each other and by a grey "arm" bar.
//!
//! It exists so the detector's training, checkpointing and evaluation can be tested in seconds
//! without a simulator or an object bank, on data with the same shape as dreamed samples
//! (amodal boxes, visible masks, occlusion).

use crate::data::{SampleObject, SampleSource, TrainSample};
use crate::error::DetectError;
use dreamitate_core::{BBox, DepthImage, Frame, Mask, Rgb, RgbImage};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Distinct colours for up to eight labels.
const COLOURS: [[u8; 3]; 8] = [
    [220, 40, 40],
    [40, 80, 220],
    [40, 190, 60],
    [230, 200, 40],
    [180, 60, 200],
    [40, 200, 200],
    [240, 130, 30],
    [250, 250, 250],
];

/// Coloured-rectangle scenes of a fixed size; `sample(i)` depends only on `(seed, i)`.
#[derive(Debug, Clone)]
pub struct Synthetic {
    labels: Vec<String>,
    width: u32,
    height: u32,
    seed: u64,
}

impl Synthetic {
    /// A source with `num_labels` (≤ 8) objects on `width × height` images.
    pub fn new(num_labels: usize, width: u32, height: u32, seed: u64) -> Result<Self, DetectError> {
        if num_labels == 0 || num_labels > COLOURS.len() {
            return Err(DetectError::Setup(format!(
                "synthetic scenes support 1 to {} labels, not {num_labels}",
                COLOURS.len()
            )));
        }
        if width < 16 || height < 16 {
            return Err(DetectError::Setup(
                "synthetic images must be at least 16x16".into(),
            ));
        }
        Ok(Self {
            labels: (0..num_labels).map(|i| format!("object-{i}")).collect(),
            width,
            height,
            seed,
        })
    }

    fn render(&self, index: u64) -> TrainSample {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed.wrapping_mul(31).wrapping_add(index));
        let (w, h) = (self.width, self.height);
        let base: [f32; 3] = std::array::from_fn(|_| rng.random_range(60.0..160.0));
        let mut rgb = RgbImage::from_fn(w, h, |_, _| {
            Rgb(base.map(|b| (b + rng.random_range(-25.0..25.0)).clamp(0.0, 255.0) as u8))
        });
        let mut depth = DepthImage::new(w, h);
        depth.as_raw_mut().fill(0.9);
        let mut owner: Vec<Option<usize>> = vec![None; (w * h) as usize];
        let mut boxes = Vec::new();
        let min_side = (w.min(h) as f32 * 0.12).max(4.0);
        let max_side = w.min(h) as f32 * 0.3;
        for (l, colour) in COLOURS.iter().enumerate().take(self.labels.len()) {
            if rng.random::<f32>() > 0.85 {
                continue;
            }
            let bw = rng.random_range(min_side..max_side);
            let bh = rng.random_range(min_side..max_side);
            // Partly outside the image now and then, so clipped amodal boxes are exercised.
            let x = rng.random_range(-0.2 * bw..w as f32 - 0.8 * bw);
            let y = rng.random_range(-0.2 * bh..h as f32 - 0.8 * bh);
            let b = BBox::new(x, y, bw, bh);
            for py in (b.y.max(0.0) as u32)..(b.y1().min(h as f32).ceil() as u32) {
                for px in (b.x.max(0.0) as u32)..(b.x1().min(w as f32).ceil() as u32) {
                    let shade = 1.0 - 0.25 * (py as f32 - b.y) / bh;
                    rgb.put_pixel(px, py, Rgb(colour.map(|c| (c as f32 * shade) as u8)));
                    depth.set(px, py, 0.8);
                    owner[(py * w + px) as usize] = Some(l);
                }
            }
            boxes.push((l, b));
        }
        // A grey bar across part of the image: the arm or the hand in a demonstration.
        if rng.random::<f32>() < 0.6 {
            let bar_w = rng.random_range(0.06..0.14) * w as f32;
            let x0 = rng.random_range(0.0..w as f32 - bar_w);
            let y1 = rng.random_range(0.3..0.8) * h as f32;
            for py in 0..(y1 as u32) {
                for px in (x0 as u32)..((x0 + bar_w) as u32) {
                    rgb.put_pixel(px, py, Rgb([120, 120, 125]));
                    depth.set(px, py, 0.6);
                    owner[(py * w + px) as usize] = None;
                }
            }
        }
        let objects = boxes
            .into_iter()
            .map(|(l, b)| {
                let visible_mask =
                    Mask::from_fn(w, h, |x, y| owner[(y * w + x) as usize] == Some(l));
                let full = b.clip(w, h).area().max(1.0);
                SampleObject {
                    label: l,
                    amodal_bbox: b,
                    occluded_fraction: (1.0 - visible_mask.area() as f32 / full).clamp(0.0, 1.0),
                    visible_mask,
                }
            })
            .collect();
        TrainSample {
            frame: Frame::new(rgb, depth).expect("sizes agree by construction"),
            objects,
        }
    }
}

impl SampleSource for Synthetic {
    fn labels(&self) -> &[String] {
        &self.labels
    }

    fn sample(&self, index: u64) -> Result<TrainSample, DetectError> {
        Ok(self.render(index))
    }
}
