//! Object tubes: one object's amodal-box crops over a video, resized to the network's input.
//!
//! Crops are resampled by hand rather than through `image::imageops` because the box is
//! sub-pixel and may reach outside the image (padding), and depth needs nearest-neighbour
//! sampling: interpolating across a silhouette would invent depths between object and table,
//! and 0 ("no reading") must stay distinguishable from a real depth.

use crate::error::{EmbedError, Result};
use crate::frame::FrameFit;
use crate::perception::{FrameRef, Perception, best_of};
use dreamitate_core::{BBox, Frame, Recording};
use serde::{Deserialize, Serialize};

/// How crops are cut and normalised.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CropConfig {
    /// Side of the square network input in pixels.
    pub size: usize,
    /// Box growth on every side, as a fraction of its size, so the object's outline and what
    /// touches it (a gripper) stay in view.
    pub padding: f32,
    /// Depth is given relative to the crop's median depth, divided by this (metres): the
    /// network sees shape, not distance to the camera, which differs between views.
    pub depth_range_m: f32,
}

impl Default for CropConfig {
    fn default() -> Self {
        Self {
            size: 48,
            padding: 0.15,
            depth_range_m: 0.05,
        }
    }
}

impl CropConfig {
    pub fn validate(&self) -> Result<()> {
        if !(8..=512).contains(&self.size)
            || !(0.0..=2.0).contains(&self.padding)
            || !crate::positive(self.depth_range_m as f64)
        {
            return Err(EmbedError::Config(format!(
                "crop size must be 8..=512, padding 0..=2 and depth range > 0, got {self:?}"
            )));
        }
        Ok(())
    }

    /// Floats in one crop: 3 RGB planes and one depth plane.
    pub fn rgb_len(&self) -> usize {
        3 * self.size * self.size
    }

    pub fn depth_len(&self) -> usize {
        self.size * self.size
    }
}

/// One network input: RGB planes in [-1, 1] (channel-major) and one relative-depth plane.
#[derive(Debug, Clone, PartialEq)]
pub struct Crop {
    pub rgb: Vec<f32>,
    pub depth: Vec<f32>,
}

/// Cuts `bbox` (padded) out of `frame` and resizes it to `size × size`; pixels outside the
/// image are 0 in every plane.
pub fn crop(frame: &Frame, bbox: &BBox, config: &CropConfig) -> Result<Crop> {
    if !bbox.is_finite() || bbox.is_empty() {
        return Err(EmbedError::Size(format!(
            "cannot crop an empty or non-finite box {bbox:?}"
        )));
    }
    let b = bbox.padded(config.padding);
    let s = config.size;
    let (w, h) = (frame.width() as i64, frame.height() as i64);
    let rgb_img = frame.rgb();
    let depth_img = frame.depth();
    let mut rgb = vec![0.0f32; 3 * s * s];
    let mut depth = vec![0.0f32; s * s];
    let mut valid = Vec::with_capacity(s * s);
    let sx = b.w / s as f32;
    let sy = b.h / s as f32;
    for j in 0..s {
        // Sample position in continuous image coordinates (pixel centres at +0.5).
        let y = b.y + (j as f32 + 0.5) * sy;
        for i in 0..s {
            let x = b.x + (i as f32 + 0.5) * sx;
            let o = j * s + i;
            let (xn, yn) = (x.floor() as i64, y.floor() as i64);
            if xn >= 0 && yn >= 0 && xn < w && yn < h {
                let d = depth_img.get(xn as u32, yn as u32);
                if d > 0.0 {
                    depth[o] = d;
                    valid.push(d);
                }
            }
            // Bilinear RGB between the four nearest pixel centres, clamped at the border.
            let (fx, fy) = (x - 0.5, y - 0.5);
            if x < 0.0 || y < 0.0 || x >= w as f32 || y >= h as f32 {
                continue;
            }
            let (x0, y0) = (fx.floor(), fy.floor());
            let (ax, ay) = (fx - x0, fy - y0);
            let clampx = |v: f32| (v as i64).clamp(0, w - 1) as u32;
            let clampy = |v: f32| (v as i64).clamp(0, h - 1) as u32;
            let (xa, xb, ya, yb) = (clampx(x0), clampx(x0 + 1.0), clampy(y0), clampy(y0 + 1.0));
            let p = |xx, yy| rgb_img.get_pixel(xx, yy).0;
            let (p00, p10, p01, p11) = (p(xa, ya), p(xb, ya), p(xa, yb), p(xb, yb));
            for c in 0..3 {
                let v = (1.0 - ax) * (1.0 - ay) * p00[c] as f32
                    + ax * (1.0 - ay) * p10[c] as f32
                    + (1.0 - ax) * ay * p01[c] as f32
                    + ax * ay * p11[c] as f32;
                rgb[c * s * s + o] = v / 127.5 - 1.0;
            }
        }
    }
    if !valid.is_empty() {
        valid.sort_by(f32::total_cmp);
        let med = valid[valid.len() / 2];
        for d in &mut depth {
            if *d > 0.0 {
                *d = ((*d - med) / config.depth_range_m).clamp(-3.0, 3.0);
            }
        }
    }
    Ok(Crop { rgb, depth })
}

