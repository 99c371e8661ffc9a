//! Object masks by background subtraction on RGB-D frames.
//!
//! The authors' pipeline (see `REFERENCES.md`): blur both images with a 7×7 Gaussian, mark a
//! pixel as foreground where the colour differs by more than ~25 (of 255) or the depth by more
//! than a threshold, clean the result up, keep connected components and fill their holes. Depth
//! is what makes this robust: a block on a table changes depth by centimetres even where its
//! colour is close to the table's.
//!
//! A real depth camera's noise grows with the square of the distance (a RealSense D435's σ is
//! 4 mm at 1 m but 35 mm at 3 m), so one fixed depth threshold either misses objects on the
//! table or finds the far wall's noise. The empty scene is therefore a [`Background`]: the
//! per-pixel median of one or more frames of it, with each pixel's spread (MAD) and, where the
//! recording names its sensor, that sensor's published σ(z); a pixel's depth counts as changed
//! beyond max(threshold, k·σ) (see [`SegmentConfig::noise_sigmas`]). With exact (ideal) depth
//! every σ is 0 and the test is the fixed threshold, as before.

use crate::error::DreamError;
use dreamitate_core::{BBox, DepthNoise, Frame, Mask};
use image::{GrayImage, Luma, RgbImage};
use imageproc::distance_transform::Norm;
use imageproc::region_labelling::{Connectivity, connected_components};
use serde::{Deserialize, Serialize};

/// How the colour and depth tests combine into "foreground".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ForegroundRule {
    /// Colour *or* depth differs: finds flat objects (colour) and objects coloured like the
    /// table (depth). The default, as in the authors' code.
    #[default]
    Either,
    /// Colour *and* depth differ (depth where it has a reading): ignores shadows and lighting
    /// changes, which move colour but not depth.
    Both,
    /// Colour only (for recordings without usable depth).
    Colour,
    /// Depth only (for scenes whose lighting changes between frames).
    Depth,
}

/// Parameters of background subtraction. Defaults follow the authors' code (`REFERENCES.md`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SegmentConfig {
    /// Largest per-channel absolute difference (0–255) after blurring that still counts as
    /// background. The authors used 25–30.
    pub colour_threshold: f32,
    /// Depth difference in metres beyond which a pixel is foreground (both readings valid):
    /// the least threshold, raised per pixel with the depth noise (`noise_sigmas`).
    pub depth_threshold: f32,
    /// Standard deviations of the background's noise a pixel's depth (and colour) must differ
    /// by to count as foreground: a pixel's depth threshold is max(`depth_threshold`, k·σ)
    /// with σ the spread of a difference between one reading and the background's median (from
    /// the empty frames' MAD and the recorded sensor's published σ(z), whichever is larger),
    /// its colour threshold likewise max(`colour_threshold`, k·σ_colour). 4 keeps a pixel of
    /// pure noise below it with probability 1 − 6·10⁻⁵ while the objects' centimetres on a
    /// table at 1 m (σ 2–4 mm) still stand out; 0 disables it (fixed thresholds, the authors'
    /// rule). Ideal depth has σ = 0, so this changes nothing there.
    pub noise_sigmas: f32,
    pub rule: ForegroundRule,
    /// Side of the square Gaussian blur kernel (odd; 1 disables the blur). Authors: 7.
    pub blur_size: u32,
    /// Gaussian sigma in pixels; `0` derives it from the size as OpenCV does
    /// (`0.3·((size−1)/2 − 1) + 0.8`, 1.4 for 7×7), matching the authors' `GaussianBlur`.
    pub blur_sigma: f32,
    /// Radius of the morphological opening that removes speckle (0 disables). A square
    /// element, so box-shaped objects keep their corners. Off by default: on the simulated
    /// background episodes it erased thin objects (a ring 1–2 px wide) while the minimum area
    /// already removes speckle; noisy real depth may want 1.
    pub open_radius: u8,
    /// Radius of the morphological closing that bridges thin gaps (0 disables). Off by
    /// default: it only cost IoU on the simulated episodes (blocks grew by a pixel).
    pub close_radius: u8,
    /// Components smaller than this fraction of the image are dropped as noise.
    pub min_area_fraction: f32,
    /// Fill holes inside each component (a specular highlight or a missing depth reading
    /// inside an object is still the object), except holes through which the background's
    /// depth is seen, such as the middle of a ring.
    pub fill_holes: bool,
}

impl Default for SegmentConfig {
    fn default() -> Self {
        Self {
            colour_threshold: 25.0,
            depth_threshold: 0.01,
            noise_sigmas: 4.0,
            rule: ForegroundRule::Either,
            blur_size: 7,
            blur_sigma: 0.0,
            open_radius: 0,
            close_radius: 0,
            min_area_fraction: 0.001,
            fill_holes: true,
        }
    }
}

