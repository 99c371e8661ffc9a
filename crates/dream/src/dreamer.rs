//! Data dreaming: synthetic labelled RGB-D images from an object bank and background images.
//!
//! Each image is a background with 1..K bank crops pasted in random depth order, each crop
//! randomly scaled, rotated, flipped, shifted and colour-jittered. Per pasted object the labels
//! are its **amodal** box (the whole transformed mask, before any occlusion, clipped to the
//! image: what the paper asks the detector to learn), the **visible** mask after later pastes
//! cover it, the visible box and the occluded fraction.
//!
//! Every random choice for image `index` comes from one ChaCha8 stream selected by
//! `(seed, index)`, so an image does not depend on which thread made it or in which order.

use crate::bank::{Crop, ObjectBank};
use crate::config::{DreamConfig, OcclusionPolicy};
use crate::error::DreamError;
use crate::segment::gaussian_kernel;
use dreamitate_core::{BBox, Frame, Mask};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

/// One labelled object of a dreamed image.
#[derive(Debug, Clone, PartialEq)]
pub struct DreamedObject {
    pub label: String,
    /// Index of `label` in [`Dreamer::labels`] (0-based; COCO category ids are this + 1).
    pub category: usize,
    /// Box of the whole pasted mask, ignoring occlusion, clipped to the image.
    pub amodal_bbox: BBox,
    /// Box of the visible mask.
    pub visible_bbox: BBox,
    /// The pixels of this object not covered by later pastes.
    pub visible_mask: Mask,
    /// `1 − visible area / amodal area` (amodal area counted inside the image).
    pub occluded_fraction: f32,
}

/// One dreamed image and its labels (objects back to front, in paste order).
#[derive(Debug, Clone, PartialEq)]
pub struct DreamedSample {
    pub index: u64,
    pub frame: Frame,
    pub objects: Vec<DreamedObject>,
}

/// Size of the table of standard normal values that image noise is drawn from.
const NOISE_TABLE: usize = 1 << 16;
/// Owner id of distractor pixels in the per-pixel owner map.
const DISTRACTOR: u16 = u16::MAX;

/// Makes dreamed samples; cheap to share between threads (`&self` everywhere).
#[derive(Debug, Clone)]
pub struct Dreamer {
    bank: ObjectBank,
    backgrounds: Vec<Frame>,
    config: DreamConfig,
    seed: u64,
    /// Per label (category order) the indices of its crops in the bank.
    label_crops: Vec<Vec<usize>>,
    distractor_crops: Vec<usize>,
    /// The distractor crops named in `DreamConfig::holders` (every distractor if it is empty).
    holder_crops: Vec<usize>,
    /// Per category, whether a holder may hold it (`DreamConfig::held_labels`).
    held_categories: Vec<bool>,
    /// Per bank crop: mean of its object pixels over all channels (the contrast pivot).
    crop_mean: Vec<f32>,
    /// Standard normal values; each noisy row reads a run of them from a random offset, which
    /// is ~10× cheaper than drawing 3 normals per pixel and visually the same.
    noise: Vec<f32>,
    width: u32,
    height: u32,
}

/// A transformed crop, rasterised over its box in the image.
struct Placed {
    /// Owner id in the owner map: 1-based paste number, or [`DISTRACTOR`].
    owner: u16,
    category: Option<usize>,
    x0: u32,
    y0: u32,
    w: u32,
    h: u32,
    /// Object pixel (alpha ≥ ½ after resampling).
    mask: Vec<bool>,
    /// Blend weight: 0/1 from `mask`, or a blurred version of it.
    alpha: Vec<f32>,
    colour: Vec<[f32; 3]>,
    depth: Vec<f32>,
    area: usize,
    mask_box: Option<(u32, u32, u32, u32)>,
}

/// An image being composed: colour, depth, which paste owns each pixel, and the pastes.
struct Canvas {
    rgb: image::RgbImage,
    depth: dreamitate_core::DepthImage,
    /// Per pixel: 0 = background, `k` = `placed[k − 1]`, [`DISTRACTOR`].
    owner: Vec<u16>,
    placed: Vec<Placed>,
    /// Visible pixel count per paste, kept current as later pastes cover it.
    visible: Vec<usize>,
}

/// Refuses a configuration field that names a label the bank does not have (a typo would
/// otherwise silently match nothing).
fn known_labels<'a>(
    bank: &ObjectBank,
    field: &str,
    mut names: impl Iterator<Item = &'a String>,
) -> Result<(), DreamError> {
    match names.find(|l| !bank.labels().contains(l)) {
        Some(l) => Err(DreamError::Config(format!(
            "{field} names '{l}', which is not a bank label ({})",
            bank.labels().join(", ")
        ))),
        None => Ok(()),
    }
}

/// A distractor chosen to hold a labelled object (`DreamConfig::held_probability`).
#[derive(Debug, Clone, Copy)]
struct Hold {
    /// The holder's crop in the bank, in place of the distractor drawn for this paste.
    crop: usize,
    /// Mask box `(x0, y0, x1, y1)` of the held object.
    object: (u32, u32, u32, u32),
}

/// How far, as a fraction of the held object's width, the middle of a holder's lowest rows may
/// lie from the object's centre: near the centre, as fingers closing on it, but not always on it.
const HOLD_SPREAD: f32 = 0.25;

/// Random parameters of one paste.
struct Pose2 {
    /// Size in the image relative to the crop's pixels.
    scale: f32,
    /// The drawn scale factor alone, without the resolution change between the crop's source
    /// image and the background: only this one means "nearer or farther" for depth.
    distance_scale: f32,
    cos: f32,
    sin: f32,
    flip: bool,
    cx: f32,
    cy: f32,
    half: [f32; 2],
}

fn uniform(rng: &mut ChaCha8Rng, r: [f32; 2]) -> f32 {
    if r[1] > r[0] {
        rng.random_range(r[0]..=r[1])
    } else {
        r[0]
    }
}

/// Separable blur of a `w × h` grid, zero outside.
fn blur_grid(data: &[f32], w: usize, h: usize, kernel: &[f32]) -> Vec<f32> {
    let r = kernel.len() / 2;
    let mut tmp = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for (k, kv) in kernel.iter().enumerate() {
                let xx = x as isize + k as isize - r as isize;
                if xx >= 0 && (xx as usize) < w {
                    s += kv * data[y * w + xx as usize];
                }
            }
            tmp[y * w + x] = s;
        }
    }
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for (k, kv) in kernel.iter().enumerate() {
                let yy = y as isize + k as isize - r as isize;
                if yy >= 0 && (yy as usize) < h {
                    s += kv * tmp[yy as usize * w + x];
                }
            }
            out[y * w + x] = s;
        }
    }
    out
}

/// Positions drawn for a labelled object under `objects_on_scene` before the last one is kept
/// wherever it falls.
const SCENE_TRIES: usize = 20;

/// Whether the background has depth under the centre of `pose` (the scene, not the sky).
fn has_depth(bg: &Frame, pose: &Pose2) -> bool {
    let x = (pose.cx.max(0.0) as u32).min(bg.width() - 1);
    let y = (pose.cy.max(0.0) as u32).min(bg.height() - 1);
    bg.depth().get(x, y) > 0.0
}

