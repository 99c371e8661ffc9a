//! Training samples, on-line augmentation and the encoding of samples into network inputs and
//! dense targets.
//!
//! A sample is a frame plus, per object, its label, amodal box and visible mask — exactly what the
//! dreaming stage produces. Everything random here is drawn from a generator seeded by the run
//! seed and the sample's index, so a sample looks the same however many threads prepare it and
//! whether or not the run was resumed.

use crate::error::DetectError;
use crate::model::{BOX_CHANNELS, ModelConfig};
use dreamitate_core::frame::black_out_rects;
use dreamitate_core::{BBox, DepthImage, Frame, Mask, RgbImage};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// An object in a training sample.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleObject {
    /// Index of the label in the model's label list.
    pub label: usize,
    /// Amodal box (whole object, hidden parts included), image coordinates, not yet clipped.
    pub amodal_bbox: BBox,
    /// Visible pixels, frame size.
    pub visible_mask: Mask,
    /// Fraction of the object hidden by other things, in `[0, 1]`.
    pub occluded_fraction: f32,
}

/// One labelled training image.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainSample {
    pub frame: Frame,
    pub objects: Vec<SampleObject>,
}

/// Where training samples come from: the dreaming stream, a dreamed dataset on disk, or (in
/// tests) a synthetic generator. `sample(i)` must be a pure function of `i`, which is what makes
/// resumed runs identical to uninterrupted ones.
pub trait SampleSource: Sync {
    /// Labels in task order; sample objects index into this list.
    fn labels(&self) -> &[String];
    /// The `index`-th sample of the stream.
    fn sample(&self, index: u64) -> Result<TrainSample, DetectError>;
}

/// An object is taught as "present" (a heatmap peak and a box) only when this much of it can be
/// seen; fainter traces still teach the mask but are not forced to fire the detector.
pub const MIN_VISIBLE_PIXELS: usize = 12;
/// Objects hidden more than this are taught as absent, like the paper's missed detections.
pub const MAX_OCCLUDED_FRACTION: f32 = 0.9;

/// On-line augmentation applied to every training sample. Geometry changes (flip, shift)
/// move masks and boxes with the pixels; photometric ones (gain, bias, noise, depth noise)
/// bridge the gap between dreamed and real frames.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Augment {
    /// Probability of a horizontal flip.
    pub flip: f32,
    /// Maximum shift as a fraction of the image size.
    pub shift: f32,
    /// Maximum relative per-channel colour gain change.
    pub gain: f32,
    /// Maximum brightness offset (0–255 units).
    pub bias: f32,
    /// Standard deviation of per-pixel noise (0–255 units).
    pub noise: f32,
    /// Most random flat-coloured bars pasted over the image (uniform 0..=n): stand-ins for the
    /// arm, the hand and the occluder panels that dreamed images lack. They hide parts of
    /// objects, whose visible masks shrink while their amodal boxes stay, which is what teaches
    /// the box head to see through occlusion.
    #[serde(default)]
    pub occluders: u32,
    /// Most black-out patches per image (uniform 0..=n): rectangles whose colour is set to
    /// black while depth and the object masks stay, as the simulator's `BlackOut` disturbs
    /// recorded frames (the paper's experiment; the Block-in-Bowl imitation records with it).
    /// With 4, the red cube's box AP50 on held-out black-out frames went 0.52 → 0.60 (one
    /// 1200-step run, together with distractors placed over objects).
    #[serde(default)]
    pub black_outs: u32,
    /// Largest black-out side as a fraction of the image width (the simulator's 16 px at
    /// 160 px wide is 0.1).
    #[serde(default)]
    pub black_out_size: f32,
}

impl Default for Augment {
    fn default() -> Self {
        Self {
            flip: 0.5,
            shift: 0.08,
            gain: 0.15,
            bias: 20.0,
            noise: 4.0,
            occluders: 2,
            black_outs: 4,
            black_out_size: 0.1,
        }
    }
}

impl Augment {
    /// No augmentation (evaluation, or tests that need exact pixels).
    pub fn none() -> Self {
        Self {
            flip: 0.0,
            shift: 0.0,
            gain: 0.0,
            bias: 0.0,
            noise: 0.0,
            occluders: 0,
            black_outs: 0,
            black_out_size: 0.0,
        }
    }