impl SegmentConfig {
    fn validate(&self) -> Result<(), DreamError> {
        let bad = |m: &str| Err(DreamError::Config(m.to_string()));
        if !(self.colour_threshold.is_finite() && self.colour_threshold >= 0.0) {
            return bad("colour threshold must be a non-negative number");
        }
        if !(self.depth_threshold.is_finite() && self.depth_threshold >= 0.0) {
            return bad("depth threshold must be a non-negative number of metres");
        }
        if !(self.noise_sigmas.is_finite() && (0.0..=100.0).contains(&self.noise_sigmas)) {
            return bad("noise sigmas must be a number within 0..=100 (0 = fixed thresholds)");
        }
        if self.blur_size == 0 || self.blur_size.is_multiple_of(2) || self.blur_size > 31 {
            return bad("blur size must be odd, between 1 and 31");
        }
        if !(self.blur_sigma.is_finite() && self.blur_sigma >= 0.0) {
            return bad("blur sigma must be non-negative (0 = derive from the size)");
        }
        if !(self.min_area_fraction.is_finite() && (0.0..1.0).contains(&self.min_area_fraction)) {
            return bad("minimum area fraction must lie in [0, 1)");
        }
        Ok(())
    }

    /// Minimum component area in pixels for an image of `width × height` (at least 1).
    pub fn min_area_px(&self, width: u32, height: u32) -> usize {
        ((self.min_area_fraction as f64 * width as f64 * height as f64).ceil() as usize).max(1)
    }

    /// The advice appended to "wrong number of objects" errors.
    fn hint(&self, too_many: bool, width: u32, height: u32) -> String {
        if too_many {
            format!(
                "raise --colour-threshold (now {}), --depth-threshold (now {} m) or \
                 --noise-sigmas (now {}) if shadows or noise are found, give more frames of the \
                 empty scene (--background-frames) where the sensor is noisy, or raise \
                 --min-area-fraction (now {}, i.e. {} px) to drop small blobs; or name objects \
                 by pixel seeds (--at NAME=X,Y)",
                self.colour_threshold,
                self.depth_threshold,
                self.noise_sigmas,
                self.min_area_fraction,
                self.min_area_px(width, height)
            )
        } else {
            format!(
                "lower --colour-threshold (now {}), --depth-threshold (now {} m), \
                 --noise-sigmas (now {}) or --min-area-fraction (now {}); objects that touch \
                 each other merge into one, so place them apart",
                self.colour_threshold,
                self.depth_threshold,
                self.noise_sigmas,
                self.min_area_fraction
            )
        }
    }
}

/// One connected foreground region.
#[derive(Debug, Clone, PartialEq)]
pub struct Component {
    pub mask: Mask,
    pub bbox: BBox,
    pub area: usize,
    /// Mean pixel position (x, y), used to order components left to right.
    pub centroid: [f32; 2],
    /// The mask reaches the image border, so the object may be cut off.
    pub touches_border: bool,
}

/// The normalised 1-D Gaussian exp(−i²/2σ²) for i in −radius..=radius, the one kernel of
/// this crate's separable blurs (the segmentation's colour blur and the dreamer's soft paste
/// edges).
///
/// imageproc's `gaussian_blur_f32` does neither job: its kernel radius is always ⌈2σ⌉, while
/// the segmentation takes the authors' odd kernel side (OpenCV's `GaussianBlur`) and the paste
/// edges reach ⌈3σ⌉; and it repeats the edge pixel at the border, while a paste's alpha is zero
/// outside its grid. The segmentation still filters with imageproc's separable filter.
pub(crate) fn gaussian_kernel(radius: u32, sigma: f32) -> Vec<f32> {
    let r = radius as i32;
    let mut k: Vec<f32> = (-r..=r)
        .map(|i| (-((i * i) as f32) / (2.0 * sigma * sigma)).exp())
        .collect();
    let sum: f32 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= sum);
    k
}

fn blur(img: &RgbImage, cfg: &SegmentConfig) -> RgbImage {
    if cfg.blur_size <= 1 {
        return img.clone();
    }
    // OpenCV's σ for a kernel side when none is given (`GaussianBlur` with σ = 0).
    let sigma = if cfg.blur_sigma > 0.0 {
        cfg.blur_sigma
    } else {
        0.3 * ((cfg.blur_size as f32 - 1.0) * 0.5 - 1.0) + 0.8
    };
    imageproc::filter::separable_filter_equal(img, &gaussian_kernel(cfg.blur_size / 2, sigma))
}

/// A depth reading: positive and finite (0 and NaN are how sensors say "none").
fn valid(d: f32) -> bool {
    d.is_finite() && d > 0.0
}

/// The σ of a robust spread estimate: 1.4826 · MAD is σ for Gaussian noise.
const MAD_TO_SIGMA: f32 = 1.4826;

/// The empty scene that frames are compared with: the per-pixel median of one or more frames
/// of it, and per pixel the spread a single reading has around that median.
///
/// Why more than one frame: a single frame of a noisy sensor carries its own noise into every
/// comparison, has holes where a reading dropped out, and says nothing about which pixels are
/// noisy (the far wall, depth edges with flying pixels). The median of several frames is close
/// to the true scene, a pixel without a valid reading in one frame takes the others' (invalid
/// readings, 0 or NaN, are left out per pixel), and the frames' MAD measures each pixel's
/// noise. Where the recording names its sensor, the sensor's published σ(z) is a floor under
/// the measured spread, so a few frames (or one) whose readings happen to agree do not make a
/// noisy pixel look exact.
#[derive(Debug, Clone)]
pub struct Background {
    /// Per-pixel median colour (the lower median for an even count).
    rgb: RgbImage,
    /// Per-pixel median of the valid depth readings; 0 where no frame has one.
    depth: Vec<f32>,
    /// Per pixel, the σ (metres) of one frame's reading minus `depth`: the larger of the
    /// sensor's σ(z) and 1.4826·MAD, times √(1 + π/2N) for the median's own error.
    depth_sd: Vec<f32>,
    /// The same for colour (levels of 255, the largest channel's), from the MAD alone.
    colour_sd: Vec<f32>,
    frames: usize,
}

