//! The frame-wide TCN baseline's input: how large a whole frame is fed to the network, and
//! the random views of the demonstration it is trained on.
//!
//! Why (issue "fair baselines"): the paper's frame-wide TCN was trained on 100 views of the
//! demonstration, and a baseline that squashes a 160×120 frame into 48×48 sees a 20-pixel
//! cube as 6 pixels while the object crops of the method show it at 37. The pipeline's
//! stages read recordings only, so the demonstration cannot be rendered again from new
//! cameras there (that needs the simulator's scene along the demonstration, its ground
//! truth). The views are therefore the demonstration's own cameras, each seen through random
//! similarity warps (zoom, rotation, shift) of its video: pixels only, deterministic for a
//! seed, as many views as the paper's.

use crate::error::{EmbedError, Result};
use crate::tube::{Crop, CropConfig};
use dreamitate_core::BBox;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Views of the demonstration the frame-wide TCN is trained on (the paper's count).
pub const FRAME_VIEWS: usize = 100;

/// What the frame-wide TCN is trained at: its square input's side and its views of the
/// demonstration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FrameInput {
    /// Side of the letterboxed square input ([`frame_input_side`]).
    pub side: usize,
    /// Views trained on ([`random_views`]).
    pub views: usize,
}

/// How a whole frame is fitted into the network's square input.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameFit {
    /// Both sides scaled to the input (what earlier builds did, and what a model file without
    /// the field was trained with): objects are squashed along the longer side.
    #[default]
    Stretch,
    /// The frame centred in a square of its longer side, the rest 0: one scale both ways.
    Letterbox,
}

impl FrameFit {
    /// Whether this is [`FrameFit::Stretch`] (the field's default, left out of files).
    pub fn is_stretch(&self) -> bool {
        *self == FrameFit::Stretch
    }

    /// The box of a `width × height` frame that is cut into the square input.
    pub fn frame_box(self, width: u32, height: u32) -> BBox {
        let (w, h) = (width as f32, height as f32);
        match self {
            FrameFit::Stretch => BBox::new(0.0, 0.0, w, h),
            FrameFit::Letterbox => {
                let s = w.max(h);
                BBox::new(0.5 * (w - s), 0.5 * (h - s), s, s)
            }
        }
    }
}

/// Side of the square, letterboxed frame input at which an object `object_side` camera pixels
/// across spans as many input pixels as in an object crop cut with `crop` (its box padded by
/// `crop.padding` on every side and resized to `crop.size`): the crop's scale applied to the
/// frame's longer side, rounded up.
pub fn frame_input_side(
    width: u32,
    height: u32,
    object_side: f32,
    crop: &CropConfig,
) -> Result<usize> {
    crop.validate()?;
    if !(object_side.is_finite() && object_side >= 1.0) || width == 0 || height == 0 {
        return Err(EmbedError::Config(format!(
            "frame input size needs a frame and an object of at least a pixel, got \
             {width}×{height} and {object_side} px"
        )));
    }
    let scale = crop.size as f64 / ((1.0 + 2.0 * crop.padding as f64) * object_side as f64);
    let side = (width.max(height) as f64 * scale).ceil() as usize;
    let limit = 512;
    if side > limit {
        return Err(EmbedError::Config(format!(
            "a {object_side} px object in a {width}×{height} frame needs a {side} px input, \
             above the network's {limit}"
        )));
    }
    Ok(side)
}

/// The typical object's side in camera pixels: the median over `boxes` of the longer side.
pub fn median_object_side(boxes: &[BBox]) -> Result<f32> {
    let mut sides: Vec<f32> = boxes
        .iter()
        .filter(|b| b.is_finite() && !b.is_empty())
        .map(|b| b.w.max(b.h))
        .collect();
    if sides.is_empty() {
        return Err(EmbedError::NotEnoughData(
            "no object box to size the frame-wide input by".into(),
        ));
    }
    sides.sort_by(f32::total_cmp);
    Ok(sides[sides.len() / 2])
}

/// How far a random view departs from its camera's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ViewRange {
    /// Largest zoom factor either way (1.15: objects 1/1.15 to 1.15 times as large).
    pub max_zoom: f32,
    /// Largest rotation about the image centre, degrees.
    pub max_rotation_deg: f32,
    /// Largest shift along each axis, as a fraction of the input side.
    pub max_shift: f32,
}

impl Default for ViewRange {
    /// Small departures: the rollouts embed the camera's own view, so the views stay around it.
    fn default() -> Self {
        Self {
            max_zoom: 1.15,
            max_rotation_deg: 10.0,
            max_shift: 0.08,
        }
    }
}

impl ViewRange {
    pub fn validate(&self) -> Result<()> {
        let ok = (1.0..=2.0).contains(&self.max_zoom)
            && (0.0..=45.0).contains(&self.max_rotation_deg)
            && (0.0..=0.5).contains(&self.max_shift);
        if !ok {
            return Err(EmbedError::Config(format!(
                "view range needs zoom 1..=2, rotation 0..=45° and shift 0..=0.5, got {self:?}"
            )));
        }
        Ok(())
    }
}