    /// Applies the augmentation to a sample with a generator seeded from `(seed, index)`.
    ///
    /// Written over the raw rows with each output column's and row's source looked up once
    /// (the per-pixel accessors and closures cost more than the arithmetic); the random draws
    /// and every value are those of the per-pixel form, which a test keeps as the reference,
    /// since every trained detector depends on them to the bit.
    pub fn apply(&self, sample: &TrainSample, seed: u64, index: u64) -> TrainSample {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let (w, h) = (sample.frame.width(), sample.frame.height());
        let flip = rng.random::<f32>() < self.flip;
        let max_dx = (self.shift * w as f32).round() as i64;
        let max_dy = (self.shift * h as f32).round() as i64;
        let dx = if max_dx > 0 {
            rng.random_range(-max_dx..=max_dx)
        } else {
            0
        };
        let dy = if max_dy > 0 {
            rng.random_range(-max_dy..=max_dy)
        } else {
            0
        };
        // The output is the source flipped, then shifted by (dx, dy): output pixel (x, y) shows
        // source pixel (unflip(x - dx), y - dy); outside the source, edges are replicated.
        // Each axis as a table: the source coordinate (clamped) and whether it was inside.
        let axis = |n: u32, shift: i64, flip: bool| -> Vec<(usize, bool)> {
            (0..n as i64)
                .map(|o| {
                    let s = o - shift;
                    let s = if flip { n as i64 - 1 - s } else { s };
                    (s.clamp(0, n as i64 - 1) as usize, s >= 0 && s < n as i64)
                })
                .collect()
        };
        let cols = axis(w, dx, flip);
        let rows = axis(h, dy, false);
        let gains: [f32; 3] =
            std::array::from_fn(|_| 1.0 + self.gain * (2.0 * rng.random::<f32>() - 1.0));
        let bias = self.bias * (2.0 * rng.random::<f32>() - 1.0);
        let noise = self.noise;
        let (wu, hu) = (w as usize, h as usize);
        let rgb_in = sample.frame.rgb().as_raw();
        let depth_in = sample.frame.depth().as_raw();
        let mut rgb = RgbImage::new(w, h);
        let mut depth = DepthImage::new(w, h);
        {
            let rgb_out: &mut [u8] = &mut rgb;
            let depth_out = depth.as_raw_mut();
            // A row's noise draws, two per colour value in pixel order, taken in one call: the
            // generator's words in the order single draws would take them.
            let mut draws = vec![0u32; if noise > 0.0 { 6 * wu } else { 0 }];
            for (y, &(sy, _)) in rows.iter().enumerate() {
                let src_rgb = &rgb_in[3 * sy * wu..][..3 * wu];
                let src_depth = &depth_in[sy * wu..][..wu];
                let out_rgb = &mut rgb_out[3 * y * wu..][..3 * wu];
                let out_depth = &mut depth_out[y * wu..][..wu];
                rng.fill(&mut draws[..]);
                for (x, &(sx, _)) in cols.iter().enumerate() {
                    let p = &src_rgb[3 * sx..3 * sx + 3];
                    for c in 0..3 {
                        let n = if noise > 0.0 {
                            let d = &draws[6 * x + 2 * c..][..2];
                            noise * (unit_f32(d[0]) + unit_f32(d[1]) - 1.0) * 1.7
                        } else {
                            0.0
                        };
                        out_rgb[3 * x + c] = round_to_u8(p[c] as f32 * gains[c] + bias + n);
                    }
                    out_depth[x] = src_depth[sx];
                }
            }
        }
        // Occluding bars: long thin rectangles of one colour, nearer than the scene.
        let n_bars = if self.occluders > 0 {
            rng.random_range(0..=self.occluders)
        } else {
            0
        };
        let mut hidden = vec![false; wu * hu];
        for _ in 0..n_bars {
            let (bw, bh) = if rng.random::<bool>() {
                (
                    rng.random_range(0.05..0.15) * w as f32,
                    rng.random_range(0.2..0.7) * h as f32,
                )
            } else {
                (
                    rng.random_range(0.2..0.7) * w as f32,
                    rng.random_range(0.05..0.15) * h as f32,
                )
            };
            let x0 = rng.random_range(-0.5 * bw..w as f32 - 0.5 * bw);
            let y0 = rng.random_range(-0.5 * bh..h as f32 - 0.5 * bh);
            let colour: [u8; 3] = std::array::from_fn(|_| rng.random_range(20..235));
            let xs = (x0.max(0.0) as usize)..((x0 + bw).min(w as f32) as usize);
            let rgb_out: &mut [u8] = &mut rgb;
            let depth_out = depth.as_raw_mut();
            for y in (y0.max(0.0) as usize)..((y0 + bh).min(h as f32) as usize) {
                let row = y * wu;
                for x in xs.clone() {
                    rgb_out[3 * (row + x)..3 * (row + x) + 3].copy_from_slice(&colour);
                    let d = &mut depth_out[row + x];
                    if *d > 0.1 {
                        *d -= 0.1;
                    }
                    hidden[row + x] = true;
                }
            }
        }
        // Black-out patches after everything else, so that a configuration without them draws
        // the same random numbers as before they existed (old runs resume exactly).
        let n_black = if self.black_outs > 0 && self.black_out_size > 0.0 {
            rng.random_range(0..=self.black_outs)
        } else {
            0
        };
        let side = ((self.black_out_size * w as f32).round() as u32).clamp(1, w.min(h).max(1));
        black_out_rects(&mut rgb, n_black as usize, side, |r| rng.random_range(r));
        let frame = Frame::new(rgb, depth).expect("sizes agree by construction");
        let objects = sample
            .objects
            .iter()
            .map(|o| {
                let m = &o.visible_mask;
                let (mw, raw) = (m.width() as usize, m.as_raw());
                let mut visible = vec![0u8; wu * hu];
                for (y, &(sy, y_inside)) in rows.iter().enumerate() {
                    if !y_inside {
                        continue;
                    }
                    let src = &raw[sy * mw..];
                    let out = &mut visible[y * wu..][..wu];
                    let hid = &hidden[y * wu..][..wu];
                    for ((v, &(sx, x_inside)), &hid) in out.iter_mut().zip(&cols).zip(hid) {
                        *v = u8::from(x_inside && !hid && src[sx] != 0);
                    }
                }
                let visible_mask =
                    Mask::from_raw(w, h, visible).expect("sizes agree by construction");
                let before = m.area().max(1) as f32;
                let kept = visible_mask.area() as f32 / before;
                let b = o.amodal_bbox;
                let x0 = if flip { w as f32 - b.x1() } else { b.x } + dx as f32;
                let amodal_bbox = BBox::new(x0, b.y + dy as f32, b.w, b.h);
                SampleObject {
                    label: o.label,
                    amodal_bbox,
                    visible_mask,
                    occluded_fraction: 1.0 - (1.0 - o.occluded_fraction) * kept.min(1.0),
                }
            })
            .collect();
        TrainSample { frame, objects }
    }
}