impl Background {
    /// The background of `frames` (all of one size, at least one), `noise` the published depth
    /// error of the sensor that recorded them (`None`: exact depth, or unknown).
    pub fn new(frames: &[Frame], noise: Option<DepthNoise>) -> Result<Self, DreamError> {
        let Some(first) = frames.first() else {
            return Err(DreamError::Invalid(
                "no frame of the empty scene given for the background".into(),
            ));
        };
        let (w, h) = (first.width(), first.height());
        for (k, f) in frames.iter().enumerate() {
            if (f.width(), f.height()) != (w, h) {
                return Err(DreamError::SizeMismatch(format!(
                    "background frame {k} of the given ones is {}x{} but the first is {w}x{h}",
                    f.width(),
                    f.height()
                )));
            }
        }
        let n = frames.len();
        let npx = (w * h) as usize;
        // The median's error adds to the reading's: var(median) ≈ (π/2)·σ²/N.
        let inflate = (1.0 + std::f32::consts::FRAC_PI_2 / n as f32).sqrt();
        let mut rgb = RgbImage::new(w, h);
        let mut depth = vec![0.0f32; npx];
        let mut depth_sd = vec![0.0f32; npx];
        let mut colour_sd = vec![0.0f32; npx];
        let mut values: Vec<f32> = Vec::with_capacity(n);
        let rgb_out = rgb.as_mut();
        for i in 0..npx {
            let mut sd = 0.0f32;
            for c in 0..3 {
                values.clear();
                values.extend(frames.iter().map(|f| f.rgb().as_raw()[3 * i + c] as f32));
                let (m, mad) = median_and_mad(&mut values);
                rgb_out[3 * i + c] = m as u8;
                sd = sd.max(MAD_TO_SIGMA * mad);
            }
            colour_sd[i] = sd * inflate;
            values.clear();
            values.extend(
                frames
                    .iter()
                    .map(|f| f.depth().as_raw()[i])
                    .filter(|&d| valid(d)),
            );
            if values.is_empty() {
                continue;
            }
            let (m, mad) = median_and_mad(&mut values);
            depth[i] = m;
            let published = noise.map_or(0.0, |p| p.sigma(m, 0.0));
            depth_sd[i] = published.max(MAD_TO_SIGMA * mad) * inflate;
        }
        Ok(Self {
            rgb,
            depth,
            depth_sd,
            colour_sd,
            frames: n,
        })
    }

    /// How many frames of the empty scene it was made from.
    pub fn frames(&self) -> usize {
        self.frames
    }

    pub fn width(&self) -> u32 {
        self.rgb.width()
    }

    pub fn height(&self) -> u32 {
        self.rgb.height()
    }

    /// Depth difference (metres) beyond which pixel `i` has changed.
    fn depth_tolerance(&self, i: usize, cfg: &SegmentConfig) -> f32 {
        cfg.depth_threshold.max(cfg.noise_sigmas * self.depth_sd[i])
    }

    /// Colour difference (levels) beyond which pixel `i` has changed.
    fn colour_tolerance(&self, i: usize, cfg: &SegmentConfig) -> f32 {
        cfg.colour_threshold
            .max(cfg.noise_sigmas * self.colour_sd[i])
    }
}

/// Median (the lower one of an even count, so a median of equal values is that value and an
/// integer stays one) and the median absolute deviation from it. `v` must not be empty; it is
/// reordered.
fn median_and_mad(v: &mut [f32]) -> (f32, f32) {
    let k = (v.len() - 1) / 2;
    let m = *v.select_nth_unstable_by(k, f32::total_cmp).1;
    for x in v.iter_mut() {
        *x = (*x - m).abs();
    }
    let mad = *v.select_nth_unstable_by(k, f32::total_cmp).1;
    (m, mad)
}

fn check_sizes(background: &Background, frame: &Frame) -> Result<(), DreamError> {
    if (background.width(), background.height()) != (frame.width(), frame.height()) {
        return Err(DreamError::SizeMismatch(format!(
            "background frame is {}x{} but the object frame is {}x{}",
            background.width(),
            background.height(),
            frame.width(),
            frame.height()
        )));
    }
    Ok(())
}

fn max_diff(a: &[u8], b: &[u8]) -> f32 {
    (0..3)
        .map(|c| (a[c] as f32 - b[c] as f32).abs())
        .fold(0.0f32, f32::max)
}