/// One object's crops in one view, with the frame index of each (frames where the object was
/// not found are absent, so windows are measured in frames, not in tube positions).
#[derive(Debug, Clone)]
pub struct Tube {
    pub label: String,
    pub view: usize,
    pub frames: Vec<usize>,
    pub crops: Vec<Crop>,
}

/// Object tubes of every task object in every view of an episode; `labels` empty means the
/// episode's task labels.
pub fn object_tubes(
    episode: &Recording,
    perception: &dyn Perception,
    labels: &[String],
    config: &CropConfig,
    min_score: f32,
) -> Result<Vec<Tube>> {
    let labels: Vec<String> = if labels.is_empty() {
        episode.meta().labels.clone()
    } else {
        labels.to_vec()
    };
    let mut tubes = Vec::new();
    for view in 0..episode.num_views() {
        let mut per_label: Vec<Tube> = labels
            .iter()
            .map(|l| Tube {
                label: l.clone(),
                view,
                frames: Vec::new(),
                crops: Vec::new(),
            })
            .collect();
        for index in 0..episode.num_frames() {
            let frame = episode.frame(view, index)?;
            let obs = perception.observe(&frame, FrameRef { view, index })?;
            for tube in &mut per_label {
                if let Some(o) = best_of(&obs, &tube.label, min_score) {
                    tube.frames.push(index);
                    let c = crop(&frame, &o.bbox, config).map_err(|e| {
                        EmbedError::Size(format!(
                            "{} ('{}'): {e}",
                            episode.rgb_path(view, index).display(),
                            tube.label
                        ))
                    })?;
                    tube.crops.push(c);
                }
            }
        }
        tubes.extend(per_label.into_iter().filter(|t| !t.frames.is_empty()));
    }
    Ok(tubes)
}

/// Whole-frame "tubes" (one per view) for the frame-wide TCN baseline, each frame letterboxed
/// into the square input ([`FrameFit::Letterbox`]: one scale both ways, as the trained model
/// records).
pub fn frame_tubes(episode: &Recording, config: &CropConfig) -> Result<Vec<Tube>> {
    let mut tubes = Vec::new();
    let cfg = CropConfig {
        padding: 0.0,
        ..*config
    };
    for view in 0..episode.num_views() {
        let k = episode.camera(view)?.intrinsics;
        let full = FrameFit::Letterbox.frame_box(k.width, k.height);
        let mut t = Tube {
            label: "frame".into(),
            view,
            frames: Vec::new(),
            crops: Vec::new(),
        };
        for index in 0..episode.num_frames() {
            let frame = episode.frame(view, index)?;
            t.frames.push(index);
            t.crops.push(crop(&frame, &full, &cfg)?);
        }
        tubes.push(t);
    }
    Ok(tubes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dreamitate_core::{DepthImage, Rgb, RgbImage};

    #[test]
    fn crop_of_uniform_patch_and_outside_is_zero() {
        let rgb = RgbImage::from_fn(40, 30, |x, _| {
            if x < 20 {
                Rgb([255, 0, 0])
            } else {
                Rgb([0, 0, 255])
            }
        });
        let mut depth = DepthImage::new(40, 30);
        depth.as_raw_mut().fill(1.0);
        let frame = Frame::new(rgb, depth).unwrap();
        let cfg = CropConfig {
            size: 8,
            padding: 0.0,
            depth_range_m: 0.1,
        };
        let c = crop(&frame, &BBox::new(2.0, 2.0, 10.0, 10.0), &cfg).unwrap();
        assert!(c.rgb[..64].iter().all(|v| (v - 1.0).abs() < 1e-5));
        assert!(c.rgb[64..].iter().all(|v| (v + 1.0).abs() < 1e-5));
        assert!(c.depth.iter().all(|v| v.abs() < 1e-6));
        // Half the box lies left of the image: those samples stay 0.
        let c = crop(&frame, &BBox::new(-8.0, 0.0, 16.0, 16.0), &cfg).unwrap();
        assert_eq!(c.rgb[0], 0.0);
        assert!((c.rgb[7] - 1.0).abs() < 1e-5);
        assert!(crop(&frame, &BBox::new(0.0, 0.0, 0.0, 5.0), &cfg).is_err());
    }
}