/// The `f32` in `[0, 1)` that `rng.random::<f32>()` makes of the generator's next word (its
/// top 24 bits, scaled by 2⁻²⁴), for words drawn in bulk; the augmentation's reference test
/// fails if the library's conversion ever differs.
fn unit_f32(word: u32) -> f32 {
    (1.0 / (1u32 << 24) as f32) * ((word >> 8) as f32)
}

/// `x.round().clamp(0.0, 255.0) as u8` without the `roundf` call (a library call per colour
/// value on targets without SSE4.1): clamping first changes nothing (both end at 0 below zero
/// and at 255 above 255, and NaN still gives 0), and within `[0, 255]` the integer part is
/// exact, so rounding half away from zero is a comparison of the fraction with one half.
fn round_to_u8(x: f32) -> u8 {
    let x = x.clamp(0.0, 255.0);
    let whole = x as u32;
    (whole + u32::from(x - whole as f32 >= 0.5)) as u8
}

/// Normalised network input of one frame, `[C, H, W]` row-major, resized to the model's input
/// size with bilinear interpolation.
pub fn encode_input(config: &ModelConfig, frame: &Frame) -> Vec<f32> {
    let (w, h) = (config.input_width as usize, config.input_height as usize);
    let c = config.in_channels();
    let mut out = vec![0f32; c * w * h];
    let (fw, fh) = (frame.width() as usize, frame.height() as usize);
    let same = fw == w && fh == h;
    let rgb = frame.rgb().as_raw();
    let depth = frame.depth().as_raw();
    let sx = fw as f32 / w as f32;
    let sy = fh as f32 / h as f32;
    for y in 0..h {
        for x in 0..w {
            let (px, d) = if same {
                let i = y * fw + x;
                (
                    [rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]].map(f32::from),
                    depth[i],
                )
            } else {
                bilinear(
                    rgb,
                    depth,
                    fw,
                    fh,
                    (x as f32 + 0.5) * sx - 0.5,
                    (y as f32 + 0.5) * sy - 0.5,
                )
            };
            let o = y * w + x;
            for ch in 0..3 {
                out[ch * w * h + o] = (px[ch] / 255.0 - config.rgb_mean[ch]) / config.rgb_std[ch];
            }
            if config.use_depth {
                out[3 * w * h + o] = if d > 0.0 {
                    (d - config.depth_mean) / config.depth_std
                } else {
                    0.0
                };
            }
        }
    }
    out
}