/// The cleaned-up foreground of `frame` against `background` (before splitting into objects).
pub fn foreground(
    background: &Background,
    frame: &Frame,
    cfg: &SegmentConfig,
) -> Result<Mask, DreamError> {
    cfg.validate()?;
    check_sizes(background, frame)?;
    let (w, h) = (frame.width(), frame.height());
    let (bg, fg) = (blur(&background.rgb, cfg), blur(frame.rgb(), cfg));
    let (bd, fd) = (&background.depth, frame.depth().as_raw());
    let (rgb_b, rgb_f) = (background.rgb.as_raw(), frame.rgb().as_raw());
    let mut out = GrayImage::new(w, h);
    for (i, px) in out.as_mut().iter_mut().enumerate() {
        let (a, b) = (
            &bg.as_raw()[3 * i..3 * i + 3],
            &fg.as_raw()[3 * i..3 * i + 3],
        );
        let (ra, rb) = (&rgb_b[3 * i..3 * i + 3], &rgb_f[3 * i..3 * i + 3]);
        // The raw difference decides, so the blur neither spreads a high-contrast edge onto
        // the table nor eats a low-contrast one; the blurred difference, at a quarter of the
        // threshold (which an object's corner pixel still reaches, while a lone noisy pixel
        // keeps only ~8 % of its difference after a 7×7 blur), rejects isolated noise.
        let ct = background.colour_tolerance(i, cfg);
        let colour = max_diff(a, b) > 0.25 * ct && max_diff(ra, rb) > ct;
        // A new reading where the background had none is an object; a missing reading on the
        // object frame says nothing (colour decides there).
        let depth = match (valid(bd[i]), valid(fd[i])) {
            (true, true) => Some((bd[i] - fd[i]).abs() > background.depth_tolerance(i, cfg)),
            (false, true) => Some(true),
            _ => None,
        };
        let on = match cfg.rule {
            ForegroundRule::Either => colour || depth == Some(true),
            ForegroundRule::Both => colour && depth.unwrap_or(true),
            ForegroundRule::Colour => colour,
            ForegroundRule::Depth => depth == Some(true),
        };
        *px = if on { 255 } else { 0 };
    }
    if cfg.open_radius > 0 {
        imageproc::morphology::open_mut(&mut out, Norm::LInf, cfg.open_radius);
    }
    if cfg.close_radius > 0 {
        imageproc::morphology::close_mut(&mut out, Norm::L1, cfg.close_radius);
    }
    Ok(Mask::from_raw(w, h, out.into_raw())?)
}

/// Pixel box `[x0, x1] × [y0, y1]` (inclusive) of one component.
#[derive(Clone, Copy)]
struct PixelBox {
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
}

/// The component's pixels with its holes filled: pixels of its box not reachable from
/// outside without crossing it, and owned by no other component. A hole through which the
/// background's own depth is seen (a ring's middle) is real and stays open; a hole without
/// that evidence (a highlight, missing depth, a colour like the table's) is filled.
fn fill_holes(
    labels: &[u32],
    w: usize,
    id: u32,
    b: PixelBox,
    see_through: &dyn Fn(usize) -> Option<bool>,
) -> Vec<usize> {
    // Local grid with a one-pixel frame of "outside" around the box.
    let (bw, bh) = (b.x1 - b.x0 + 1, b.y1 - b.y0 + 1);
    let (lw, lh) = (bw + 2, bh + 2);
    let global = |lx: usize, ly: usize| (b.y0 + ly - 1) * w + b.x0 + lx - 1;
    let interior = |lx: usize, ly: usize| lx >= 1 && ly >= 1 && lx <= bw && ly <= bh;
    let is_comp = |lx: usize, ly: usize| interior(lx, ly) && labels[global(lx, ly)] == id;
    let neighbours = |x: usize, y: usize| {
        [
            (x.wrapping_sub(1), y),
            (x + 1, y),
            (x, y.wrapping_sub(1)),
            (x, y + 1),
        ]
        .into_iter()
        .filter(move |&(nx, ny)| nx < lw && ny < lh)
    };
    let mut reached = vec![false; lw * lh];
    let mut stack = vec![(0usize, 0usize)];
    reached[0] = true;
    while let Some((x, y)) = stack.pop() {
        for (nx, ny) in neighbours(x, y) {
            if !reached[ny * lw + nx] && !is_comp(nx, ny) {
                reached[ny * lw + nx] = true;
                stack.push((nx, ny));
            }
        }
    }
    let mut out = Vec::new();
    for ly in 1..=bh {
        for lx in 1..=bw {
            if is_comp(lx, ly) {
                out.push(global(lx, ly));
            }
        }
    }
    // Each enclosed region: fill it unless the background shows through.
    let mut seen = reached;
    for ly in 1..=bh {
        for lx in 1..=bw {
            if seen[ly * lw + lx] || is_comp(lx, ly) {
                continue;
            }
            let mut region = vec![(lx, ly)];
            seen[ly * lw + lx] = true;
            let mut k = 0;
            while k < region.len() {
                let (x, y) = region[k];
                k += 1;
                for (nx, ny) in neighbours(x, y) {
                    if !seen[ny * lw + nx] && !is_comp(nx, ny) {
                        seen[ny * lw + nx] = true;
                        region.push((nx, ny));
                    }
                }
            }
            let (mut valid, mut agree) = (0usize, 0usize);
            for &(x, y) in &region {
                if let Some(same) = see_through(global(x, y)) {
                    valid += 1;
                    agree += usize::from(same);
                }
            }
            let open = valid * 2 >= region.len() && agree * 2 > valid;
            if !open {
                out.extend(
                    region
                        .iter()
                        .map(|&(x, y)| global(x, y))
                        .filter(|&g| labels[g] == 0),
                );
            }
        }
    }
    out.sort_unstable();
    out
}