impl Dreamer {
    /// Checks the bank (non-empty, every label has a crop), the backgrounds (at least one, all
    /// the same size: a dataset has one image size, so differently sized backgrounds are an
    /// error rather than silently resized) and the configuration.
    pub fn new(
        bank: ObjectBank,
        backgrounds: Vec<Frame>,
        config: DreamConfig,
        seed: u64,
    ) -> Result<Self, DreamError> {
        config.validate()?;
        bank.check_complete()?;
        let first = backgrounds
            .first()
            .ok_or_else(|| DreamError::Invalid("no background images given".into()))?;
        let (width, height) = (first.width(), first.height());
        if width == 0 || height == 0 {
            return Err(DreamError::Invalid("background images are empty".into()));
        }
        if let Some((i, b)) = backgrounds
            .iter()
            .enumerate()
            .find(|(_, b)| (b.width(), b.height()) != (width, height))
        {
            return Err(DreamError::SizeMismatch(format!(
                "background {i} is {}x{} but background 0 is {width}x{height}; all backgrounds \
                 must have one size (resize them first)",
                b.width(),
                b.height()
            )));
        }
        known_labels(&bank, "per_label_max", config.per_label_max.keys())?;
        known_labels(&bank, "held_labels", config.held_labels.iter())?;
        let held_categories: Vec<bool> = bank
            .labels()
            .iter()
            .map(|l| config.held_labels.is_empty() || config.held_labels.contains(l))
            .collect();
        let label_crops: Vec<Vec<usize>> = bank
            .labels()
            .iter()
            .map(|l| {
                bank.crops()
                    .iter()
                    .enumerate()
                    .filter(|(_, c)| !c.distractor && &c.label == l)
                    .map(|(i, _)| i)
                    .collect()
            })
            .collect();
        if bank.labels().iter().all(|l| config.max_for(l) == 0) {
            return Err(DreamError::Config(
                "every label has a per-image maximum of 0".into(),
            ));
        }
        let distractor_crops: Vec<usize> = bank
            .crops()
            .iter()
            .enumerate()
            .filter(|(_, c)| c.distractor)
            .map(|(i, _)| i)
            .collect();
        let holder_crops: Vec<usize> = distractor_crops
            .iter()
            .copied()
            .filter(|&i| {
                config.holders.is_empty() || config.holders.contains(&bank.crops()[i].label)
            })
            .collect();
        let crop_mean = bank.crops().iter().map(mean_of).collect();
        let mut noise_rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6e6f_6973_6500_0000);
        let noise = (0..NOISE_TABLE)
            .map(|_| {
                rand_distr::Distribution::<f32>::sample(&rand_distr::StandardNormal, &mut noise_rng)
            })
            .collect();
        Ok(Self {
            bank,
            backgrounds,
            config,
            seed,
            label_crops,
            distractor_crops,
            holder_crops,
            held_categories,
            crop_mean,
            noise,
            width,
            height,
        })
    }

    /// Category order: the bank's label order.
    pub fn labels(&self) -> &[String] {
        self.bank.labels()
    }

    /// How many of the bank's distractors may hold an object (`DreamConfig::holders`): with
    /// none, no held object is dreamed whatever `held_probability` says.
    pub fn holder_count(&self) -> usize {
        self.holder_crops.len()
    }

    pub fn config(&self) -> &DreamConfig {
        &self.config
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Size of every dreamed image (the backgrounds' size).
    pub fn image_size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Dreamed image number `index`; the same `(seed, index)` always gives the same sample.
    pub fn sample(&self, index: u64) -> DreamedSample {
        self.dream(index).0
    }

    /// An endless stream of samples `start, start + 1, …`, for training on the fly.
    pub fn samples(&self, start: u64) -> impl Iterator<Item = DreamedSample> + '_ {
        (start..).map(|i| self.sample(i))
    }

    /// The sample and how many pasted objects lost their label to occlusion.
    pub(crate) fn dream(&self, index: u64) -> (DreamedSample, usize) {
        let cfg = &self.config;
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(index);
        let (w, h) = (self.width, self.height);
        let bg = &self.backgrounds[rng.random_range(0..self.backgrounds.len())];
        let rgb = bg.rgb().clone();
        let depth = bg.depth().clone();
        let owner = vec![0u16; (w * h) as usize];

        // What to paste: labelled objects (each label at most its per-image maximum) and
        // distractors, then a random depth order.
        let mut pool: Vec<usize> = Vec::new();
        for (l, name) in self.labels().iter().enumerate() {
            pool.extend(std::iter::repeat_n(l, cfg.max_for(name)));
        }
        let wanted = rng
            .random_range(cfg.min_objects..=cfg.max_objects)
            .min(pool.len());
        for i in 0..wanted {
            let j = rng.random_range(i..pool.len());
            pool.swap(i, j);
        }
        let mut items: Vec<(Option<usize>, usize)> = pool[..wanted]
            .iter()
            .map(|&l| {
                let crops = &self.label_crops[l];
                (Some(l), crops[rng.random_range(0..crops.len())])
            })
            .collect();
        if !self.distractor_crops.is_empty() {
            let n = rng.random_range(cfg.distractors[0]..=cfg.distractors[1]);
            for _ in 0..n {
                let c = self.distractor_crops[rng.random_range(0..self.distractor_crops.len())];
                items.push((None, c));
            }
        }
        for i in (1..items.len()).rev() {
            let j = rng.random_range(0..=i);
            items.swap(i, j);
        }

        let mut canvas = Canvas {
            rgb,
            depth,
            owner,
            placed: Vec::with_capacity(items.len()),
            visible: Vec::with_capacity(items.len()),
        };
        for &(category, item_crop) in &items {
            // Drawn only when asked for, so configurations without it dream the same images
            // as before the option existed.
            let hold = if category.is_none() && cfg.held_probability > 0.0 {
                self.holding(&mut rng, &canvas)
            } else {
                None
            };
            let crop_idx = hold.map_or(item_crop, |h| h.crop);
            let crop = &self.bank.crops()[crop_idx];
            // Owner ids index `placed` (1-based), so a skipped paste leaves no gap.
            let owner_id = if category.is_some() {
                canvas.placed.len() as u16 + 1
            } else {
                DISTRACTOR
            };
            let blur = rng.random_bool(cfg.edge_blur_probability as f64);
            let tries = match cfg.occlusion_policy {
                OcclusionPolicy::Replace => cfg.placement_tries,
                OcclusionPolicy::Drop => 1,
            };
            // Drawn only when asked for, so configurations without it dream the same images
            // as before the option existed.
            let anchor = if category.is_none() && hold.is_none() && cfg.distractor_near_object > 0.0
            {
                self.anchor_object(&mut rng, &canvas)
            } else {
                None
            };
            let on_scene = category.is_some() && cfg.objects_on_scene;
            let mut chosen = None;
            for t in 0..tries {
                let mut pose = self.random_pose(&mut rng, crop);
                let mut redraws = if on_scene { SCENE_TRIES - 1 } else { 0 };
                while redraws > 0 && !has_depth(bg, &pose) {
                    pose = self.random_pose(&mut rng, crop);
                    redraws -= 1;
                }
                if let Some(a) = anchor {
                    self.move_over(&mut rng, &mut pose, a);
                }
                let placed = match hold {
                    Some(h) => self.hold_over(&mut rng, crop, &mut pose, h.object, blur),
                    None => self.rasterise(crop, &pose, owner_id, category, blur),
                };
                let Some(p) = placed else {
                    continue;
                };
                let last = t + 1 == tries;
                if last || self.hides_nothing(&p, &canvas) {
                    chosen = Some((p, pose));
                    break;
                }
            }
            let Some((mut p, pose)) = chosen else {
                continue;
            };
            self.jitter(&mut rng, &mut p, self.crop_mean[crop_idx]);
            self.paste(&mut canvas, p, pose.distance_scale);
        }
        self.photometric(&mut rng, &mut canvas.rgb);
        let (objects, dropped) = self.finish_labels(&canvas);
        let Canvas { rgb, depth, .. } = canvas;
        let frame = Frame::new(rgb, depth).expect("RGB and depth are copies of one frame");
        (
            DreamedSample {
                index,
                frame,
                objects,
            },
            dropped,
        )
    }

    /// Pastes `p` on top of everything on the canvas; `scale` is its distance scale.
    fn paste(&self, canvas: &mut Canvas, mut p: Placed, scale: f32) {
        // Depth of a crop scaled by s is as if it stood 1/s times as far away; then pull it
        // forward until it is in front of everything it covers, so that depth agrees with the
        // paste order.
        let inv_s = 1.0 / scale;
        let mut push = f32::NEG_INFINITY;
        for ly in 0..p.h {
            for lx in 0..p.w {
                let li = (ly * p.w + lx) as usize;
                if !p.mask[li] || p.depth[li] <= 0.0 {
                    continue;
                }
                p.depth[li] *= inv_s;
                let under = canvas.depth.get(p.x0 + lx, p.y0 + ly);
                if under > 0.0 {
                    push = push.max(p.depth[li] - under + self.config.depth_margin);
                }
            }
        }
        self.composite(&p, push.max(0.0), canvas);
        canvas.visible.push(p.area);
        canvas.placed.push(p);
    }

    /// Labels of the finished canvas, and how many objects lost theirs to occlusion.
    fn finish_labels(&self, canvas: &Canvas) -> (Vec<DreamedObject>, usize) {
        let (w, h) = (self.width, self.height);
        let mut objects = Vec::new();
        let mut dropped = 0;
        for (p, &vis) in canvas.placed.iter().zip(&canvas.visible) {
            let Some(category) = p.category else { continue };
            let Some((mx0, my0, mx1, my1)) = p.mask_box else {
                continue;
            };
            let occluded = 1.0 - vis as f32 / p.area as f32;
            if vis == 0 || occluded > self.config.max_occlusion {
                dropped += 1;
                continue;
            }
            let mut vmask = Mask::new(w, h);
            // The visible box is tracked here: `Mask::bbox` would scan the whole image.
            let (mut vx0, mut vy0, mut vx1, mut vy1) = (u32::MAX, u32::MAX, 0, 0);
            for y in my0..=my1 {
                for x in mx0..=mx1 {
                    if canvas.owner[(y * w + x) as usize] == p.owner {
                        vmask.set(x, y, true);
                        (vx0, vy0, vx1, vy1) = (vx0.min(x), vy0.min(y), vx1.max(x), vy1.max(y));
                    }
                }
            }
            let visible_bbox =
                BBox::from_corners(vx0 as f32, vy0 as f32, (vx1 + 1) as f32, (vy1 + 1) as f32);
            objects.push(DreamedObject {
                label: self.labels()[category].clone(),
                category,
                amodal_bbox: BBox::from_corners(
                    mx0 as f32,
                    my0 as f32,
                    (mx1 + 1) as f32,
                    (my1 + 1) as f32,
                ),
                visible_bbox,
                visible_mask: vmask,
                occluded_fraction: occluded,
            });
        }
        (objects, dropped)
    }

    /// With probability `distractor_near_object`, the mask box `(x0, y0, x1, y1)` of a
    /// labelled object already on the canvas, for a distractor to be placed over.
    fn anchor_object(&self, rng: &mut ChaCha8Rng, canvas: &Canvas) -> Option<(u32, u32, u32, u32)> {
        if !rng.random_bool(self.config.distractor_near_object as f64) {
            return None;
        }
        let boxes: Vec<_> = canvas
            .placed
            .iter()
            .filter(|p| p.category.is_some())
            .filter_map(|p| p.mask_box)
            .collect();
        (!boxes.is_empty()).then(|| boxes[rng.random_range(0..boxes.len())])
    }

    /// Moves `pose` so that its centre lies within the anchor box grown by the paste's half
    /// size (so it overlaps the object by anything from a sliver to all of it), kept inside the
    /// placement range `random_pose` allows.
    fn move_over(&self, rng: &mut ChaCha8Rng, pose: &mut Pose2, anchor: (u32, u32, u32, u32)) {
        let (x0, y0, x1, y1) = anchor;
        let keep = 1.0 - 2.0 * self.config.max_truncation;
        let place = |lo: u32, hi: u32, half: f32, size: u32, rng: &mut ChaCha8Rng| {
            let (a, b) = (lo as f32 - half, hi as f32 + 1.0 + half);
            let v = rng.random_range(a..=b);
            let (min, max) = (half * keep, size as f32 - half * keep);
            if max > min { v.clamp(min, max) } else { min }
        };
        pose.cx = place(x0, x1, pose.half[0], self.width, rng);
        pose.cy = place(y0, y1, pose.half[1], self.height, rng);
    }

    /// With probability `held_probability`, a holder crop and the mask box of a labelled
    /// object already on the canvas for it to hold.
    fn holding(&self, rng: &mut ChaCha8Rng, canvas: &Canvas) -> Option<Hold> {
        if self.holder_crops.is_empty() || !rng.random_bool(self.config.held_probability as f64) {
            return None;
        }
        let boxes: Vec<_> = canvas
            .placed
            .iter()
            .filter(|p| p.category.is_some_and(|c| self.held_categories[c]))
            .filter_map(|p| p.mask_box)
            .collect();
        if boxes.is_empty() {
            return None;
        }
        let object = boxes[rng.random_range(0..boxes.len())];
        let crop = self.holder_crops[rng.random_range(0..self.holder_crops.len())];
        Some(Hold { crop, object })
    }

    /// Rasterises the holder `crop` (a distractor) under `pose` moved so that it holds the
    /// object whose mask box is `object`: the lowest row of its mask lies a drawn fraction
    /// `held_cover` of the object's height below the object's top row, and the middle of the
    /// mask's rows that overlap the object lies within a quarter of the object's width of its
    /// centre. The fingers or the hand are the lowest part of the crop, so they are what
    /// meets the object, wherever they sit in a wide arm crop. The move is by whole pixels, so
    /// the mask keeps the shape it was rasterised with.
    fn hold_over(
        &self,
        rng: &mut ChaCha8Rng,
        crop: &Crop,
        pose: &mut Pose2,
        object: (u32, u32, u32, u32),
        blur: bool,
    ) -> Option<Placed> {
        let (ox0, oy0, ox1, oy1) = object;
        let (ow, oh) = ((ox1 - ox0 + 1) as f32, (oy1 - oy0 + 1) as f32);
        let rows = (uniform(rng, self.config.held_cover) * oh).round().max(1.0) as u32;
        let want_x = (ox0 as f32 + 0.5 * ow) + ow * rng.random_range(-HOLD_SPREAD..=HOLD_SPREAD);
        // Rasterised first at the image centre, where a crop that fits is not clipped, so the
        // lowest mask row found is the crop's own.
        (pose.cx, pose.cy) = (0.5 * self.width as f32, 0.5 * self.height as f32);
        let first = self.rasterise(crop, pose, DISTRACTOR, None, blur)?;
        let (_, _, _, by1) = first.mask_box?;
        let (mut sum, mut n) = (0.0f64, 0usize);
        for ly in 0..first.h {
            let y = first.y0 + ly;
            if y + rows <= by1 {
                continue;
            }
            for lx in 0..first.w {
                if first.mask[(ly * first.w + lx) as usize] {
                    sum += f64::from(first.x0 + lx) + 0.5;
                    n += 1;
                }
            }
        }
        let mid_x = (sum / n.max(1) as f64) as f32;
        pose.cx += (want_x - mid_x).round();
        pose.cy += (oy0 + rows - 1) as f32 - by1 as f32;
        self.rasterise(crop, pose, DISTRACTOR, None, blur)
    }

    fn random_pose(&self, rng: &mut ChaCha8Rng, crop: &Crop) -> Pose2 {
        let cfg = &self.config;
        let mut distance_scale = uniform(rng, cfg.scale);
        // A crop cut from a 160×120 frame pasted on a 640×480 background keeps its apparent
        // size relative to the image.
        let resolution = if crop.image_size[0] > 0 {
            self.width as f32 / crop.image_size[0] as f32
        } else {
            1.0
        };
        let mut scale = distance_scale * resolution;
        let angle = uniform(rng, cfg.rotation_deg).to_radians();
        let flip = rng.random_bool(cfg.flip_probability as f64);
        let (sin, cos) = angle.sin_cos();
        let (cw, ch) = (crop.rgba.width() as f32, crop.rgba.height() as f32);
        let half_at = |s: f32| {
            [
                s * 0.5 * (cos.abs() * cw + sin.abs() * ch),
                s * 0.5 * (sin.abs() * cw + cos.abs() * ch),
            ]
        };
        let keep = 1.0 - 2.0 * cfg.max_truncation;
        let (w, h) = (self.width as f32, self.height as f32);
        let mut half = half_at(scale);
        // A paste too big to fit (within the allowed truncation) is shrunk until it fits.
        let fit = (w / (2.0 * half[0] * keep)).min(h / (2.0 * half[1] * keep));
        if fit < 1.0 {
            scale *= fit * 0.999;
            distance_scale *= fit * 0.999;
            half = half_at(scale);
        }
        let span = |size: f32, half: f32| {
            let lo = half * keep;
            let hi = size - half * keep;
            (lo, hi.max(lo))
        };
        let (xl, xh) = span(w, half[0]);
        let (yl, yh) = span(h, half[1]);
        let cx = if xh > xl {
            rng.random_range(xl..=xh)
        } else {
            xl
        };
        let cy = if yh > yl {
            rng.random_range(yl..=yh)
        } else {
            yl
        };
        Pose2 {
            scale,
            distance_scale,
            cos,
            sin,
            flip,
            cx,
            cy,
            half,
        }
    }

    /// Resamples `crop` under `pose` over its box in the image (bilinear colour weighted by
    /// alpha so the table around the crop does not bleed in; mask = alpha ≥ ½).
    fn rasterise(
        &self,
        crop: &Crop,
        pose: &Pose2,
        owner: u16,
        category: Option<usize>,
        blur: bool,
    ) -> Option<Placed> {
        let pad = if blur {
            (3.0 * self.config.edge_blur_sigma).ceil()
        } else {
            0.0
        };
        let x0 = (pose.cx - pose.half[0] - 1.0 - pad).floor().max(0.0) as u32;
        let y0 = (pose.cy - pose.half[1] - 1.0 - pad).floor().max(0.0) as u32;
        let x1 = ((pose.cx + pose.half[0] + 1.0 + pad).ceil() as u32).min(self.width);
        let y1 = ((pose.cy + pose.half[1] + 1.0 + pad).ceil() as u32).min(self.height);
        if x1 <= x0 || y1 <= y0 {
            return None;
        }
        let (w, h) = (x1 - x0, y1 - y0);
        let n = (w * h) as usize;
        let (cw, ch) = (crop.rgba.width() as i32, crop.rgba.height() as i32);
        let raw = crop.rgba.as_raw();
        let draw = crop.depth.as_raw();
        let inv = 1.0 / pose.scale;
        let fx = if pose.flip { -1.0 } else { 1.0 };
        let (qcx, qcy) = (cw as f32 * 0.5, ch as f32 * 0.5);
        let mut mask = vec![false; n];
        let mut colour = vec![[0.0f32; 3]; n];
        let mut depth = vec![0.0f32; n];
        let mut area = 0usize;
        let (mut bx0, mut by0, mut bx1, mut by1) = (u32::MAX, u32::MAX, 0, 0);
        for ly in 0..h {
            let py = (y0 + ly) as f32 + 0.5 - pose.cy;
            for lx in 0..w {
                let px = (x0 + lx) as f32 + 0.5 - pose.cx;
                // Inverse map: q = centre + F·R(−θ)·p / s.
                let rx = pose.cos * px + pose.sin * py;
                let ry = -pose.sin * px + pose.cos * py;
                let qx = qcx + fx * rx * inv - 0.5;
                let qy = qcy + ry * inv - 0.5;
                if qx <= -1.0 || qy <= -1.0 || qx >= cw as f32 || qy >= ch as f32 {
                    continue;
                }
                // q > −1 here, so truncating q + 1 floors q without a libm call (this loop is
                // most of the time spent dreaming).
                let (ix, iy) = ((qx + 1.0) as i32 - 1, (qy + 1.0) as i32 - 1);
                let (tx, ty) = (qx - ix as f32, qy - iy as f32);
                let mut acc = [0.0f32; 3];
                let mut asum = 0.0f32;
                let mut plain = [0.0f32; 3];
                let mut wsum = 0.0f32;
                let (mut dsum, mut dw) = (0.0f32, 0.0f32);
                for (dx, dy, wgt) in [
                    (0, 0, (1.0 - tx) * (1.0 - ty)),
                    (1, 0, tx * (1.0 - ty)),
                    (0, 1, (1.0 - tx) * ty),
                    (1, 1, tx * ty),
                ] {
                    let (sx, sy) = (ix + dx, iy + dy);
                    if sx < 0 || sy < 0 || sx >= cw || sy >= ch || wgt <= 0.0 {
                        continue;
                    }
                    let si = (sy * cw + sx) as usize;
                    let px4 = &raw[4 * si..4 * si + 4];
                    let a = px4[3] as f32 * (wgt / 255.0);
                    for c in 0..3 {
                        acc[c] += a * px4[c] as f32;
                        plain[c] += wgt * px4[c] as f32;
                    }
                    asum += a;
                    wsum += wgt;
                    if a > 0.0 && draw[si] > 0.0 {
                        dsum += a * draw[si];
                        dw += a;
                    }
                }
                let li = (ly * w + lx) as usize;
                if asum > 0.0 {
                    colour[li] = acc.map(|v| v / asum);
                } else if wsum > 0.0 {
                    // Off the object but inside the crop: the crop's own surroundings, which
                    // a blurred edge blends in as Cut-Paste-Learn does.
                    colour[li] = plain.map(|v| v / wsum);
                }
                if asum >= 0.5 {
                    mask[li] = true;
                    area += 1;
                    let (x, y) = (x0 + lx, y0 + ly);
                    bx0 = bx0.min(x);
                    by0 = by0.min(y);
                    bx1 = bx1.max(x);
                    by1 = by1.max(y);
                    if dw > 0.0 {
                        depth[li] = dsum / dw;
                    }
                }
            }
        }
        if area == 0 {
            return None;
        }
        let hard: Vec<f32> = mask.iter().map(|&m| f32::from(u8::from(m))).collect();
        let alpha = if blur {
            blur_grid(
                &hard,
                w as usize,
                h as usize,
                &gaussian_kernel(
                    (3.0 * self.config.edge_blur_sigma).ceil() as u32,
                    self.config.edge_blur_sigma,
                ),
            )
        } else {
            hard
        };
        Some(Placed {
            owner,
            category,
            x0,
            y0,
            w,
            h,
            mask,
            alpha,
            colour,
            depth,
            area,
            mask_box: Some((bx0, by0, bx1, by1)),
        })
    }

    /// Whether pasting `p` now leaves every earlier labelled object at most `max_occlusion`
    /// hidden.
    fn hides_nothing(&self, p: &Placed, canvas: &Canvas) -> bool {
        let (owner, placed, visible) = (&canvas.owner, &canvas.placed, &canvas.visible);
        if placed.is_empty() {
            return true;
        }
        let mut covered = vec![0usize; placed.len()];
        for ly in 0..p.h {
            for lx in 0..p.w {
                if p.mask[(ly * p.w + lx) as usize] {
                    let o = owner[((p.y0 + ly) * self.width + p.x0 + lx) as usize];
                    if o != 0 && o != DISTRACTOR {
                        covered[o as usize - 1] += 1;
                    }
                }
            }
        }
        placed
            .iter()
            .zip(visible)
            .zip(&covered)
            .all(|((q, &vis), &cov)| {
                q.category.is_none()
                    || cov == 0
                    || 1.0 - (vis - cov) as f32 / q.area as f32 <= self.config.max_occlusion
            })
    }

    fn jitter(&self, rng: &mut ChaCha8Rng, p: &mut Placed, mean: f32) {
        let cfg = &self.config;
        let intensity = uniform(rng, cfg.intensity);
        let contrast = uniform(rng, cfg.contrast);
        let gain = [
            uniform(rng, cfg.colour_gain),
            uniform(rng, cfg.colour_gain),
            uniform(rng, cfg.colour_gain),
        ];
        for (c, a) in p.colour.iter_mut().zip(&p.alpha) {
            if *a > 0.0 {
                for k in 0..3 {
                    c[k] =
                        (((c[k] - mean) * contrast + mean) * intensity * gain[k]).clamp(0.0, 255.0);
                }
            }
        }
    }

    fn composite(&self, p: &Placed, push: f32, canvas: &mut Canvas) {
        let w = self.width;
        let Canvas {
            rgb,
            depth,
            owner,
            placed,
            visible,
        } = canvas;
        for ly in 0..p.h {
            for lx in 0..p.w {
                let li = (ly * p.w + lx) as usize;
                let a = p.alpha[li];
                if a <= 0.0 {
                    continue;
                }
                let (x, y) = (p.x0 + lx, p.y0 + ly);
                let px = rgb.get_pixel_mut(x, y);
                for c in 0..3 {
                    // Non-negative, so adding ½ and truncating rounds.
                    px.0[c] = (a * p.colour[li][c] + (1.0 - a) * px.0[c] as f32 + 0.5) as u8;
                }
                if p.mask[li] {
                    let gi = (y * w + x) as usize;
                    let o = owner[gi];
                    if o != 0 && o != DISTRACTOR && placed[o as usize - 1].category.is_some() {
                        visible[o as usize - 1] -= 1;
                    }
                    owner[gi] = p.owner;
                    let d = p.depth[li];
                    depth.set(x, y, if d > 0.0 { (d - push).max(1e-3) } else { 0.0 });
                }
            }
        }
    }

    /// Whole-image brightness and noise, in one pass through a lookup table.
    fn photometric(&self, rng: &mut ChaCha8Rng, rgb: &mut image::RgbImage) {
        let cfg = &self.config;
        let b = uniform(rng, cfg.brightness);
        let noisy = rng.random_bool(cfg.noise_probability as f64);
        let lut: Vec<f32> = (0..256).map(|v| v as f32 * b).collect();
        let row = 3 * self.width as usize;
        if noisy {
            let std = uniform(rng, cfg.noise_std);
            for line in rgb.chunks_mut(row) {
                let off = rng.random_range(0..NOISE_TABLE);
                for (i, v) in line.iter_mut().enumerate() {
                    let n = self.noise[(off + i) % NOISE_TABLE];
                    *v = (lut[*v as usize] + std * n).round().clamp(0.0, 255.0) as u8;
                }
            }
        } else {
            let lut8: Vec<u8> = lut
                .iter()
                .map(|v| v.round().clamp(0.0, 255.0) as u8)
                .collect();
            for v in rgb.iter_mut() {
                *v = lut8[*v as usize];
            }
        }
    }
}