fn bilinear(rgb: &[u8], depth: &[f32], w: usize, h: usize, fx: f32, fy: f32) -> ([f32; 3], f32) {
    let fx = fx.clamp(0.0, (w - 1) as f32);
    let fy = fy.clamp(0.0, (h - 1) as f32);
    let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (ax, ay) = (fx - x0 as f32, fy - y0 as f32);
    let wts = [
        ((1.0 - ax) * (1.0 - ay), y0 * w + x0),
        (ax * (1.0 - ay), y0 * w + x1),
        ((1.0 - ax) * ay, y1 * w + x0),
        (ax * ay, y1 * w + x1),
    ];
    let mut px = [0f32; 3];
    for (wt, i) in wts {
        for c in 0..3 {
            px[c] += wt * rgb[3 * i + c] as f32;
        }
    }
    // Depth is taken from the nearest pixel: blending across an object edge would invent depth
    // that is on neither surface.
    let (_, nearest) = wts.iter().copied().fold(
        (-1.0, 0),
        |best, cur| if cur.0 > best.0 { cur } else { best },
    );
    (px, depth[nearest])
}

/// Dense training targets of one sample at the model's head and mask resolutions.
#[derive(Debug, Clone, PartialEq)]
pub struct Targets {
    /// Gaussian centre heatmap `[K, Hh, Wh]`.
    pub heat: Vec<f32>,
    /// 1 at each present object's peak cell `[K, Hh, Wh]`.
    pub peak: Vec<f32>,
    /// Box regression targets `[4K, Hh, Wh]`.
    pub boxes: Vec<f32>,
    /// Box loss weights `[4K, Hh, Wh]` (non-zero around present objects' centres).
    pub box_weight: Vec<f32>,
    /// Soft visible-mask targets `[K, Hm, Wm]` (fraction of each cell covered).
    pub mask: Vec<f32>,
    /// 1 on the mask cells inside each object's amodal box grown by [`MASK_REGION_MARGIN`]
    /// `[K, Hm, Wm]`: where the mask is read at inference, and so where its loss is normalised
    /// per object.
    pub mask_region: Vec<f32>,
    /// 1 for each label with an object in the sample (visible or not) `[K]`.
    pub mask_objects: Vec<f32>,
}

/// Input pixels around the amodal box inside which an object's mask is taught per object:
/// inference keeps mask pixels up to 2 px outside the predicted box, and boxes are off by a
/// pixel or two.
pub const MASK_REGION_MARGIN: f32 = 4.0;

/// Whether an object is taught (and evaluated) as present.
pub fn is_present(visible_pixels: usize, occluded_fraction: f32, scale: f32) -> bool {
    visible_pixels as f32 * scale >= MIN_VISIBLE_PIXELS as f32
        && occluded_fraction <= MAX_OCCLUDED_FRACTION
}