/// Connected components of the foreground, holes filled, small ones dropped, ordered left to
/// right by centroid. An empty result is not an error here (see [`find_objects`]).
pub fn components(
    background: &Background,
    frame: &Frame,
    cfg: &SegmentConfig,
) -> Result<Vec<Component>, DreamError> {
    let fg = foreground(background, frame, cfg)?;
    let (w, h) = (fg.width(), fg.height());
    let (bd, fd) = (&background.depth, frame.depth().as_raw());
    // Whether a pixel shows the background's depth (None: no reading, or depth unused), by
    // the same per-pixel tolerance as the foreground test.
    let see_through = |i: usize| -> Option<bool> {
        (cfg.rule != ForegroundRule::Colour && valid(bd[i]) && valid(fd[i]))
            .then(|| (bd[i] - fd[i]).abs() <= background.depth_tolerance(i, cfg))
    };
    let gray = GrayImage::from_raw(w, h, fg.as_raw().to_vec())
        .ok_or_else(|| DreamError::Invalid("foreground buffer size".into()))?;
    let labelled = connected_components(&gray, Connectivity::Eight, Luma([0u8]));
    let labels = labelled.as_raw();
    let n = labels.iter().copied().max().unwrap_or(0) as usize;
    // Per label: area and box, to drop small ones before the flood fills.
    let mut boxes = vec![(usize::MAX, usize::MAX, 0usize, 0usize, 0usize); n + 1];
    for (i, &l) in labels.iter().enumerate() {
        if l > 0 {
            let (x, y) = (i % w as usize, i / w as usize);
            let b = &mut boxes[l as usize];
            *b = (b.0.min(x), b.1.min(y), b.2.max(x), b.3.max(y), b.4 + 1);
        }
    }
    let min_area = cfg.min_area_px(w, h);
    let mut out = Vec::new();
    for (id, &(x0, y0, x1, y1, area)) in boxes.iter().enumerate().skip(1) {
        if area < min_area {
            continue;
        }
        let pixels: Vec<usize> = if cfg.fill_holes {
            let b = PixelBox { x0, y0, x1, y1 };
            fill_holes(labels, w as usize, id as u32, b, &see_through)
        } else {
            (y0..=y1)
                .flat_map(|y| (x0..=x1).map(move |x| y * w as usize + x))
                .filter(|&i| labels[i] == id as u32)
                .collect()
        };
        let mut data = vec![0u8; (w * h) as usize];
        let (mut sx, mut sy) = (0f64, 0f64);
        for &i in &pixels {
            data[i] = 1;
            sx += (i % w as usize) as f64 + 0.5;
            sy += (i / w as usize) as f64 + 0.5;
        }
        let mask = Mask::from_raw(w, h, data)?;
        out.push(Component {
            bbox: BBox::from_corners(x0 as f32, y0 as f32, (x1 + 1) as f32, (y1 + 1) as f32),
            area: pixels.len(),
            centroid: [
                (sx / pixels.len() as f64) as f32,
                (sy / pixels.len() as f64) as f32,
            ],
            touches_border: x0 == 0 || y0 == 0 || x1 + 1 == w as usize || y1 + 1 == h as usize,
            mask,
        });
    }
    out.sort_by(|a, b| a.centroid[0].total_cmp(&b.centroid[0]));
    Ok(out)
}

/// How the user names the objects of a frame.
#[derive(Debug, Clone, PartialEq)]
pub enum LabelSpec {
    /// Components ordered left to right (by centroid) take these names; the counts must match.
    LeftToRight(Vec<String>),
    /// Each label names the component under its pixel `(x, y)`; other components are ignored.
    Seeds(Vec<(String, u32, u32)>),
}

impl LabelSpec {
    pub fn labels(&self) -> Vec<String> {
        match self {
            LabelSpec::LeftToRight(l) => l.clone(),
            LabelSpec::Seeds(s) => s.iter().map(|(l, _, _)| l.clone()).collect(),
        }
    }
}

/// Finds the objects of `frame` and names them. Errors (never a partial result) when nothing
/// is found, the counts disagree, or a seed misses.
pub fn find_objects(
    background: &Background,
    frame: &Frame,
    spec: &LabelSpec,
    cfg: &SegmentConfig,
) -> Result<Vec<(String, Component)>, DreamError> {
    let comps = components(background, frame, cfg)?;
    let (w, h) = (frame.width(), frame.height());
    if comps.is_empty() {
        return Err(DreamError::NoObjects {
            colour_threshold: cfg.colour_threshold,
            depth_threshold: cfg.depth_threshold,
            min_area: cfg.min_area_px(w, h),
        });
    }
    match spec {
        LabelSpec::LeftToRight(labels) => {
            if labels.len() != comps.len() {
                return Err(DreamError::LabelCount {
                    found: comps.len(),
                    expected: labels.len(),
                    labels: labels.join(","),
                    hint: format!(
                        "{}; found (left to right): {}",
                        cfg.hint(comps.len() > labels.len(), w, h),
                        describe(&comps)
                    ),
                });
            }
            Ok(labels.iter().cloned().zip(comps).collect())
        }
        LabelSpec::Seeds(seeds) => {
            let mut taken = vec![None::<&str>; comps.len()];
            let mut picked = Vec::new();
            for (label, x, y) in seeds {
                let hit = seed_hit(&comps, *x, *y, w, h);
                let Some(k) = hit else {
                    return Err(DreamError::SeedMissed {
                        label: label.clone(),
                        x: *x,
                        y: *y,
                        hint: format!(
                            "found {} object(s): {}; {}",
                            comps.len(),
                            describe(&comps),
                            cfg.hint(false, w, h)
                        ),
                    });
                };
                if let Some(other) = taken[k] {
                    return Err(DreamError::Invalid(format!(
                        "seeds for '{other}' and '{label}' fall on the same object (box {:?}); \
                         objects that touch merge into one, so place them apart",
                        <[f32; 4]>::from(comps[k].bbox)
                    )));
                }
                taken[k] = Some(label);
                picked.push((label.clone(), k));
            }
            Ok(picked
                .into_iter()
                .map(|(l, k)| (l, comps[k].clone()))
                .collect())
        }
    }
}