fn mean_of(c: &Crop) -> f32 {
    let (mut s, mut n) = (0.0f64, 0usize);
    for p in c.rgba.pixels().filter(|p| p.0[3] > 127) {
        s += p.0[..3].iter().map(|&v| v as f64).sum::<f64>();
        n += 3;
    }
    if n == 0 { 128.0 } else { (s / n as f64) as f32 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::demo_bank;

    /// No randomness in appearance, so only placement varies.
    fn plain() -> DreamConfig {
        DreamConfig {
            scale: [1.0, 1.0],
            rotation_deg: [0.0, 0.0],
            flip_probability: 0.0,
            intensity: [1.0, 1.0],
            contrast: [1.0, 1.0],
            colour_gain: [1.0, 1.0],
            brightness: [1.0, 1.0],
            ..DreamConfig::default()
        }
    }

    fn pose(cx: f32, cy: f32, crop: &Crop) -> Pose2 {
        Pose2 {
            scale: 1.0,
            distance_scale: 1.0,
            cos: 1.0,
            sin: 0.0,
            flip: false,
            cx,
            cy,
            half: [
                crop.rgba.width() as f32 * 0.5,
                crop.rgba.height() as f32 * 0.5,
            ],
        }
    }

    fn full_mask(d: &Dreamer, p: &Placed) -> Mask {
        let mut m = Mask::new(d.width, d.height);
        for ly in 0..p.h {
            for lx in 0..p.w {
                if p.mask[(ly * p.w + lx) as usize] {
                    m.set(p.x0 + lx, p.y0 + ly, true);
                }
            }
        }
        m
    }

    #[test]
    fn half_occluded_paste_keeps_its_amodal_box_and_masks_partition() {
        let (bank, bg) = demo_bank(160, 120).unwrap();
        let d = Dreamer::new(bank, vec![bg.clone()], plain(), 3).unwrap();
        let (a, b) = (&d.bank.crops()[0], &d.bank.crops()[2]);
        let alone = d
            .rasterise(a, &pose(60.0, 60.0, a), 1, Some(0), false)
            .unwrap();
        let alone_box = alone.mask_box.unwrap();
        let a_mask = full_mask(&d, &alone);
        // B's left edge at A's centre: about half of A hidden.
        let bx = 60.0 + b.rgba.width() as f32 * 0.5;
        let over = d
            .rasterise(b, &pose(bx, 60.0, b), 2, Some(2), false)
            .unwrap();
        let b_mask = full_mask(&d, &over);
        let mut canvas = Canvas {
            rgb: bg.rgb().clone(),
            depth: bg.depth().clone(),
            owner: vec![0; 160 * 120],
            placed: vec![],
            visible: vec![],
        };
        d.paste(&mut canvas, alone, 1.0);
        d.paste(&mut canvas, over, 1.0);
        let (objects, dropped) = d.finish_labels(&canvas);
        assert_eq!(dropped, 0);
        let (oa, ob) = (&objects[0], &objects[1]);
        let (x0, y0, x1, y1) = alone_box;
        assert_eq!(
            oa.amodal_bbox,
            BBox::from_corners(x0 as f32, y0 as f32, (x1 + 1) as f32, (y1 + 1) as f32)
        );
        assert_eq!(Some(oa.amodal_bbox), a_mask.bbox());
        assert!(
            (0.35..0.65).contains(&oa.occluded_fraction),
            "{}",
            oa.occluded_fraction
        );
        assert!(oa.visible_bbox.w < oa.amodal_bbox.w * 0.7);
        assert_eq!(ob.occluded_fraction, 0.0);
        assert_eq!(ob.visible_mask, b_mask);
        // Visible part of A and the occluder partition the union of both whole masks.
        assert_eq!(oa.visible_mask.intersection_area(&b_mask).unwrap(), 0);
        assert_eq!(
            oa.visible_mask.union(&b_mask).unwrap(),
            a_mask.union(&b_mask).unwrap()
        );
        assert_eq!(
            oa.visible_mask.area() as f32,
            (1.0 - oa.occluded_fraction) * a_mask.area() as f32
        );
        // Depth agrees with the paste order: B is in front of the table and of A.
        for (x, y) in b_mask.pixels() {
            assert!(canvas.depth.get(x, y) < bg.depth().get(x, y));
        }
    }

    #[test]
    fn samples_are_deterministic_and_labels_consistent() {
        let (bank, bg) = demo_bank(160, 120).unwrap();
        let d = Dreamer::new(bank.clone(), vec![bg.clone()], DreamConfig::default(), 11).unwrap();
        let later = d.sample(7);
        let _ = d.sample(3);
        assert_eq!(d.sample(7), later, "a sample depends only on (seed, index)");
        let other = Dreamer::new(bank, vec![bg.clone()], DreamConfig::default(), 12).unwrap();
        assert_ne!(other.sample(7).frame, later.frame);
        let mut seen_occlusion = false;
        for s in d.samples(0).take(40) {
            let mut labels: Vec<_> = s.objects.iter().map(|o| o.category).collect();
            labels.sort();
            labels.dedup();
            assert_eq!(labels.len(), s.objects.len(), "each label at most once");
            for o in &s.objects {
                assert_eq!(d.labels()[o.category], o.label);
                assert!(o.occluded_fraction <= 0.9 + 1e-6);
                seen_occlusion |= o.occluded_fraction > 0.05;
                let v = o.visible_bbox;
                let a = o.amodal_bbox;
                assert!(v.x >= a.x && v.y >= a.y && v.x1() <= a.x1() && v.y1() <= a.y1());
                assert_eq!(o.visible_mask.bbox(), Some(v));
                for (x, y) in o.visible_mask.pixels() {
                    let z = s.frame.depth().get(x, y);
                    assert!(z > 0.0 && z < bg.depth().get(x, y), "pasted depth in front");
                }
            }
        }
        assert!(
            seen_occlusion,
            "40 images of 3 objects should overlap somewhere"
        );
    }

    #[test]
    fn bad_inputs_are_refused() {
        let (bank, bg) = demo_bank(160, 120).unwrap();
        let (_, small) = demo_bank(80, 60).unwrap();
        let err = Dreamer::new(
            bank.clone(),
            vec![bg.clone(), small],
            DreamConfig::default(),
            0,
        )
        .unwrap_err();
        assert!(err.to_string().contains("80x60"), "{err}");
        assert!(matches!(
            Dreamer::new(
                ObjectBank::new(),
                vec![bg.clone()],
                DreamConfig::default(),
                0
            ),
            Err(DreamError::EmptyBank)
        ));
        assert!(Dreamer::new(bank.clone(), vec![], DreamConfig::default(), 0).is_err());
        let mut cfg = DreamConfig::default();
        cfg.per_label_max.insert("nope".into(), 2);
        let err = Dreamer::new(bank, vec![bg], cfg, 0).unwrap_err();
        assert!(err.to_string().contains("nope"), "{err}");
    }

    #[test]
    fn oversized_crops_are_shrunk_to_fit_and_blur_keeps_masks_binary() {
        let (bank, tiny) = demo_bank(40, 30).unwrap();
        let cfg = DreamConfig {
            scale: [8.0, 10.0],
            edge_blur_probability: 1.0,
            noise_probability: 1.0,
            ..DreamConfig::default()
        };
        let d = Dreamer::new(bank, vec![tiny], cfg, 5).unwrap();
        for s in d.samples(0).take(10) {
            assert!(!s.objects.is_empty());
            for o in &s.objects {
                let a = o.amodal_bbox;
                assert!(a.x >= 0.0 && a.y >= 0.0 && a.x1() <= 40.0 && a.y1() <= 30.0);
            }
        }
    }

    #[test]
    fn crops_keep_their_size_relative_to_the_image_on_larger_backgrounds() {
        let (bank, _) = demo_bank(160, 120).unwrap();
        let (_, big) = demo_bank(640, 480).unwrap();
        let widths: Vec<u32> = bank.crops().iter().map(|c| c.rgba.width()).collect();
        let d = Dreamer::new(bank, vec![big.clone()], plain(), 4).unwrap();
        for s in d.samples(0).take(5) {
            for o in &s.objects {
                let want = 4.0 * widths[o.category] as f32;
                assert!(
                    (o.amodal_bbox.w - want).abs() <= 3.0,
                    "{} vs {want}",
                    o.amodal_bbox.w
                );
                // Same distance, so the pasted depth keeps the crop's depth (or moves nearer).
                for (x, y) in o.visible_mask.pixels() {
                    assert!(s.frame.depth().get(x, y) < big.depth().get(x, y));
                }
            }
        }
    }

    #[test]
    fn occlusion_policies_drop_or_replace_hidden_objects() {
        let (bank, bg) = demo_bank(96, 72).unwrap();
        let strict = |policy| DreamConfig {
            max_occlusion: 0.0,
            occlusion_policy: policy,
            scale: [1.2, 1.6],
            // Exactly 3 objects per image.
            ..DreamConfig::paper()
        };
        let mut drops = Vec::new();
        for policy in [OcclusionPolicy::Drop, OcclusionPolicy::Replace] {
            let d = Dreamer::new(bank.clone(), vec![bg.clone()], strict(policy), 9).unwrap();
            let mut dropped = 0;
            for i in 0..60 {
                let (s, n) = d.dream(i);
                dropped += n;
                assert!(s.objects.iter().all(|o| o.occluded_fraction == 0.0));
                assert_eq!(s.objects.len() + n, 3, "every paste is labelled or dropped");
            }
            drops.push(dropped);
        }
        assert!(drops[0] > 0, "large overlapping pastes must hide something");
        assert!(
            drops[1] < drops[0],
            "re-placing hides less than dropping: {drops:?}"
        );
    }

    #[test]
    fn distractors_occlude_but_are_never_labelled() {
        let (mut bank, bg) = demo_bank(96, 72).unwrap();
        let (_, objects, masks) = crate::bench::demo_scene(96, 72);
        bank.add_distractor("cup", &objects, &masks[1].1, crate::CropSource::new("t"))
            .unwrap();
        let cfg = DreamConfig {
            min_objects: 1,
            max_objects: 1,
            distractors: [4, 4],
            max_occlusion: 1.0,
            occlusion_policy: OcclusionPolicy::Drop,
            ..DreamConfig::default()
        };
        let d = Dreamer::new(bank, vec![bg], cfg, 2).unwrap();
        assert_eq!(d.labels().len(), 3);
        let mut occluded = 0;
        for s in d.samples(0).take(40) {
            assert!(s.objects.len() <= 1);
            assert!(s.objects.iter().all(|o| o.label != "cup"));
            occluded += s
                .objects
                .iter()
                .filter(|o| o.occluded_fraction > 0.0)
                .count();
        }
        assert!(
            occluded > 0,
            "only distractors can hide the single labelled object"
        );
    }

    #[test]
    fn distractors_near_objects_hide_them_more_often() {
        let (mut bank, bg) = demo_bank(96, 72).unwrap();
        let (_, objects, masks) = crate::bench::demo_scene(96, 72);
        bank.add_distractor("cup", &objects, &masks[1].1, crate::CropSource::new("t"))
            .unwrap();
        let cfg = |near: f32| DreamConfig {
            min_objects: 1,
            max_objects: 1,
            distractors: [1, 1],
            distractor_near_object: near,
            max_occlusion: 1.0,
            occlusion_policy: OcclusionPolicy::Drop,
            ..DreamConfig::default()
        };
        let hidden = |near: f32| {
            let d = Dreamer::new(bank.clone(), vec![bg.clone()], cfg(near), 5).unwrap();
            d.samples(0)
                .take(60)
                .filter(|s| s.objects.iter().any(|o| o.occluded_fraction > 0.0))
                .count()
        };
        let (anywhere, near) = (hidden(0.0), hidden(1.0));
        // The distractor comes after the object in about half the images; those it covers
        // (6 vs 26 of 60 when written).
        assert!(
            near >= anywhere + 15,
            "near-object placement hid {near} of 60, anywhere {anywhere}"
        );
        assert!(
            DreamConfig {
                distractor_near_object: 1.5,
                ..DreamConfig::default()
            }
            .validate()
            .is_err()
        );
    }

    #[test]
    fn objects_on_scene_keeps_labelled_objects_off_the_depthless_sky() {
        let (bank, bg) = demo_bank(96, 72).unwrap();
        let (rgb, mut depth) = bg.into_parts();
        // The top half is sky: no depth.
        for y in 0..36 {
            for x in 0..96 {
                depth.set(x, y, 0.0);
            }
        }
        assert!(depth.get(10, 60) > 0.0, "the demo scene has depth below");
        let sky = Frame::new(rgb, depth).unwrap();
        let centres_in_sky = |on_scene: bool| {
            let cfg = DreamConfig {
                objects_on_scene: on_scene,
                ..plain()
            };
            let d = Dreamer::new(bank.clone(), vec![sky.clone()], cfg, 4).unwrap();
            d.samples(0)
                .take(30)
                .flat_map(|s| s.objects)
                .filter(|o| o.amodal_bbox.y + 0.5 * o.amodal_bbox.h < 36.0)
                .count()
        };
        assert!(centres_in_sky(false) > 5, "anywhere: some land in the sky");
        assert_eq!(centres_in_sky(true), 0);
    }

    /// The demo bank plus an L-shaped "hand" distractor: a 6 px wide, 40 px tall bar with an
    /// arm along its top to the right, so the middle of its lowest rows is far from its box's
    /// centre (as a gripper's fingers in a wide arm crop).
    fn bank_with_holder(width: u32, height: u32) -> ObjectBank {
        let (mut bank, _) = demo_bank(width, height).unwrap();
        let (_, objects, _) = crate::bench::demo_scene(width, height);
        let hand = Mask::from_fn(width, height, |x, y| {
            (20..26).contains(&x) && (10..50).contains(&y)
                || (20..60).contains(&x) && (10..16).contains(&y)
        });
        bank.add_distractor("hand", &objects, &hand, crate::CropSource::new("t"))
            .unwrap();
        bank
    }

    #[test]
    fn a_holder_covers_the_top_of_the_held_object_and_reaches_above_it() {
        let bank = bank_with_holder(160, 120);
        let (_, bg) = demo_bank(160, 120).unwrap();
        // The range (the default reaches deeper); the bounds below are its own.
        let cfg = DreamConfig {
            held_probability: 1.0,
            held_cover: [0.15, 0.5],
            max_occlusion: 1.0,
            ..plain()
        };
        let d = Dreamer::new(bank, vec![bg.clone()], cfg, 3).unwrap();
        let object = &d.bank.crops()[0];
        let hand = &d.bank.crops()[3];
        assert!(hand.distractor && hand.label == "hand");
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (mut lowest, mut highest) = (f32::MAX, f32::MIN);
        for _ in 0..40 {
            let alone = d
                .rasterise(object, &pose(80.0, 70.0, object), 1, Some(0), false)
                .unwrap();
            let (ox0, oy0, ox1, oy1) = alone.mask_box.unwrap();
            let (ow, oh) = ((ox1 - ox0 + 1) as f32, (oy1 - oy0 + 1) as f32);
            let whole = full_mask(&d, &alone);
            let mut hp = d.random_pose(&mut rng, hand);
            let holder = d
                .hold_over(&mut rng, hand, &mut hp, alone.mask_box.unwrap(), false)
                .unwrap();
            let (_, hy0, _, hy1) = holder.mask_box.unwrap();
            // Its lower edge lies 15-50 % of the object's height below the object's top ...
            let cover = (hy1 + 1 - oy0) as f32 / oh;
            assert!(
                (0.15 - 0.5 / oh..=0.5 + 0.5 / oh).contains(&cover),
                "covers {cover} of the height"
            );
            (lowest, highest) = (lowest.min(cover), highest.max(cover));
            // ... it reaches upwards past the object's top ...
            assert!(hy0 < oy0, "holder rows {hy0}..={hy1}, object's top {oy0}");
            // ... and the middle of its rows over the object is near the object's centre
            // (the bar, not the middle of the L's box).
            let hmask = full_mask(&d, &holder);
            let xs: Vec<f32> = hmask
                .pixels()
                .filter(|&(_, y)| y >= oy0)
                .map(|(x, _)| x as f32 + 0.5)
                .collect();
            let mid = xs.iter().sum::<f32>() / xs.len() as f32;
            let centre = ox0 as f32 + 0.5 * ow;
            assert!(
                (mid - centre).abs() <= HOLD_SPREAD * ow + 0.5,
                "fingers at {mid}, object centre {centre}"
            );
            // Labels: the amodal box is the whole paste; the visible mask lacks exactly the
            // covered top rows and keeps every row below the holder.
            let mut canvas = Canvas {
                rgb: bg.rgb().clone(),
                depth: bg.depth().clone(),
                owner: vec![0; 160 * 120],
                placed: vec![],
                visible: vec![],
            };
            d.paste(&mut canvas, alone, 1.0);
            d.paste(&mut canvas, holder, 1.0);
            let (objects, _) = d.finish_labels(&canvas);
            let held = &objects[0];
            assert_eq!(Some(held.amodal_bbox), whole.bbox());
            assert!(held.occluded_fraction > 0.0);
            assert_eq!(held.visible_mask.intersection_area(&hmask).unwrap(), 0);
            assert_eq!(
                held.visible_mask.union(&hmask).unwrap(),
                whole.union(&hmask).unwrap()
            );
            for (x, y) in whole.pixels().filter(|&(_, y)| y > hy1) {
                assert!(
                    held.visible_mask.get(x, y),
                    "({x}, {y}) below the holder hidden"
                );
            }
        }
        assert!(
            lowest < 0.25 && highest > 0.4,
            "the covered share is drawn: {lowest}..{highest}"
        );
    }

    #[test]
    fn held_objects_are_hidden_only_at_the_top() {
        let bank = bank_with_holder(160, 120);
        let (_, bg) = demo_bank(160, 120).unwrap();
        // One rectangular block per image (the ball is off), whose amodal mask is its box, and
        // one distractor: the holder.
        let cfg = |held: f32| DreamConfig {
            min_objects: 1,
            max_objects: 1,
            per_label_max: [("green_ball".to_string(), 0)].into(),
            distractors: [1, 1],
            distractor_near_object: 1.0,
            held_probability: held,
            held_cover: [0.15, 0.5],
            max_occlusion: 1.0,
            ..plain()
        };
        // Per image with a hidden object: whether every hidden pixel lies in its top half.
        let hidden_tops = |held: f32| {
            let d = Dreamer::new(bank.clone(), vec![bg.clone()], cfg(held), 8).unwrap();
            d.samples(0)
                .take(60)
                .flat_map(|s| s.objects)
                .filter(|o| o.occluded_fraction > 0.0)
                .map(|o| {
                    let a = o.amodal_bbox;
                    let half = a.y + 0.5 * a.h;
                    let (x0, y0, x1, y1) = (a.x as u32, a.y as u32, a.x1() as u32, a.y1() as u32);
                    // A block pasted at a sub-pixel offset may lose its corner pixels to the
                    // resampling: they are not hidden.
                    let corner =
                        |x: u32, y: u32| (x == x0 || x + 1 == x1) && (y == y0 || y + 1 == y1);
                    (x0..x1)
                        .flat_map(|x| (y0..y1).map(move |y| (x, y)))
                        .filter(|&(x, y)| !corner(x, y) && !o.visible_mask.get(x, y))
                        .all(|(_, y)| (y as f32) < half)
                })
                .collect::<Vec<bool>>()
        };
        let held = hidden_tops(1.0);
        assert!(
            held.len() >= 15,
            "the holder follows the object in about half: {}",
            held.len()
        );
        assert!(held.iter().all(|&top| top), "{held:?}");
        let near = hidden_tops(0.0);
        assert!(
            near.iter().filter(|&&top| !top).count() >= 5,
            "placed over objects anywhere, some hide their lower half: {near:?}"
        );
    }

    #[test]
    fn only_the_held_labels_are_held() {
        let bank = bank_with_holder(160, 120);
        let (_, bg) = demo_bank(160, 120).unwrap();
        let labels = bank.labels().to_vec();
        let dreamer = |held_labels: Vec<String>| {
            let cfg = DreamConfig {
                held_probability: 1.0,
                held_labels,
                ..plain()
            };
            Dreamer::new(bank.clone(), vec![bg.clone()], cfg, 3)
        };
        // Which of two objects on the canvas, one of category 0 and one of category 1, each
        // of 40 draws holds.
        let held_boxes = |d: &Dreamer| {
            let mut canvas = Canvas {
                rgb: bg.rgb().clone(),
                depth: bg.depth().clone(),
                owner: vec![0; 160 * 120],
                placed: vec![],
                visible: vec![],
            };
            let mut boxes = vec![];
            for (category, x) in [(0, 40.0), (1, 120.0)] {
                let crop = &d.bank.crops()[d.label_crops[category][0]];
                let placed = d
                    .rasterise(
                        crop,
                        &pose(x, 60.0, crop),
                        category as u16 + 1,
                        Some(category),
                        false,
                    )
                    .unwrap();
                boxes.push(placed.mask_box.unwrap());
                d.paste(&mut canvas, placed, 1.0);
            }
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            let held: Vec<usize> = (0..40)
                .map(|_| d.holding(&mut rng, &canvas).unwrap().object)
                .map(|b| boxes.iter().position(|&o| o == b).unwrap())
                .collect();
            held
        };
        let only = held_boxes(&dreamer(vec![labels[1].clone()]).unwrap());
        assert!(only.iter().all(|&c| c == 1), "{only:?}");
        let any = held_boxes(&dreamer(vec![]).unwrap());
        assert!(
            any.contains(&0) && any.contains(&1),
            "empty: any label {any:?}"
        );
        let err = dreamer(vec!["nope".into()]).unwrap_err().to_string();
        assert!(err.contains("held_labels") && err.contains("nope"), "{err}");
    }

    #[test]
    fn held_options_are_checked_and_holders_found_by_name() {
        let bank = bank_with_holder(96, 72);
        let (plain_bank, bg) = demo_bank(96, 72).unwrap();
        let holders = |bank: &ObjectBank, names: Vec<String>| {
            let cfg = DreamConfig {
                held_probability: 0.5,
                holders: names,
                ..DreamConfig::default()
            };
            Dreamer::new(bank.clone(), vec![bg.clone()], cfg, 0)
                .unwrap()
                .holder_count()
        };
        assert_eq!(holders(&bank, vec!["hand".into()]), 1);
        assert_eq!(holders(&bank, vec!["arm".into()]), 0);
        assert_eq!(holders(&bank, vec![]), 1, "empty: any distractor");
        assert_eq!(holders(&plain_bank, vec![]), 0);
        for bad in [
            "held_probability = 1.5",
            "held_cover = [0.6, 0.2]",
            "held_cover = [0.0, 0.0]",
        ] {
            assert!(DreamConfig::from_toml_str(bad).is_err(), "{bad}");
        }
    }
}