/// A similarity warp of a square input: output pixel p samples the source at
/// c + R(θ)(p − c)/zoom + shift·side, c the centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Warp {
    pub zoom: f32,
    pub rotation_rad: f32,
    /// Shift as a fraction of the side, (x, y).
    pub shift: [f32; 2],
}

impl Warp {
    pub const IDENTITY: Warp = Warp {
        zoom: 1.0,
        rotation_rad: 0.0,
        shift: [0.0, 0.0],
    };

    fn draw(range: &ViewRange, rng: &mut ChaCha8Rng) -> Self {
        let lz = range.max_zoom.ln();
        let r = range.max_rotation_deg.to_radians();
        let s = range.max_shift;
        let mut u = |a: f32| {
            if a > 0.0 {
                rng.random_range(-a..=a)
            } else {
                0.0
            }
        };
        Warp {
            zoom: u(lz).exp(),
            rotation_rad: u(r),
            shift: [u(s), u(s)],
        }
    }
}

/// One training view: a tube (a camera of the demonstration) seen through a warp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    pub tube: usize,
    pub warp: Warp,
}

/// `count` views of `tubes` tubes, dealt round the tubes (view k is tube k mod `tubes`); each
/// tube's first view is its camera's own, the others random warps drawn from `seed`.
pub fn random_views(tubes: usize, count: usize, range: &ViewRange, seed: u64) -> Result<Vec<View>> {
    range.validate()?;
    if tubes == 0 || count < tubes {
        return Err(EmbedError::Config(format!(
            "{count} views cannot cover {tubes} tubes (at least one view per tube)"
        )));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
    Ok((0..count)
        .map(|k| {
            let warp = Warp::draw(range, &mut rng);
            View {
                tube: k % tubes,
                warp: if k < tubes { Warp::IDENTITY } else { warp },
            }
        })
        .collect())
}

/// `crop` (square, `size` per side) seen through `warp`: RGB bilinear, depth nearest (as
/// crops are cut), 0 where the warp samples outside the crop.
pub fn warp_crop(crop: &Crop, size: usize, warp: &Warp) -> Result<Crop> {
    let n = size * size;
    if crop.rgb.len() != 3 * n || crop.depth.len() != n {
        return Err(EmbedError::Size(format!(
            "crop has {} RGB and {} depth values, not {size}×{size}",
            crop.rgb.len(),
            crop.depth.len()
        )));
    }
    let s = size as f32;
    let c = 0.5 * s;
    let (sin, cos) = warp.rotation_rad.sin_cos();
    let inv = 1.0 / warp.zoom;
    let mut rgb = vec![0.0f32; 3 * n];
    let mut depth = vec![0.0f32; n];
    for j in 0..size {
        let py = j as f32 + 0.5 - c;
        for i in 0..size {
            let px = i as f32 + 0.5 - c;
            let x = c + inv * (cos * px - sin * py) + warp.shift[0] * s;
            let y = c + inv * (sin * px + cos * py) + warp.shift[1] * s;
            if !(0.0..s).contains(&x) || !(0.0..s).contains(&y) {
                continue;
            }
            let o = j * size + i;
            depth[o] = crop.depth[(y as usize) * size + x as usize];
            let (fx, fy) = (x - 0.5, y - 0.5);
            let (x0, y0) = (fx.floor(), fy.floor());
            let (ax, ay) = (fx - x0, fy - y0);
            let at = |v: f32| (v as i64).clamp(0, size as i64 - 1) as usize;
            let (xa, xb, ya, yb) = (at(x0), at(x0 + 1.0), at(y0), at(y0 + 1.0));
            for ch in 0..3 {
                let p = &crop.rgb[ch * n..(ch + 1) * n];
                rgb[ch * n + o] = (1.0 - ax) * (1.0 - ay) * p[ya * size + xa]
                    + ax * (1.0 - ay) * p[ya * size + xb]
                    + (1.0 - ax) * ay * p[yb * size + xa]
                    + ax * ay * p[yb * size + xb];
            }
        }
    }
    Ok(Crop { rgb, depth })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_input_side_gives_objects_the_pixels_of_an_object_crop() {
        let crop = CropConfig::default();
        // 48 px crops of boxes padded 15 % per side: a 20 px cube spans 48/1.3 = 36.9 px, so
        // the 160 px side of the frame becomes 160·48/26 = 295.4 → 296.
        assert_eq!(frame_input_side(160, 120, 20.0, &crop).unwrap(), 296);
        // Block-on-Block's bank: median box side 18 px → 160·48/23.4 = 328.2 → 329.
        assert_eq!(frame_input_side(160, 120, 18.0, &crop).unwrap(), 329);
        // A cube that fills a crop's box at its own size keeps the frame's size.
        let unpadded = CropConfig {
            padding: 0.0,
            ..crop
        };
        assert_eq!(frame_input_side(160, 120, 48.0, &unpadded).unwrap(), 160);
        assert_eq!(frame_input_side(120, 160, 24.0, &unpadded).unwrap(), 320);
        // No object, or one so small the input would exceed the network's limit: refused.
        assert!(frame_input_side(160, 120, 0.0, &crop).is_err());
        assert!(frame_input_side(160, 120, 5.0, &crop).is_err());
        let boxes = [
            BBox::new(0.0, 0.0, 20.0, 23.0),
            BBox::new(5.0, 5.0, 17.0, 17.0),
            BBox::new(1.0, 1.0, 14.0, 18.0),
            BBox::new(1.0, 1.0, 0.0, 18.0),
        ];
        assert_eq!(median_object_side(&boxes).unwrap(), 18.0);
        assert!(median_object_side(&boxes[3..]).is_err());
    }

    #[test]
    fn the_letterbox_keeps_one_scale_both_ways() {
        assert_eq!(
            FrameFit::Letterbox.frame_box(160, 120),
            BBox::new(0.0, -20.0, 160.0, 160.0)
        );
        assert_eq!(
            FrameFit::Stretch.frame_box(160, 120),
            BBox::new(0.0, 0.0, 160.0, 120.0)
        );
    }

    #[test]
    fn views_are_distinct_and_the_same_for_a_seed() {
        let range = ViewRange::default();
        let views = random_views(2, FRAME_VIEWS, &range, 7).unwrap();
        assert_eq!(views.len(), 100);
        // Each camera's own view first, then warps dealt round the cameras.
        assert_eq!(
            views[0],
            View {
                tube: 0,
                warp: Warp::IDENTITY
            }
        );
        assert_eq!(
            views[1],
            View {
                tube: 1,
                warp: Warp::IDENTITY
            }
        );
        assert_eq!(views.iter().filter(|v| v.tube == 1).count(), 50);
        for (k, v) in views.iter().enumerate() {
            let w = v.warp;
            assert!(
                w.zoom >= 1.0 / 1.15 - 1e-6 && w.zoom <= 1.15 + 1e-6,
                "{k}: {w:?}"
            );
            assert!(
                w.rotation_rad.abs() <= 10f32.to_radians() + 1e-6,
                "{k}: {w:?}"
            );
            assert!(w.shift.iter().all(|s| s.abs() <= 0.08 + 1e-6), "{k}: {w:?}");
            for u in &views[..k] {
                assert_ne!(u, v, "views {k} and another are the same");
            }
        }
        // The same seed gives the same views; another seed others.
        assert_eq!(random_views(2, 100, &range, 7).unwrap(), views);
        let other = random_views(2, 100, &range, 8).unwrap();
        assert_eq!(other[..2], views[..2]);
        assert!(other[2..].iter().zip(&views[2..]).all(|(a, b)| a != b));
        assert!(random_views(3, 2, &range, 7).is_err());
        assert!(random_views(0, 2, &range, 7).is_err());
    }

    #[test]
    fn a_warp_moves_the_pixels_it_says() {
        // A single bright RGB pixel at (5, 2) and a depth reading beside it in an 8×8 crop.
        let size = 8;
        let mut crop = Crop {
            rgb: vec![0.0; 3 * 64],
            depth: vec![0.0; 64],
        };
        crop.rgb[2 * size + 5] = 1.0;
        crop.depth[2 * size + 5] = 0.5;
        let same = warp_crop(&crop, size, &Warp::IDENTITY).unwrap();
        assert_eq!(same, crop);
        // Shifted by a quarter of the side (2 px) in x: output (3, 2) samples source (5, 2).
        let shifted = Warp {
            shift: [0.25, 0.0],
            ..Warp::IDENTITY
        };
        let out = warp_crop(&crop, size, &shifted).unwrap();
        assert_eq!(out.rgb[2 * size + 3], 1.0);
        assert_eq!(out.depth[2 * size + 3], 0.5);
        assert_eq!(out.rgb.iter().sum::<f32>(), 1.0);
        // What the shift brings in from outside the crop is 0.
        assert_eq!(out.rgb[2 * size + 7], 0.0);
        // A half turn maps (5, 2) to (2, 5).
        let turned = Warp {
            rotation_rad: std::f32::consts::PI,
            ..Warp::IDENTITY
        };
        let out = warp_crop(&crop, size, &turned).unwrap();
        assert!(
            (out.rgb[5 * size + 2] - 1.0).abs() < 1e-4,
            "{:?}",
            &out.rgb[..64]
        );
        assert_eq!(out.depth[5 * size + 2], 0.5);
        assert!(warp_crop(&crop, 7, &turned).is_err());
    }
}