/// Pixels a seed may miss its object by (a click just beside a thin object).
const SEED_SLACK: f32 = 3.0;

/// The component a seed names: the one under it; else the only one whose box holds it (a
/// click in a ring's middle); else the nearest within [`SEED_SLACK`] pixels.
fn seed_hit(comps: &[Component], x: u32, y: u32, w: u32, h: u32) -> Option<usize> {
    if x >= w || y >= h {
        return None;
    }
    if let Some(k) = comps.iter().position(|c| c.mask.get(x, y)) {
        return Some(k);
    }
    let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
    let boxed: Vec<usize> = (0..comps.len())
        .filter(|&k| {
            let b = comps[k].bbox;
            px >= b.x && px < b.x1() && py >= b.y && py < b.y1()
        })
        .collect();
    if let [k] = boxed[..] {
        return Some(k);
    }
    comps
        .iter()
        .enumerate()
        .map(|(k, c)| {
            let d2 = c
                .mask
                .pixels()
                .map(|(mx, my)| (mx as f32 + 0.5 - px).powi(2) + (my as f32 + 0.5 - py).powi(2))
                .fold(f32::INFINITY, f32::min);
            (k, d2)
        })
        .filter(|&(_, d2)| d2 <= SEED_SLACK * SEED_SLACK)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(k, _)| k)
}