/// Encodes a sample's objects as dense targets.
pub fn encode_targets(config: &ModelConfig, sample: &TrainSample) -> Targets {
    let k = config.labels.len();
    let [hh, wh] = config.head_size();
    let [hm, wm] = config.mask_size();
    let (fw, fh) = (sample.frame.width(), sample.frame.height());
    let sx = config.input_width as f32 / fw as f32;
    let sy = config.input_height as f32 / fh as f32;
    let mut t = Targets {
        heat: vec![0.0; k * hh * wh],
        peak: vec![0.0; k * hh * wh],
        boxes: vec![0.0; BOX_CHANNELS * k * hh * wh],
        box_weight: vec![0.0; BOX_CHANNELS * k * hh * wh],
        mask: vec![0.0; k * hm * wm],
        mask_region: vec![0.0; k * hm * wm],
        mask_objects: vec![0.0; k],
    };
    let cell = hh * wh;
    let ms = config.mask_stride as f32;
    for o in &sample.objects {
        if o.label >= k {
            continue;
        }
        let l = o.label;
        // Visible mask, averaged over the mask cells (input coordinates: stride × scale).
        let mut area = 0usize;
        for (x, y) in o.visible_mask.pixels() {
            area += 1;
            let mx = ((x as f32 + 0.5) * sx / ms) as usize;
            let my = ((y as f32 + 0.5) * sy / ms) as usize;
            if mx < wm && my < hm {
                t.mask[l * hm * wm + my * wm + mx] += sx * sy / (ms * ms);
            }
        }
        let b = o.amodal_bbox.clip(fw, fh);
        if !b.is_empty() {
            t.mask_objects[l] = 1.0;
            let cells = |lo: f32, hi: f32, scale: f32, n: usize| {
                let a = (((lo - MASK_REGION_MARGIN) * scale / ms).floor().max(0.0)) as usize;
                let z = (((hi + MASK_REGION_MARGIN) * scale / ms).ceil().max(0.0) as usize).min(n);
                a..z
            };
            for my in cells(b.y, b.y1(), sy, hm) {
                for mx in cells(b.x, b.x1(), sx, wm) {
                    t.mask_region[l * hm * wm + my * wm + mx] = 1.0;
                }
            }
        }
        if b.is_empty() || !is_present(area, o.occluded_fraction, sx * sy) {
            continue;
        }
        let s = config.head_stride as f32;
        let cx = (b.x + 0.5 * b.w) * sx / s;
        let cy = (b.y + 0.5 * b.h) * sy / s;
        let bw = (b.w * sx / s).max(0.25);
        let bh = (b.h * sy / s).max(0.25);
        let (ix, iy) = (
            (cx.floor() as usize).min(wh - 1),
            (cy.floor() as usize).min(hh - 1),
        );
        let sig_x = (bw / 6.0).max(0.5);
        let sig_y = (bh / 6.0).max(0.5);
        for y in 0..hh {
            for x in 0..wh {
                let dx = x as f32 - ix as f32;
                let dy = y as f32 - iy as f32;
                let g =
                    (-(dx * dx) / (2.0 * sig_x * sig_x) - (dy * dy) / (2.0 * sig_y * sig_y)).exp();
                let i = l * cell + y * wh + x;
                t.heat[i] = t.heat[i].max(g);
                // Box targets on the 3×3 cells around the peak, weighted by the heatmap, so a
                // peak found one cell off still reads a box pointing at the right centre.
                if dx.abs() <= 1.0 && dy.abs() <= 1.0 {
                    let vals = [cx - x as f32, cy - y as f32, bw.ln(), bh.ln()];
                    for (c, v) in vals.into_iter().enumerate() {
                        let j = (BOX_CHANNELS * l + c) * cell + y * wh + x;
                        t.boxes[j] = v;
                        t.box_weight[j] = g;
                    }
                }
            }
        }
        let i = l * cell + iy * wh + ix;
        t.heat[i] = 1.0;
        t.peak[i] = 1.0;
    }
    for v in &mut t.mask {
        *v = v.min(1.0);
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::Synthetic;

    /// The per-pixel form [`Augment::apply`] replaced, kept as its reference: the same draws
    /// in the same order, pixel by pixel through the image accessors.
    fn apply_reference(aug: &Augment, sample: &TrainSample, seed: u64, index: u64) -> TrainSample {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let (w, h) = (sample.frame.width(), sample.frame.height());
        let flip = rng.random::<f32>() < aug.flip;
        let max_dx = (aug.shift * w as f32).round() as i64;
        let max_dy = (aug.shift * h as f32).round() as i64;
        let dx = if max_dx > 0 {
            rng.random_range(-max_dx..=max_dx)
        } else {
            0
        };
        let dy = if max_dy > 0 {
            rng.random_range(-max_dy..=max_dy)
        } else {
            0
        };
        // The output is the source flipped, then shifted by (dx, dy): output pixel (x, y) shows
        // source pixel (unflip(x - dx), y - dy); outside the source, edges are replicated.
        let unflip = |x: i64| if flip { w as i64 - 1 - x } else { x };
        let src = |x: u32, y: u32| -> (u32, u32) {
            let sx = unflip(x as i64 - dx);
            let sy = y as i64 - dy;
            (
                sx.clamp(0, w as i64 - 1) as u32,
                sy.clamp(0, h as i64 - 1) as u32,
            )
        };
        let inside = |x: u32, y: u32| -> bool {
            let sx = unflip(x as i64 - dx);
            let sy = y as i64 - dy;
            sx >= 0 && sy >= 0 && sx < w as i64 && sy < h as i64
        };
        let gains: [f32; 3] =
            std::array::from_fn(|_| 1.0 + aug.gain * (2.0 * rng.random::<f32>() - 1.0));
        let bias = aug.bias * (2.0 * rng.random::<f32>() - 1.0);
        let noise = aug.noise;
        let rgb_in = sample.frame.rgb();
        let mut rgb = RgbImage::new(w, h);
        let mut depth = DepthImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let (sx, sy) = src(x, y);
                let p = rgb_in.get_pixel(sx, sy).0;
                let mut q = [0u8; 3];
                for c in 0..3 {
                    let n = if noise > 0.0 {
                        noise * (rng.random::<f32>() + rng.random::<f32>() - 1.0) * 1.7
                    } else {
                        0.0
                    };
                    q[c] = (p[c] as f32 * gains[c] + bias + n)
                        .round()
                        .clamp(0.0, 255.0) as u8;
                }
                rgb.put_pixel(x, y, dreamitate_core::Rgb(q));
                depth.set(x, y, sample.frame.depth().get(sx, sy));
            }
        }
        // Occluding bars: long thin rectangles of one colour, nearer than the scene.
        let n_bars = if aug.occluders > 0 {
            rng.random_range(0..=aug.occluders)
        } else {
            0
        };
        let mut hidden = Mask::new(w, h);
        for _ in 0..n_bars {
            let (bw, bh) = if rng.random::<bool>() {
                (
                    rng.random_range(0.05..0.15) * w as f32,
                    rng.random_range(0.2..0.7) * h as f32,
                )
            } else {
                (
                    rng.random_range(0.2..0.7) * w as f32,
                    rng.random_range(0.05..0.15) * h as f32,
                )
            };
            let x0 = rng.random_range(-0.5 * bw..w as f32 - 0.5 * bw);
            let y0 = rng.random_range(-0.5 * bh..h as f32 - 0.5 * bh);
            let colour: [u8; 3] = std::array::from_fn(|_| rng.random_range(20..235));
            for y in (y0.max(0.0) as u32)..((y0 + bh).min(h as f32) as u32) {
                for x in (x0.max(0.0) as u32)..((x0 + bw).min(w as f32) as u32) {
                    rgb.put_pixel(x, y, dreamitate_core::Rgb(colour));
                    let d = depth.get(x, y);
                    depth.set(x, y, if d > 0.1 { d - 0.1 } else { d });
                    hidden.set(x, y, true);
                }
            }
        }
        // Black-out patches after everything else, so that a configuration without them draws
        // the same random numbers as before they existed (old runs resume exactly).
        let n_black = if aug.black_outs > 0 && aug.black_out_size > 0.0 {
            rng.random_range(0..=aug.black_outs)
        } else {
            0
        };
        let side = ((aug.black_out_size * w as f32).round() as u32).clamp(1, w.min(h).max(1));
        black_out_rects(&mut rgb, n_black as usize, side, |r| rng.random_range(r));
        let frame = Frame::new(rgb, depth).expect("sizes agree by construction");
        let objects = sample
            .objects
            .iter()
            .map(|o| {
                let m = &o.visible_mask;
                let visible_mask = Mask::from_fn(w, h, |x, y| {
                    inside(x, y) && !hidden.get(x, y) && {
                        let (sx, sy) = src(x, y);
                        m.get(sx, sy)
                    }
                });
                let before = m.area().max(1) as f32;
                let kept = visible_mask.area() as f32 / before;
                let b = o.amodal_bbox;
                let x0 = if flip { w as f32 - b.x1() } else { b.x } + dx as f32;
                let amodal_bbox = BBox::new(x0, b.y + dy as f32, b.w, b.h);
                SampleObject {
                    label: o.label,
                    amodal_bbox,
                    visible_mask,
                    occluded_fraction: 1.0 - (1.0 - o.occluded_fraction) * kept.min(1.0),
                }
            })
            .collect();
        TrainSample { frame, objects }
    }

    /// The row-wise augmentation is, to the bit, the per-pixel form it replaced (pixels,
    /// depth, masks, boxes and occlusion), for the defaults, forced flips and shifts, bars
    /// and black-outs at their most, no noise, and masks of objects cut by the image border.
    #[test]
    fn augmentation_equals_the_per_pixel_reference() {
        let src = Synthetic::new(3, 48, 32, 4).unwrap();
        let variants = [
            Augment::default(),
            Augment {
                flip: 1.0,
                shift: 0.3,
                occluders: 6,
                black_outs: 8,
                black_out_size: 0.3,
                ..Augment::default()
            },
            Augment {
                noise: 0.0,
                bias: 200.0,
                gain: 0.9,
                ..Augment::default()
            },
            Augment::none(),
        ];
        let mut samples = 0;
        for (v, aug) in variants.iter().enumerate() {
            for i in 0..25 {
                let s = src.sample(i).unwrap();
                let got = aug.apply(&s, 3 + v as u64, i);
                let want = apply_reference(aug, &s, 3 + v as u64, i);
                assert_eq!(got.frame, want.frame, "frame, variant {v}, sample {i}");
                assert_eq!(got.objects.len(), want.objects.len());
                for (g, w) in got.objects.iter().zip(&want.objects) {
                    assert_eq!(g.visible_mask, w.visible_mask, "variant {v}, sample {i}");
                    assert_eq!(g.amodal_bbox, w.amodal_bbox);
                    assert_eq!(g.occluded_fraction.to_bits(), w.occluded_fraction.to_bits());
                }
                samples += usize::from(!got.objects.is_empty());
            }
        }
        assert!(samples > 50, "only {samples} samples had objects");
    }

    /// The rounding shortcut is `round().clamp(0, 255) as u8` on every float from −300 to
    /// 300 in steps of 1/1024 (every half included) and on the extremes.
    #[test]
    fn round_to_u8_rounds_as_the_library_does() {
        let plain = |x: f32| x.round().clamp(0.0, 255.0) as u8;
        let mut x = -300.0f32;
        while x <= 300.0 {
            for v in [x, x.next_up(), x.next_down()] {
                assert_eq!(round_to_u8(v), plain(v), "{v}");
            }
            x += 1.0 / 1024.0;
        }
        for v in [
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            0.49999997,
            254.5,
            1e30,
        ] {
            assert_eq!(round_to_u8(v), plain(v), "{v}");
        }
    }

    #[test]
    fn augmentation_moves_masks_and_boxes_together_and_is_seeded() {
        let src = Synthetic::new(3, 48, 32, 4).unwrap();
        let aug = Augment {
            flip: 1.0,
            ..Augment::default()
        };
        for i in 0..20 {
            let s = src.sample(i).unwrap();
            let a = aug.apply(&s, 7, i);
            assert_eq!(a, aug.apply(&s, 7, i), "same seed, same sample");
            for (o, t) in s.objects.iter().zip(&a.objects) {
                if let Some(vb) = t.visible_mask.bbox() {
                    // Pixels cut by the box's fractional edges count whole: one pixel of slack.
                    let b = t.amodal_bbox;
                    let grown = BBox::new(b.x - 1.0, b.y - 1.0, b.w + 2.0, b.h + 2.0);
                    let inside = grown.intersection(&vb).area();
                    assert!(
                        (inside - vb.area()).abs() < 1e-3,
                        "mask {vb:?} left its box {b:?} (sample {i})"
                    );
                }
                assert!((o.amodal_bbox.w - t.amodal_bbox.w).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn targets_peak_at_the_box_centre() {
        let config = ModelConfig::new(vec!["a".into(), "b".into()], 32, 24);
        let frame = Frame::new(RgbImage::new(32, 24), DepthImage::new(32, 24)).unwrap();
        let b = BBox::new(8.0, 4.0, 12.0, 8.0);
        let mask = Mask::from_fn(32, 24, |x, y| (8..20).contains(&x) && (4..12).contains(&y));
        let sample = TrainSample {
            frame,
            objects: vec![SampleObject {
                label: 1,
                amodal_bbox: b,
                visible_mask: mask,
                occluded_fraction: 0.0,
            }],
        };
        let t = encode_targets(&config, &sample);
        let [hh, wh] = config.head_size();
        // Centre (14, 8) px is cell (3, 2) at stride 4, in label 1's channel only.
        assert_eq!(t.peak.iter().sum::<f32>(), 1.0);
        assert_eq!(t.peak[hh * wh + 2 * wh + 3], 1.0);
        let at = |c: usize| t.boxes[(4 + c) * hh * wh + 2 * wh + 3];
        assert!((at(0) - 0.5).abs() < 1e-6 && (at(1) - 0.0).abs() < 1e-6);
        assert!((at(2) - 3.0f32.ln()).abs() < 1e-6 && (at(3) - 2.0f32.ln()).abs() < 1e-6);
        let [hm, wm] = config.mask_size();
        let covered: f32 = t.mask[hm * wm..].iter().sum();
        assert!((covered - 96.0 / 4.0).abs() < 1e-3, "{covered}");
        assert!(t.mask[..hm * wm].iter().all(|v| *v == 0.0));
        // The per-object mask region: the box 8..20 × 4..12 grown by 4 px, in stride-2 cells
        // 2..12 × 0..8, label 1 only.
        assert_eq!(t.mask_objects, vec![0.0, 1.0]);
        let region: f32 = t.mask_region[hm * wm..].iter().sum();
        assert_eq!(region, 10.0 * 8.0);
        assert_eq!(t.mask_region[hm * wm + 7 * wm + 11], 1.0);
        assert_eq!(t.mask_region[hm * wm + 7 * wm + 12], 0.0);
        assert!(t.mask_region[..hm * wm].iter().all(|v| *v == 0.0));
        // At full resolution the target is the mask itself.
        let full = encode_targets(&config.with_mask_stride(1), &sample);
        assert_eq!(full.mask.iter().sum::<f32>(), 96.0);
        assert!(full.mask.iter().all(|v| *v == 0.0 || *v == 1.0));
    }

    #[test]
    fn black_outs_blacken_colour_and_keep_depth_and_masks() {
        let src = Synthetic::new(2, 48, 32, 4).unwrap();
        let plain = Augment {
            black_outs: 0,
            ..Augment::none()
        };
        let black = Augment {
            black_outs: 6,
            black_out_size: 0.3,
            ..Augment::none()
        };
        let mut blackened = 0;
        for i in 0..10 {
            let s = src.sample(i).unwrap();
            let (a, b) = (plain.apply(&s, 1, i), black.apply(&s, 1, i));
            assert_eq!(a.frame.depth(), b.frame.depth());
            assert_eq!(a.objects, b.objects);
            let zeros =
                |t: &TrainSample| t.frame.rgb().pixels().filter(|p| p.0 == [0, 0, 0]).count();
            blackened += zeros(&b).saturating_sub(zeros(&a));
        }
        assert!(
            blackened > 100,
            "{blackened} pixels blackened over 10 images"
        );
    }
}