fn describe(comps: &[Component]) -> String {
    comps
        .iter()
        .map(|c| {
            format!(
                "{} px at ({:.0}, {:.0})",
                c.area, c.centroid[0], c.centroid[1]
            )
        })
        .collect::<Vec<_>>()
        .join("; ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_kernel_is_the_normalised_gaussian() {
        let k = gaussian_kernel(1, 1.0);
        let e = (-0.5f32).exp();
        let want = [
            e / (1.0 + 2.0 * e),
            1.0 / (1.0 + 2.0 * e),
            e / (1.0 + 2.0 * e),
        ];
        assert_eq!(k.len(), 3);
        for (a, b) in k.iter().zip(want) {
            assert!((a - b).abs() < 1e-7, "{k:?}");
        }
        // The authors' 7 px kernel with OpenCV's σ (1.4): symmetric, summing to 1.
        let k = gaussian_kernel(3, 1.4);
        assert_eq!(k.len(), 7);
        assert!((k.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!((0..3).all(|i| k[i] == k[6 - i] && k[i] < k[i + 1]));
        assert_eq!(gaussian_kernel(0, 2.0), vec![1.0]);
    }
    use dreamitate_core::{DepthImage, Rgb, SensorModel};

    /// `(x0, y0, x1, y1, colour, depth)`.
    type Rect = (u32, u32, u32, u32, [u8; 3], f32);

    /// A 64×48 grey table at 1 m with rectangles on it.
    fn scene(rects: &[Rect]) -> Frame {
        let (w, h) = (64, 48);
        let mut rgb = RgbImage::from_pixel(w, h, Rgb([120, 120, 120]));
        let mut depth = DepthImage::new(w, h);
        depth.as_raw_mut().fill(1.0);
        for &(x0, y0, x1, y1, c, d) in rects {
            for y in y0..y1 {
                for x in x0..x1 {
                    rgb.put_pixel(x, y, Rgb(c));
                    depth.set(x, y, d);
                }
            }
        }
        Frame::new(rgb, depth).unwrap()
    }

    /// The background of one frame, no sensor noise model: the authors' single frame.
    fn one(f: &Frame) -> Background {
        Background::new(std::slice::from_ref(f), None).unwrap()
    }

    fn rect_mask(x0: u32, y0: u32, x1: u32, y1: u32) -> Mask {
        Mask::from_fn(64, 48, |x, y| {
            (x0..x1).contains(&x) && (y0..y1).contains(&y)
        })
    }

    #[test]
    fn known_rectangles_give_exactly_their_masks() {
        let bg = scene(&[]);
        let bg1 = one(&bg);
        // Colour-only, depth-only and both; the middle one has the table's colour.
        let f = scene(&[
            (40, 10, 52, 20, [200, 30, 30], 1.0),
            (5, 5, 15, 25, [120, 120, 120], 0.95),
            (20, 30, 34, 40, [30, 30, 200], 0.96),
        ]);
        let spec = LabelSpec::LeftToRight(vec!["a".into(), "b".into(), "c".into()]);
        let found = find_objects(&bg1, &f, &spec, &SegmentConfig::default()).unwrap();
        let want = [
            ("a", rect_mask(5, 5, 15, 25)),
            ("b", rect_mask(20, 30, 34, 40)),
            ("c", rect_mask(40, 10, 52, 20)),
        ];
        assert_eq!(found.len(), 3);
        for ((label, comp), (wl, wm)) in found.iter().zip(&want) {
            assert_eq!(label, wl);
            assert_eq!(&comp.mask, wm, "mask of {label}");
            assert_eq!(comp.area, wm.area());
            assert_eq!(Some(comp.bbox), wm.bbox());
            assert!(!comp.touches_border);
        }
    }

    /// A 20×20 ring with an 8×8 middle, whose depth is `hole_depth` and colour the table's.
    fn ring(hole_depth: f32, speck: (u32, u32)) -> Frame {
        let f = scene(&[
            (10, 10, 30, 30, [200, 200, 20], 0.9),
            (50, 40, 50 + speck.0, 40 + speck.1, [0, 0, 0], 0.5),
        ]);
        let (mut rgb, mut depth) = f.into_parts();
        for y in 16..24 {
            for x in 16..24 {
                rgb.put_pixel(x, y, Rgb([120, 120, 120]));
                depth.set(x, y, hole_depth);
            }
        }
        Frame::new(rgb, depth).unwrap()
    }

    #[test]
    fn holes_are_filled_unless_the_background_shows_through() {
        let bg = scene(&[]);
        let bg1 = one(&bg);
        let cfg = SegmentConfig::default();
        let areas = |c: &[Component]| c.iter().map(|c| c.area).collect::<Vec<_>>();
        // No depth reading in the middle: a defect of the mask, filled.
        let comps = components(&bg1, &ring(0.0, (1, 1)), &cfg).unwrap();
        assert_eq!(
            comps.len(),
            1,
            "the 1-pixel speck is below the minimum area: {:?}",
            areas(&comps)
        );
        assert_eq!(comps[0].mask, rect_mask(10, 10, 30, 30));
        // The table's depth in the middle: a real hole (a ring), kept open.
        let comps = components(&bg1, &ring(1.0, (1, 1)), &cfg).unwrap();
        let ring_mask = rect_mask(10, 10, 30, 30)
            .subtract(&rect_mask(16, 16, 24, 24))
            .unwrap();
        assert_eq!(comps[0].mask, ring_mask);
        // Colour alone cannot tell, so it fills.
        let colour = SegmentConfig {
            rule: ForegroundRule::Colour,
            ..SegmentConfig::default()
        };
        let comps = components(&bg1, &ring(1.0, (1, 1)), &colour).unwrap();
        assert_eq!(comps[0].mask, rect_mask(10, 10, 30, 30));
        // An opening removes a 2×2 speck that the minimum area (4 px here) keeps.
        assert_eq!(components(&bg1, &ring(0.0, (2, 2)), &cfg).unwrap().len(), 2);
        let opened = SegmentConfig {
            open_radius: 1,
            ..SegmentConfig::default()
        };
        let comps = components(&bg1, &ring(0.0, (2, 2)), &opened).unwrap();
        assert_eq!(areas(&comps), vec![400]);
    }

    #[test]
    fn count_mismatch_and_empty_frame_are_clear_errors() {
        let bg = scene(&[]);
        let bg1 = one(&bg);
        let f = scene(&[
            (5, 5, 15, 15, [200, 0, 0], 0.9),
            (30, 5, 40, 15, [0, 200, 0], 0.9),
        ]);
        let spec = LabelSpec::LeftToRight(vec!["only".into()]);
        let err = find_objects(&bg1, &f, &spec, &SegmentConfig::default()).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("found 2 object(s) but 1 label(s)"), "{msg}");
        assert!(msg.contains("--colour-threshold"), "{msg}");
        let err = find_objects(&bg1, &bg, &spec, &SegmentConfig::default()).unwrap_err();
        assert!(matches!(err, DreamError::NoObjects { .. }), "{err}");
    }

    #[test]
    fn seeds_name_components_and_misses_are_reported() {
        let bg = scene(&[]);
        let bg1 = one(&bg);
        let f = scene(&[
            (5, 5, 15, 15, [200, 0, 0], 0.9),
            (30, 5, 40, 15, [0, 200, 0], 0.9),
        ]);
        let spec = LabelSpec::Seeds(vec![("green".into(), 35, 10), ("red".into(), 7, 7)]);
        let found = find_objects(&bg1, &f, &spec, &SegmentConfig::default()).unwrap();
        assert_eq!(found[0].0, "green");
        assert_eq!(found[0].1.mask, rect_mask(30, 5, 40, 15));
        assert_eq!(found[1].1.mask, rect_mask(5, 5, 15, 15));
        // Just beside an object still names it; far away does not.
        let spec = LabelSpec::Seeds(vec![("near".into(), 16, 10)]);
        let found = find_objects(&bg1, &f, &spec, &SegmentConfig::default()).unwrap();
        assert_eq!(found[0].1.mask, rect_mask(5, 5, 15, 15));
        let spec = LabelSpec::Seeds(vec![("x".into(), 60, 40)]);
        let err = find_objects(&bg1, &f, &spec, &SegmentConfig::default()).unwrap_err();
        assert!(matches!(err, DreamError::SeedMissed { .. }), "{err}");
    }

    /// `base` with every depth reading moved by `offset` metres, and no reading (NaN) at every
    /// `hole_every`-th pixel (0: none), as a frame of a noisy sensor.
    fn noisy(base: &Frame, offset: f32, hole_every: usize) -> Frame {
        let (rgb, mut depth) = base.clone().into_parts();
        for (i, d) in depth.as_raw_mut().iter_mut().enumerate() {
            *d = if hole_every > 0 && i % hole_every == 0 {
                f32::NAN
            } else {
                *d + offset
            };
        }
        Frame::new(rgb, depth).unwrap()
    }

    #[test]
    fn the_background_is_the_median_and_spread_of_valid_readings() {
        let table = scene(&[]);
        // Five readings of the table 1 m away: −2, −1, 0, +1, +2 cm, one frame with NaN holes.
        let frames: Vec<Frame> = [-0.02, -0.01, 0.0, 0.01, 0.02]
            .iter()
            .enumerate()
            .map(|(k, &o)| noisy(&table, o, if k == 4 { 7 } else { 0 }))
            .collect();
        let bg = Background::new(&frames, None).unwrap();
        assert_eq!(bg.frames(), 5);
        // A pixel with all five readings: median 1 m, MAD 1 cm; a hole of frame 4 leaves four
        // (the lower median −1 cm, MAD 1 cm).
        let inflate = (1.0 + std::f32::consts::FRAC_PI_2 / 5.0).sqrt();
        let cfg = SegmentConfig::default();
        assert!((bg.depth[1] - 1.0).abs() < 1e-6);
        assert!((bg.depth_sd[1] - MAD_TO_SIGMA * 0.01 * inflate).abs() < 1e-6);
        assert!((bg.depth[0] - 0.99).abs() < 1e-6, "{}", bg.depth[0]);
        assert!((bg.depth_tolerance(1, &cfg) - 4.0 * bg.depth_sd[1]).abs() < 1e-6);
        assert_eq!(bg.colour_sd[1], 0.0);
        // So a 3 cm step on the table is noise there, a 10 cm block is not.
        let f = scene(&[(5, 5, 15, 15, [120, 120, 120], 0.97)]);
        assert!(components(&bg, &f, &cfg).unwrap().is_empty());
        let f = scene(&[(5, 5, 15, 15, [120, 120, 120], 0.90)]);
        let comps = components(&bg, &f, &cfg).unwrap();
        assert_eq!(comps.len(), 1);
        assert_eq!(comps[0].mask, rect_mask(5, 5, 15, 15));
        // A sensor's published σ(z) is a floor: one exact frame of a RealSense at 1 m gets
        // σ = 3.8 mm (times √(1 + π/2) for the single frame), not 0.
        let one = Background::new(
            std::slice::from_ref(&table),
            SensorModel::RealSense.depth_noise(),
        )
        .unwrap();
        let want = 0.08 / 21.2 * (1.0 + std::f32::consts::FRAC_PI_2).sqrt();
        assert!((one.depth_sd[0] - want).abs() < 1e-6, "{}", one.depth_sd[0]);
        // Without the noise model (k = 0) it is the fixed 1 cm again.
        let fixed = SegmentConfig {
            noise_sigmas: 0.0,
            ..SegmentConfig::default()
        };
        assert_eq!(bg.depth_tolerance(1, &fixed), 0.01);
        // No reading in any frame: no background depth, so colour decides.
        let holes: Vec<Frame> = (0..3).map(|_| noisy(&table, 0.0, 1)).collect();
        let blind = Background::new(&holes, None).unwrap();
        assert!(blind.depth.iter().all(|&d| d == 0.0));
        let f = scene(&[(5, 5, 15, 15, [200, 20, 20], 0.9)]);
        assert_eq!(
            components(&blind, &noisy(&f, 0.0, 1), &cfg).unwrap().len(),
            1
        );
    }

    #[test]
    fn bad_noise_settings_and_backgrounds_are_clear_errors() {
        let bg = one(&scene(&[]));
        let f = scene(&[]);
        for k in [f32::NAN, -1.0, f32::INFINITY, 101.0] {
            let cfg = SegmentConfig {
                noise_sigmas: k,
                ..SegmentConfig::default()
            };
            let err = components(&bg, &f, &cfg).unwrap_err().to_string();
            assert!(err.contains("noise sigmas"), "{k}: {err}");
        }
        let err = Background::new(&[], None).unwrap_err().to_string();
        assert!(err.contains("no frame of the empty scene"), "{err}");
        let small = Frame::new(RgbImage::new(8, 8), DepthImage::new(8, 8)).unwrap();
        let err = Background::new(&[f, small], None).unwrap_err();
        assert!(matches!(err, DreamError::SizeMismatch(_)), "{err}");
    }

    #[test]
    fn border_objects_are_flagged_and_sizes_checked() {
        let bg = scene(&[]);
        let bg1 = one(&bg);
        let f = scene(&[(0, 10, 10, 20, [200, 0, 0], 0.9)]);
        let comps = components(&bg1, &f, &SegmentConfig::default()).unwrap();
        assert!(comps[0].touches_border);
        let small = Frame::new(RgbImage::new(8, 8), DepthImage::new(8, 8)).unwrap();
        assert!(matches!(
            components(&bg1, &small, &SegmentConfig::default()),
            Err(DreamError::SizeMismatch(_))
        ));
    }
}
