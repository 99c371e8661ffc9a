//! A camera that looks like a real one: the errors of an RGB-D sensor applied to a rendered
//! frame.
//!
//! The renderer computes exact depth and noise-free colour. A real RealSense or Kinect gives
//! depth whose noise grows with the square of the distance, in steps of its disparity
//! resolution, with holes where the second viewpoint (the other imager, or the projector) is
//! occluded, on dark and grazing surfaces and out of range, and "flying pixels" between a near
//! and a far surface; its colour has shot and read noise, an exposure and white balance that
//! change between recordings, darker corners and a slight blur, and is often stored as JPEG.
//! Everything downstream (background subtraction, the detector, the depth of a box centre)
//! must cope with that, so the simulator can produce it: a [`Sensor`] per camera and episode,
//! applied to every frame after rendering ([`SensorModel::Ideal`] leaves frames untouched,
//! bit for bit).
//!
//! Every random choice is a function of the episode seed, the view and the frame index: the
//! per-episode draws come from a seeded ChaCha stream, the per-pixel ones from a counter-based
//! hash of (key, pixel), so a frame is the same whatever the number of threads and the order
//! in which rows are processed. The per-pixel work is a few dozen arithmetic operations on
//! buffers the sensor keeps between frames: nothing is allocated per pixel, and nothing per
//! frame once the buffers have their size (JPEG excepted).
//!
//! Sources of the parameters: see [`SensorParams::realsense_d435`] and
//! [`SensorParams::kinect_v1`]; values chosen here rather than published say so.

use crate::render::{encode_srgb, srgb_decode_lut, srgb_lut};
pub use dreamitate_core::{AxialNoise, DepthNoise, SensorInfo, SensorModel};
use dreamitate_core::{Camera, DepthImage, Frame, RgbImage};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::OnceLock;

/// What can go wrong setting up or applying a sensor.
#[derive(Debug, thiserror::Error)]
pub enum SensorError {
    #[error("JPEG quality must be within 1..=100, got {0}")]
    JpegQuality(u8),
    #[error("the JPEG round trip of a {width}x{height} frame failed: {message}")]
    Jpeg {
        width: u32,
        height: u32,
        message: String,
    },
}

/// The depth half of a sensor model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthParams {
    /// Focal length of the depth imager in its own pixels at its native resolution: the
    /// disparity noise and steps are properties of the physical sensor, whatever resolution the
    /// simulator renders at.
    pub focal_px: f32,
    /// Distance between the two viewpoints of the triangulation (two imagers, or imager and
    /// projector), metres. Sets the disparity scale and the width of the occlusion shadows.
    pub baseline_m: f32,
    /// The second viewpoint lies to the right of the depth camera (+1) or to its left (−1):
    /// the occlusion shadow of a near object falls on the far surface on the opposite side.
    pub baseline_side: f32,
    /// The depth error's model.
    pub axial: AxialNoise,
    /// Disparity is reported in steps of this many native pixels, so representable depths lie
    /// z²·step/(f·B) apart.
    pub disparity_step_px: f32,
    /// Closest and farthest depth the sensor reports (metres); outside, the pixel is 0.
    pub min_range_m: f32,
    pub max_range_m: f32,
    /// A neighbour whose depth differs by more than this fraction of the pixel's depth makes
    /// the pixel an edge pixel (or a neighbour with no reading at all).
    pub edge_jump: f32,
    /// Probability that an edge pixel has no reading (matching fails across a discontinuity).
    pub edge_dropout: f32,
    /// Probability that an edge pixel is a flying pixel: a depth anywhere between its own and
    /// that of the neighbour across the edge (mixed returns / window matching straddling it).
    pub flying: f32,
    /// Surfaces seen at more than this angle from their normal (degrees) give no reading.
    pub grazing_max_deg: f32,
    /// Linear luminance of the (visible-light) colour below which a surface reflects too little
    /// of the projected pattern: the reading drops out with probability 1 − L/dark_level.
    pub dark_level: f32,
}

/// The colour half of a sensor model. Light values are linear, 1 = saturation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ColourParams {
    /// Photo-electrons at saturation at the gain indoor lighting needs: shot noise has variance
    /// L·full_well electrons, so fewer electrons mean more noise.
    pub full_well_e: f32,
    /// Read noise, electrons RMS, added to every pixel whatever its light.
    pub read_noise_e: f32,
    /// Per-episode exposure: a factor 2^U(−stops, stops) on all channels.
    pub exposure_stops: f32,
    /// Per-episode white balance: red and blue gains each × (1 + U(−wb, wb)) relative to green.
    pub white_balance: f32,
    /// Fraction of the natural cos⁴ fall-off towards the image corners left after the camera's
    /// own correction (0 = none).
    pub vignetting: f32,
    /// Standard deviation of the optics' blur, in rendered pixels (a 3-tap Gaussian; ≤ ~0.7).
    pub blur_px: f32,
}

/// A sensor model's parameters. [`SensorParams::of`] gives the published presets.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SensorParams {
    pub depth: DepthParams,
    pub colour: ColourParams,
}

impl SensorParams {
    /// The preset of a model; `None` for [`SensorModel::Ideal`].
    pub fn of(model: SensorModel) -> Option<Self> {
        match model {
            SensorModel::Ideal => None,
            SensorModel::RealSense => Some(Self::realsense_d435()),
            SensorModel::Kinect => Some(Self::kinect_v1()),
        }
    }

    /// An Intel RealSense D435 (active stereo) at 848×480.
    ///
    /// - Depth RMS error = z²·s / (f·B) with the sub-pixel disparity error s ≈ 0.08 px for a
    ///   well-textured scene (Grunnet-Jepsen et al., Intel white paper "Tuning depth cameras for
    ///   best performance"); baseline B = 50 mm (D435 datasheet); focal f ≈ 424 px at 848 px
    ///   width, taking the depth HFOV as 90° (the datasheet's 87° ± 3° gives 447 px and 5 %
    ///   less noise). σ_z = 3.8 mm at 1 m, 15 mm at 2 m.
    /// - Disparity in 1/32 px: the D4xx reports disparity with 5 fractional bits (librealsense's
    ///   disparity transform converts with a factor of 32).
    /// - Range 0.28–6 m: about the D435's minimum depth at full resolution in its datasheet,
    ///   and a far limit chosen where the modelled error passes 2.5 %.
    /// - Shadow side: the depth image is the left imager's, the right imager 50 mm to its right.
    /// - Edge dropout 0.5, flying 0.3, grazing limit 80°, dark level 0.02: chosen so holes and
    ///   flying pixels line every depth edge and near-black parts drop out, as the white papers
    ///   describe qualitatively; not fitted to a measurement.
    /// - Colour: full well 1000 e⁻, read noise 3 e⁻ (a small-pixel CMOS at indoor gain: about
    ///   4 levels of 255 RMS at mid-grey), exposure ±0.3 stops, white balance ±8 %, vignetting
    ///   0.3 of cos⁴, blur 0.5 px: chosen, typical of the D435's RGB module, not a datasheet.
    pub fn realsense_d435() -> Self {
        // The error model a reader of the recording also uses (core's `DepthNoise`).
        let noise = DepthNoise::REALSENSE_D435;
        Self {
            depth: DepthParams {
                focal_px: noise.focal_px,
                baseline_m: noise.baseline_m,
                baseline_side: 1.0,
                axial: noise.axial,
                disparity_step_px: 1.0 / 32.0,
                min_range_m: 0.28,
                max_range_m: 6.0,
                edge_jump: 0.04,
                edge_dropout: 0.5,
                flying: 0.3,
                grazing_max_deg: 80.0,
                dark_level: 0.02,
            },
            colour: ColourParams {
                full_well_e: 1000.0,
                read_noise_e: 3.0,
                exposure_stops: 0.3,
                white_balance: 0.08,
                vignetting: 0.3,
                blur_px: 0.5,
            },
        }
    }

    /// The first Kinect (structured light) at 640×480.
    ///
    /// - Axial noise σ_z = 0.0012 + 0.0019·(z − 0.4)² m (Nguyen, Izadi & Lovell 2012, for
    ///   angles 10°–60°), 1.9 mm at 1 m and 6.1 mm at 2 m, plus the paper's angle term
    ///   0.0001/√z · θ²/(π/2 − θ)² that rises sharply towards grazing angles.
    /// - Baseline 75 mm, focal 580 px, disparity in 1/8 px (Khoshelham & Elberink 2012,
    ///   "Accuracy and resolution of Kinect depth data"): depth steps of 2.9 mm at 1 m and
    ///   7 cm at 5 m.
    /// - Range 0.5–4.5 m: chosen within the 0.5–5 m over which Khoshelham & Elberink measured.
    /// - Shadow side: the projector is 75 mm to the side of the IR camera; taken to the right.
    /// - Edge, grazing, dark and colour parameters chosen as for the RealSense, with a noisier
    ///   colour camera (full well 600 e⁻, read noise 4 e⁻) and stronger vignetting.
    pub fn kinect_v1() -> Self {
        let noise = DepthNoise::KINECT_V1;
        Self {
            depth: DepthParams {
                focal_px: noise.focal_px,
                baseline_m: noise.baseline_m,
                baseline_side: 1.0,
                axial: noise.axial,
                disparity_step_px: 1.0 / 8.0,
                min_range_m: 0.5,
                max_range_m: 4.5,
                edge_jump: 0.04,
                edge_dropout: 0.5,
                flying: 0.3,
                grazing_max_deg: 80.0,
                dark_level: 0.02,
            },
            colour: ColourParams {
                full_well_e: 600.0,
                read_noise_e: 4.0,
                exposure_stops: 0.3,
                white_balance: 0.08,
                vignetting: 0.4,
                blur_px: 0.6,
            },
        }
    }

    /// The published standard deviation (metres) of the reported depth at depth `z` on a
    /// surface seen at `theta` radians from its normal. The published figures were measured on
    /// the sensors' output, whose depth is already quantised, so this is the spread of the
    /// quantised depth: the noise drawn before quantisation is reduced to leave room for the
    /// steps' own variance (see `DepthParams::noise_before_steps`).
    pub fn depth_sigma(&self, z: f32, theta: f32) -> f32 {
        let g = std::f32::consts::FRAC_PI_2 - theta;
        self.depth.sigma(z, theta * theta / (g * g))
    }
}

impl DepthParams {
    /// The noise to draw before rounding to the sensor's steps so that the rounded value has
    /// spread `total`: rounding to steps of `step` adds a variance of step²/12 (Sheppard's
    /// correction), which the published figures already contain; without this the model would
    /// count the quantisation twice (13 % too much at 2 m for the Kinect, whose steps are
    /// 11 mm there). Where the steps alone exceed the published spread, no noise is drawn.
    #[inline(always)]
    fn noise_before_steps(total: f32, step: f32) -> f32 {
        (total * total - step * step * (1.0 / 12.0)).max(0.0).sqrt()
    }

    /// σ_z at depth `z` given the angle term θ²/(π/2 − θ)² of the viewing angle.
    /// (The formula is core's [`AxialNoise::sigma`], shared with the readers of recordings.)
    #[inline(always)]
    fn sigma(&self, z: f32, angle_term: f32) -> f32 {
        self.axial
            .sigma(z, angle_term, self.focal_px * self.baseline_m)
    }
}

/// One camera's sensor during one episode: the parameters, the episode's exposure and white
/// balance, and the buffers reused from frame to frame.
#[derive(Debug, Clone)]
pub struct Sensor {
    info: SensorInfo,
    params: Option<SensorParams>,
    /// Per-episode, per-view key of every per-pixel draw.
    key: u64,
    /// Exposure × white balance, per channel.
    gains: [f32; 3],
    linear: Vec<f32>,
    blurred: Vec<f32>,
    depth: Vec<f32>,
    /// Vignetting × the channel's gain for every pixel and channel, and the image size and
    /// intrinsics it was computed for: it depends on the camera and the episode only, so it is
    /// worked out once, not per frame.
    fall_gain: Vec<f32>,
    fall_for: Option<(usize, usize, [u64; 4])>,
    /// Per-channel spread of the colour noise of the current frame.
    colour_sd: Vec<f32>,
    /// The depth of each whole number of disparity steps that lies within range (see
    /// [`depth_of_steps`]).
    depth_of_steps: Vec<f32>,
}

/// Salt of the per-pixel draws, so they are independent of every other seeded stream.
const SENSOR_SALT: u64 = 0x5E45_0A11_D3A7_0001;

impl Sensor {
    /// The sensor `info` names, with its preset parameters, for view `view` of the episode
    /// recorded with `seed`.
    pub fn new(info: SensorInfo, seed: u64, view: usize) -> Result<Self, SensorError> {
        Self::with_params(info, SensorParams::of(info.model), seed, view)
    }

    /// As [`Sensor::new`] with other parameters (`None`: no noise, only the JPEG round trip
    /// where `info` asks for one).
    pub fn with_params(
        info: SensorInfo,
        params: Option<SensorParams>,
        seed: u64,
        view: usize,
    ) -> Result<Self, SensorError> {
        if let Some(q) = info.jpeg_quality
            && !(1..=100).contains(&q)
        {
            return Err(SensorError::JpegQuality(q));
        }
        let key = splitmix(splitmix(seed ^ SENSOR_SALT) ^ view as u64);
        let mut rng = ChaCha8Rng::seed_from_u64(key);
        let gains = match &params {
            Some(p) => {
                let c = &p.colour;
                let exposure = 2f32.powf(symmetric(&mut rng, c.exposure_stops));
                let red = 1.0 + symmetric(&mut rng, c.white_balance);
                let blue = 1.0 + symmetric(&mut rng, c.white_balance);
                [exposure * red, exposure, exposure * blue]
            }
            None => [1.0; 3],
        };
        Ok(Self {
            info,
            params,
            key,
            gains,
            linear: Vec::new(),
            blurred: Vec::new(),
            depth: Vec::new(),
            fall_gain: Vec::new(),
            fall_for: None,
            colour_sd: Vec::new(),
            depth_of_steps: params.map_or_else(Vec::new, |p| depth_of_steps(&p.depth)),
        })
    }

    /// What the sensor is, for the episode's camera record.
    pub fn info(&self) -> SensorInfo {
        self.info
    }

    /// Applies the sensor to frame `index` of the episode, rendered by `camera` (whose
    /// intrinsics give each pixel's ray). Ideal without JPEG leaves the frame as it is.
    pub fn apply(
        &mut self,
        camera: &Camera,
        frame: &mut Frame,
        index: u64,
    ) -> Result<(), SensorError> {
        if self.params.is_none() && self.info.jpeg_quality.is_none() {
            return Ok(());
        }
        let empty = Frame::new(RgbImage::new(0, 0), DepthImage::new(0, 0)).expect("0x0 sizes");
        let (mut rgb, mut depth) = std::mem::replace(frame, empty).into_parts();
        let frame_key = splitmix(self.key ^ splitmix(index));
        let result = (|| {
            if let Some(p) = self.params {
                self.apply_depth(&p.depth, camera, &rgb, &mut depth, frame_key);
                // Salted so no colour draw reuses the hash of a depth draw (3·i + ch = j).
                let colour_key = splitmix(frame_key ^ COLOUR_SALT);
                self.apply_colour(&p.colour, camera, &mut rgb, colour_key);
            }
            if let Some(q) = self.info.jpeg_quality {
                rgb = jpeg_round_trip(&rgb, q)?;
            }
            Ok(())
        })();
        *frame = Frame::new(rgb, depth).expect("the sensor keeps the image size");
        result
    }

    fn apply_depth(
        &mut self,
        p: &DepthParams,
        camera: &Camera,
        rgb: &RgbImage,
        depth: &mut DepthImage,
        frame_key: u64,
    ) {
        let (w, h) = (depth.width() as usize, depth.height() as usize);
        if w == 0 || h == 0 {
            return;
        }
        let k = &camera.intrinsics;
        let geo = Geometry {
            fx: k.fx as f32,
            fy: k.fy as f32,
            inv_fx: (1.0 / k.fx) as f32,
            inv_fy: (1.0 / k.fy) as f32,
            cx: k.cx as f32,
            cy: k.cy as f32,
        };
        let cos2_max = p.grazing_max_deg.to_radians().cos().powi(2);
        // Disparity of depth z in native pixels is fb / z; in rendered pixels, shadow_fb / z.
        let fb = p.focal_px * p.baseline_m;
        let shadow_fb = geo.fx * p.baseline_m;
        // Stereo noise is drawn in disparity, where the steps are the same at every depth.
        let disparity_rms = match p.axial {
            AxialNoise::Disparity { rms_px } => {
                DepthParams::noise_before_steps(rms_px, p.disparity_step_px)
            }
            AxialNoise::Fitted { .. } => 0.0,
        };
        let decode = srgb_decode_lut();
        let angle_lut = angle_term_lut();
        let steps_depth = &self.depth_of_steps;
        let clean = depth.as_raw();
        let colour: &[u8] = rgb;
        self.depth.resize(w * h, 0.0);
        self.depth
            .par_chunks_mut(w)
            .enumerate()
            .for_each(|(y, out)| {
                let row = &clean[y * w..(y + 1) * w];
                let up = &clean[y.saturating_sub(1) * w..][..w];
                let down = &clean[(y + 1).min(h - 1) * w..][..w];
                shadow_row(row, shadow_fb, p.baseline_side, out);
                let b = (y as f32 + 0.5 - geo.cy) * geo.inv_fy;
                for x in 0..w {
                    let z = row[x];
                    if z <= 0.0 || out[x] < 0.0 {
                        out[x] = 0.0;
                        continue;
                    }
                    let i = y * w + x;
                    let left = if x > 0 { row[x - 1] } else { z };
                    let right = if x + 1 < w { row[x + 1] } else { z };
                    let (up, down) = (up[x], down[x]);
                    // The neighbour across the largest jump; no reading counts as infinitely far.
                    let mut across = z;
                    let mut jump = 0.0f32;
                    for n in [left, right, up, down] {
                        let j = if n > 0.0 {
                            (n - z).abs()
                        } else {
                            f32::INFINITY
                        };
                        if j > jump {
                            (jump, across) = (j, n);
                        }
                    }
                    // The surface slope from the smoother side of each axis.
                    let zu = smoother_slope(left, z, right);
                    let zv = smoother_slope(up, z, down);
                    let a = (x as f32 + 0.5 - geo.cx) * geo.inv_fx;
                    let (gx, gy) = (geo.fx * zu, geo.fy * zv);
                    let nz = a * gx + b * gy + z;
                    // cos²θ = z² / |n|²·|ray|²; compared as a product, the division is left to
                    // the fitted model, the only one that needs cos²θ itself.
                    let norm2 = (gx * gx + gy * gy + nz * nz) * (1.0 + a * a + b * b);
                    if z * z < cos2_max * norm2 {
                        out[x] = 0.0;
                        continue;
                    }
                    let draw = wyrand(frame_key, 2 * i as u64);
                    let u_dark = unit24(draw >> 40);
                    let u_edge = unit24(draw >> 16);
                    let u_mix = (draw & 0xFFFF) as f32 * (1.0 / 65536.0);
                    let lum = 0.2126 * decode[colour[3 * i] as usize]
                        + 0.7152 * decode[colour[3 * i + 1] as usize]
                        + 0.0722 * decode[colour[3 * i + 2] as usize];
                    if lum < p.dark_level && u_dark >= lum / p.dark_level {
                        out[x] = 0.0;
                        continue;
                    }
                    let mut z_true = z;
                    if jump > p.edge_jump * z {
                        if u_edge < p.edge_dropout {
                            out[x] = 0.0;
                            continue;
                        }
                        if u_edge < p.edge_dropout + p.flying {
                            if across <= 0.0 {
                                out[x] = 0.0;
                                continue;
                            }
                            z_true = z + u_mix * (across - z);
                        }
                    }
                    let gauss = normal(wyrand(frame_key, 2 * i as u64 + 1));
                    let noisy = match p.axial {
                        AxialNoise::Disparity { .. } => {
                            // Noise in disparity: depth error ∝ z², and never a negative depth.
                            let d = fb / z_true + disparity_rms * gauss;
                            quantised_depth(steps_depth, d, fb, p.disparity_step_px)
                        }
                        AxialNoise::Fitted { .. } => {
                            let cos2 = z * z / norm2;
                            let published = p.sigma(z_true, angle_lut[lut_index(cos2)]);
                            // The depth step at z: z²·step / (f·B).
                            let step = z_true * z_true * p.disparity_step_px / fb;
                            let sigma = DepthParams::noise_before_steps(published, step);
                            let zn = z_true + sigma * gauss;
                            if zn > 0.0 {
                                quantised_depth(steps_depth, fb / zn, fb, p.disparity_step_px)
                            } else {
                                0.0
                            }
                        }
                    };
                    out[x] = if noisy >= p.min_range_m && noisy <= p.max_range_m {
                        noisy
                    } else {
                        0.0
                    };
                }
            });
        depth.as_raw_mut().copy_from_slice(&self.depth);
    }

    fn apply_colour(&mut self, c: &ColourParams, camera: &Camera, rgb: &mut RgbImage, key: u64) {
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        if w == 0 || h == 0 {
            return;
        }
        let k = &camera.intrinsics;
        let (inv_fx, inv_fy) = ((1.0 / k.fx) as f32, (1.0 / k.fy) as f32);
        let (cx, cy) = (k.cx as f32, k.cy as f32);
        let decode = srgb_decode_lut();
        let encode = srgb_lut();
        // A 3-tap Gaussian: the side weight of σ, normalised.
        let side = if c.blur_px > 0.0 {
            let e = (-0.5 / (c.blur_px * c.blur_px)).exp();
            e / (1.0 + 2.0 * e)
        } else {
            0.0
        };
        let centre = 1.0 - 2.0 * side;
        let row_len = 3 * w;
        self.linear.resize(row_len * h, 0.0);
        self.blurred.resize(row_len * h, 0.0);
        let bytes: &mut [u8] = rgb;
        // Decode and blur along rows.
        self.blurred
            .par_chunks_mut(row_len)
            .zip(self.linear.par_chunks_mut(row_len))
            .zip(bytes.par_chunks(row_len))
            .for_each(|((out, lin), src)| {
                for (l, &s) in lin.iter_mut().zip(src) {
                    *l = decode[s as usize];
                }
                for x in 0..w {
                    let l = if x > 0 { x - 1 } else { x };
                    let r = if x + 1 < w { x + 1 } else { x };
                    for ch in 0..3 {
                        out[3 * x + ch] =
                            centre * lin[3 * x + ch] + side * (lin[3 * l + ch] + lin[3 * r + ch]);
                    }
                }
            });
        let camera_key = (w, h, [k.fx, k.fy, k.cx, k.cy].map(f64::to_bits));
        if self.fall_for != Some(camera_key) {
            self.fall_gain.clear();
            for y in 0..h {
                let b = (y as f32 + 0.5 - cy) * inv_fy;
                for x in 0..w {
                    let a = (x as f32 + 0.5 - cx) * inv_fx;
                    let cos2 = 1.0 / (1.0 + a * a + b * b);
                    let fall = 1.0 - c.vignetting * (1.0 - cos2 * cos2);
                    self.fall_gain.extend(self.gains.map(|g| fall * g));
                }
            }
            self.fall_for = Some(camera_key);
        }
        self.colour_sd.resize(row_len * h, 0.0);
        let blurred = &self.blurred;
        let fall_gain = &self.fall_gain;
        let inv_well = 1.0 / c.full_well_e;
        let read2 = c.read_noise_e * c.read_noise_e;
        // Blur along columns, then light fall-off, gains and noise, and encode. The first loop
        // is the same arithmetic on every value of the row, so it runs on SIMD lanes (square
        // roots included); the hashes and the encoding follow in a second one. The light goes
        // where the row's decoded values were (no longer needed).
        bytes
            .par_chunks_mut(row_len)
            .zip(self.linear.par_chunks_mut(row_len))
            .zip(self.colour_sd.par_chunks_mut(row_len))
            .enumerate()
            .for_each(|(y, ((out, light), sd))| {
                let here = &blurred[y * row_len..][..row_len];
                let above = &blurred[y.saturating_sub(1) * row_len..][..row_len];
                let below = &blurred[(y + 1).min(h - 1) * row_len..][..row_len];
                let fall_gain = &fall_gain[y * row_len..][..row_len];
                for j in 0..row_len {
                    let v = centre * here[j] + side * (above[j] + below[j]);
                    let l = (v * fall_gain[j]).clamp(0.0, 1.0);
                    light[j] = l;
                    // Shot noise (variance = electrons) and read noise, in electrons.
                    sd[j] = (l * c.full_well_e + read2).sqrt() * inv_well;
                }
                // Draw number 3·i + ch of pixel i's channel ch.
                let first = (y * row_len) as u64;
                for (j, ((o, &l), &s)) in out.iter_mut().zip(&*light).zip(&*sd).enumerate() {
                    *o = encode_srgb(encode, l + s * normal(wyrand(key, first + j as u64)));
                }
            });
    }
}

/// Camera intrinsics in f32, for the per-pixel maths.
struct Geometry {
    fx: f32,
    fy: f32,
    inv_fx: f32,
    inv_fy: f32,
    cx: f32,
    cy: f32,
}

/// Marks with −1 the pixels of one row that the second viewpoint cannot see (0 elsewhere).
///
/// A point of depth z at column u appears at u − s·f·B/z from the second viewpoint (s its
/// side): it is hidden when a point on its far side (in the direction the second viewpoint
/// lies) lands at or beyond it there, which one scan from that side finds with a running
/// extreme. The occlusion shadow is then exactly the band a real sensor loses behind a near
/// object's edge, f·B·(1/z_near − 1/z_far) pixels wide.
fn shadow_row(row: &[f32], fb: f32, side: f32, out: &mut [f32]) {
    let w = row.len();
    let projected = |x: usize| {
        let z = row[x];
        let shift = if z > 0.0 { fb / z } else { 0.0 };
        x as f32 - side * shift
    };
    if side >= 0.0 {
        let mut lowest = f32::INFINITY;
        for x in (0..w).rev() {
            let p = projected(x);
            out[x] = if row[x] > 0.0 && p >= lowest {
                -1.0
            } else {
                0.0
            };
            lowest = lowest.min(p);
        }
    } else {
        let mut highest = f32::NEG_INFINITY;
        for x in 0..w {
            let p = projected(x);
            out[x] = if row[x] > 0.0 && p <= highest {
                -1.0
            } else {
                0.0
            };
            highest = highest.max(p);
        }
    }
}

/// The depth change per pixel towards the neighbour with the smaller change (no reading on one
/// side: the other; none on either: flat), so a slope is not taken across an edge.
fn smoother_slope(before: f32, z: f32, after: f32) -> f32 {
    let back = if before > 0.0 {
        z - before
    } else {
        f32::INFINITY
    };
    let ahead = if after > 0.0 {
        after - z
    } else {
        f32::INFINITY
    };
    match (back.is_finite(), ahead.is_finite()) {
        (true, true) if back.abs() < ahead.abs() => back,
        (_, true) => ahead,
        (true, false) => back,
        (false, false) => 0.0,
    }
}

/// Depth of a disparity rounded to the sensor's steps; 0 (no reading) for no disparity.
/// `table` is [`depth_of_steps`]; past its end (depths too near to be reported) it divides.
///
/// Rounds by truncating `disparity / step + 0.5` towards zero, which is `floor` for the
/// positive values that give a reading (and 0 steps, no reading, for the rest): `floor` is a
/// library call on the baseline x86-64 target, once per pixel.
#[inline(always)]
fn quantised_depth(table: &[f32], disparity: f32, fb: f32, step: f32) -> f32 {
    let steps = (disparity / step + 0.5) as u32;
    match table.get(steps as usize) {
        Some(&z) => z,
        None => fb / (steps as f32 * step),
    }
}

/// f·B / (n·step) for n = 0, 1, … (0 for n = 0: no disparity, no reading) while it is at least
/// the closest depth the sensor reports (and for at most 2¹⁶ steps): the division per pixel
/// becomes a lookup in a table of a few thousand entries (2 423 for the D435, 697 for the
/// Kinect) holding the very same values.
fn depth_of_steps(p: &DepthParams) -> Vec<f32> {
    let fb = p.focal_px * p.baseline_m;
    let mut table = vec![0.0];
    if p.disparity_step_px <= 0.0 {
        return table;
    }
    while table.len() < 1 << 16 {
        let z = fb / (table.len() as f32 * p.disparity_step_px);
        if z < p.min_range_m {
            break;
        }
        table.push(z);
    }
    table
}

/// Entries of the table of the angle term θ²/(π/2 − θ)² over cos²θ.
const ANGLE_LUT_SIZE: usize = 1024;

fn lut_index(cos2: f32) -> usize {
    ((cos2.clamp(0.0, 1.0) * (ANGLE_LUT_SIZE - 1) as f32 + 0.5) as usize).min(ANGLE_LUT_SIZE - 1)
}

/// θ²/(π/2 − θ)² tabulated over cos²θ, so the fitted model needs no `acos` per pixel.
fn angle_term_lut() -> &'static [f32; ANGLE_LUT_SIZE] {
    static LUT: OnceLock<[f32; ANGLE_LUT_SIZE]> = OnceLock::new();
    LUT.get_or_init(|| {
        let mut lut = [0f32; ANGLE_LUT_SIZE];
        for (i, v) in lut.iter_mut().enumerate() {
            let cos2 = i as f64 / (ANGLE_LUT_SIZE - 1) as f64;
            let theta = cos2.sqrt().acos();
            let g = (std::f64::consts::FRAC_PI_2 - theta).max(1e-3);
            *v = (theta * theta / (g * g)) as f32;
        }
        lut
    })
}

/// Uniform draw in (−half, half).
fn symmetric(rng: &mut ChaCha8Rng, half: f32) -> f32 {
    if half > 0.0 {
        rng.random_range(-half..half)
    } else {
        0.0
    }
}

const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;
/// Salt that separates the colour draws of a frame from its depth draws.
const COLOUR_SALT: u64 = 0x8CB9_2BA7_2F3D_8DD7;

/// SplitMix64's finaliser: a stateless, platform-independent mix of a counter, so a pixel's
/// draws depend on its index and the key only (not on threads or visit order).
#[inline(always)]
fn splitmix(mut h: u64) -> u64 {
    h = h.wrapping_add(GOLDEN);
    h = (h ^ (h >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h = (h ^ (h >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    h ^ (h >> 31)
}

/// Draw number `n` of the stream keyed by `key`: wyrand (Wang Yi's generator, which passes
/// PractRand and BigCrush) evaluated at state `key + n·W0`, so it stays a function of the key and
/// the counter only, like [`splitmix`]. It is the per-pixel hash because it costs one 64×64 →
/// 128-bit multiply where SplitMix64 needs two multiplies and three shift-xors, and the colour
/// pass takes three of it per pixel. Keys are SplitMix64 outputs, so two streams (depth and
/// colour, two frames) start at unrelated points of the 2⁶⁴-long sequence.
#[inline(always)]
fn wyrand(key: u64, n: u64) -> u64 {
    const W0: u64 = 0xA076_1D64_78BD_642F;
    const W1: u64 = 0xE703_7ED1_A0B4_28DB;
    let s = key.wrapping_add(n.wrapping_mul(W0));
    let t = u128::from(s) * u128::from(s ^ W1);
    (t >> 64) as u64 ^ t as u64
}

/// The low 24 bits of `h` as a uniform value in [0, 1).
#[inline(always)]
fn unit24(h: u64) -> f32 {
    (h & 0xFF_FFFF) as f32 * (1.0 / (1u64 << 24) as f32)
}

/// A standard normal draw from the 8 bytes of a hash: their sum (Irwin–Hall of 8 discrete
/// uniforms) standardised. Mean 0 and variance 1 exactly, tails cut at ±4.9σ; one hash and a
/// handful of integer operations, where Box–Muller needs a logarithm, a root and a cosine.
#[inline(always)]
fn normal(h: u64) -> f32 {
    const LANES: u64 = 0x00FF_00FF_00FF_00FF;
    let pairs = (h & LANES) + ((h >> 8) & LANES);
    let sum = (pairs.wrapping_mul(0x0001_0001_0001_0001) >> 48) as f32;
    // 8 bytes: mean 8 × 127.5, variance 8 × (256² − 1) / 12 = 43 690.
    (sum - 1020.0) * (1.0 / 209.021_53)
}

/// Encodes `rgb` as JPEG of quality `q` and decodes it again, as a recorder storing
/// `sensor_msgs/CompressedImage` does.
fn jpeg_round_trip(rgb: &RgbImage, q: u8) -> Result<RgbImage, SensorError> {
    let (width, height) = rgb.dimensions();
    if width == 0 || height == 0 {
        return Ok(rgb.clone());
    }
    let fail = |e: image::ImageError| SensorError::Jpeg {
        width,
        height,
        message: e.to_string(),
    };
    let mut buf = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, q)
        .encode(rgb.as_raw(), width, height, image::ExtendedColorType::Rgb8)
        .map_err(fail)?;
    Ok(
        image::load_from_memory_with_format(&buf, image::ImageFormat::Jpeg)
            .map_err(fail)?
            .to_rgb8(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::standard_scene;
    use crate::render::Renderer;
    use crate::views::default_view;

    const W: u32 = 320;
    const H: u32 = 240;

    fn info(model: SensorModel) -> SensorInfo {
        SensorInfo {
            model,
            jpeg_quality: None,
        }
    }

    /// A frame of `depth(x, y)` metres (0: no reading) and uniform colour `grey` (sRGB).
    fn frame_of(grey: u8, depth: impl Fn(u32, u32) -> f32) -> Frame {
        let rgb = RgbImage::from_pixel(W, H, image::Rgb([grey; 3]));
        let mut d = DepthImage::new(W, H);
        for y in 0..H {
            for x in 0..W {
                d.set(x, y, depth(x, y));
            }
        }
        Frame::new(rgb, d).unwrap()
    }

    fn sensed(model: SensorModel, seed: u64, frame: &Frame) -> Frame {
        let mut out = frame.clone();
        Sensor::new(info(model), seed, 0)
            .unwrap()
            .apply(&default_view(W, H), &mut out, 0)
            .unwrap();
        out
    }

    /// Mean and standard deviation of the valid readings' error, and the valid fraction.
    fn wall_stats(model: SensorModel, z: f32) -> (f64, f64, f64) {
        let out = sensed(model, 7, &frame_of(180, |_, _| z));
        let valid: Vec<f64> = out
            .depth()
            .as_raw()
            .iter()
            .filter(|&&v| v > 0.0)
            .map(|&v| (v - z) as f64)
            .collect();
        let n = valid.len() as f64;
        let mean = valid.iter().sum::<f64>() / n;
        let var = valid.iter().map(|e| (e - mean) * (e - mean)).sum::<f64>() / (n - 1.0);
        (mean, var.sqrt(), n / (W * H) as f64)
    }

    /// σ_z on a flat, frontal, well-lit wall over 76 800 pixels matches the published figures,
    /// worked out by hand: RealSense z²·0.08 / (424·0.05) = 3.77 mm at 1 m and 15.09 mm at 2 m
    /// (×4: the z² law); Kinect 0.0012 + 0.0019·(z − 0.4)² = 1.88 mm at 1 m, 6.06 mm at 2 m
    /// (the angle term adds under 0.03 mm within this field of view).
    #[test]
    fn depth_sigma_on_a_flat_wall_matches_the_published_models() {
        for (model, z, published) in [
            (SensorModel::RealSense, 1.0, 3.774e-3),
            (SensorModel::RealSense, 2.0, 15.094e-3),
            (SensorModel::Kinect, 1.0, 1.884e-3),
            (SensorModel::Kinect, 2.0, 6.064e-3),
        ] {
            let params = SensorParams::of(model).unwrap();
            assert!((params.depth_sigma(z, 0.0) as f64 / published - 1.0).abs() < 1e-3);
            let (mean, sigma, valid) = wall_stats(model, z);
            assert!(valid > 0.99, "{model:?} at {z} m: {valid} valid");
            assert!(
                (sigma / published - 1.0).abs() < 0.06,
                "{model:?} at {z} m: σ {sigma} m, published {published} m"
            );
            assert!(
                mean.abs() < 0.15 * published,
                "{model:?} at {z} m: bias {mean} m"
            );
        }
    }

    /// Readings come in disparity steps: at 2 m the RealSense's representable depths lie
    /// z²/(32·f·B) = 5.9 mm apart, so few distinct values appear however many pixels there are.
    #[test]
    fn depth_is_quantised_in_disparity_steps() {
        let out = sensed(SensorModel::RealSense, 1, &frame_of(180, |_, _| 2.0));
        let fb = 424.0 * 0.05;
        for &v in out.depth().as_raw().iter().filter(|&&v| v > 0.0) {
            let steps = fb / v * 32.0;
            assert!(
                (steps - steps.round()).abs() < 1e-2,
                "{v} m is between steps"
            );
        }
    }

    /// A near block (0.8 m) in front of a wall (1.5 m): the wall loses the band left of the
    /// block that the right imager cannot see, f·B·(1/0.8 − 1/1.5) = 13 px with this view's
    /// f = 448 px; half the pixels along the block's top and bottom edges drop out and 0.3 are
    /// flying pixels between the two depths; the wall away from the block keeps its readings.
    #[test]
    fn invalid_and_flying_pixels_appear_at_depth_discontinuities() {
        let (x0, x1, y0, y1) = (120, 200, 80, 160);
        let near = |x: u32, y: u32| (x0..x1).contains(&x) && (y0..y1).contains(&y);
        let frame = frame_of(180, |x, y| if near(x, y) { 0.8 } else { 1.5 });
        let out = sensed(SensorModel::RealSense, 3, &frame);
        let d = out.depth();
        let fx = default_view(W, H).intrinsics.fx as f32;
        let shadow = fx * 0.05 * (1.0 / 0.8 - 1.0 / 1.5);
        assert!(shadow > 12.0 && shadow < 14.0, "shadow {shadow} px");
        // The whole shadow band (less its edge pixel next to the block) has no reading.
        let band = (x0 - shadow.floor() as u32)..(x0 - 1);
        for y in y0 + 1..y1 - 1 {
            for x in band.clone() {
                assert_eq!(d.get(x, y), 0.0, "shadow pixel ({x}, {y}) has a reading");
            }
        }
        // Right of the block there is no shadow: the wall's pixels one column away read.
        let right = (y0 + 1..y1 - 1).filter(|&y| d.get(x1 + 1, y) > 0.0).count();
        assert!(
            right as f32 > 0.95 * (y1 - y0 - 2) as f32,
            "{right} right of the block"
        );
        // Top and bottom edges: both rows either side of the jump.
        let mut edge = Vec::new();
        for x in x0 + 1..x1 - 1 {
            for y in [y0 - 1, y0, y1 - 1, y1] {
                edge.push(d.get(x, y));
            }
        }
        let n = edge.len() as f32;
        let dropped = edge.iter().filter(|&&v| v == 0.0).count() as f32 / n;
        let flying = edge.iter().filter(|&&v| v > 0.85 && v < 1.4).count() as f32 / n;
        assert!((dropped - 0.5).abs() < 0.1, "edge dropout {dropped}");
        // Flying depths are uniform between 0.8 and 1.5 m: 0.3 · 0.55 / 0.7 = 0.24 of the edge
        // pixels land more than 5 cm from both surfaces.
        assert!((flying - 0.236).abs() < 0.08, "flying pixels {flying}");
        // Away from every edge: readings, and within 6σ of the truth (no flying pixels).
        let mut far = 0;
        let mut total = 0;
        for y in 10..60 {
            for x in 10..310 {
                total += 1;
                let v = d.get(x, y);
                if v > 0.0 {
                    far += 1;
                    assert!((v - 1.5).abs() < 6.0 * 8.5e-3, "({x}, {y}) reads {v}");
                }
            }
        }
        assert!(far as f32 > 0.99 * total as f32, "{far} of {total} read");
    }

    /// Nearer than the minimum and farther than the maximum range, and where nothing was hit,
    /// every pixel has no reading; so does a black wall (too little light returns) and a wall
    /// seen at more than 80° from its normal.
    #[test]
    fn invalid_pixels_out_of_range_on_dark_and_grazing_surfaces() {
        for (model, z) in [
            (SensorModel::RealSense, 0.2),
            (SensorModel::RealSense, 7.0),
            (SensorModel::RealSense, 0.0),
            (SensorModel::Kinect, 0.4),
            (SensorModel::Kinect, 5.0),
        ] {
            let out = sensed(model, 0, &frame_of(180, |_, _| z));
            let read = out.depth().as_raw().iter().filter(|&&v| v > 0.0).count();
            assert_eq!(read, 0, "{model:?} at {z} m: {read} readings");
        }
        let out = sensed(SensorModel::RealSense, 0, &frame_of(0, |_, _| 1.0));
        assert!(out.depth().as_raw().iter().all(|&v| v == 0.0));

        // A plane through (0, 0, 3 m) tilted by `tilt` about the camera's y axis; the left
        // half of the image, where it lies in range.
        let camera = default_view(W, H);
        let k = camera.intrinsics;
        let plane = |tilt: f32| {
            let (s, c) = tilt.to_radians().sin_cos();
            move |x: u32, _y: u32| {
                let a = (x as f32 + 0.5 - k.cx as f32) / k.fx as f32;
                let z = 3.0 * c / (c - a * s);
                if z > 0.0 && z < 5.0 { z } else { 0.0 }
            }
        };
        let read_fraction = |tilt: f32| {
            let frame = frame_of(180, plane(tilt));
            let out = sensed(SensorModel::RealSense, 0, &frame);
            let (mut read, mut total) = (0, 0);
            for y in 0..H {
                for x in 0..W {
                    let a = (x as f32 + 0.5 - k.cx as f32) / k.fx as f32;
                    if (-0.1..-0.02).contains(&a) {
                        total += 1;
                        read += usize::from(out.depth().get(x, y) > 0.0);
                    }
                }
            }
            read as f32 / total as f32
        };
        // At 88° tilt the rays there meet the plane at 82°–88° from its normal.
        assert!(read_fraction(88.0) < 0.01);
        assert!(read_fraction(30.0) > 0.99);
    }

    /// Colour noise on a uniform mid-grey (linear 0.5) with every other colour effect off: shot
    /// and read noise of √(0.5·1000 + 3²) / 1000 = 0.0226 in linear units.
    #[test]
    fn colour_noise_matches_shot_and_read_noise() {
        let mut params = SensorParams::realsense_d435();
        params.colour = ColourParams {
            full_well_e: 1000.0,
            read_noise_e: 3.0,
            exposure_stops: 0.0,
            white_balance: 0.0,
            vignetting: 0.0,
            blur_px: 0.0,
        };
        let decode = srgb_decode_lut();
        let grey = (0..=255u8)
            .min_by(|&a, &b| {
                let da = (decode[a as usize] - 0.5).abs();
                let db = (decode[b as usize] - 0.5).abs();
                da.total_cmp(&db)
            })
            .unwrap();
        let mut frame = frame_of(grey, |_, _| 1.0);
        Sensor::with_params(info(SensorModel::RealSense), Some(params), 5, 0)
            .unwrap()
            .apply(&default_view(W, H), &mut frame, 0)
            .unwrap();
        let values: Vec<f64> = frame
            .rgb()
            .as_raw()
            .iter()
            .map(|&b| decode[b as usize] as f64)
            .collect();
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let sd = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
        let expected = (0.5f64 * 1000.0 + 9.0).sqrt() / 1000.0;
        assert!(
            (sd / expected - 1.0).abs() < 0.05,
            "σ {sd}, expected {expected}"
        );
        assert!(
            (mean - decode[grey as usize] as f64).abs() < 2e-3,
            "mean {mean}"
        );
    }

    fn rendered(w: u32, h: u32) -> (Camera, Frame) {
        let (colliders, looks) = standard_scene();
        let camera = default_view(w, h);
        (
            camera,
            Renderer::default()
                .render(&camera, &colliders, &looks)
                .frame,
        )
    }

    #[test]
    fn ideal_leaves_frames_bit_identical() {
        let (camera, clean) = rendered(160, 120);
        let mut frame = clean.clone();
        let mut sensor = Sensor::new(info(SensorModel::Ideal), 9, 0).unwrap();
        for index in 0..3 {
            sensor.apply(&camera, &mut frame, index).unwrap();
        }
        assert_eq!(frame.rgb().as_raw(), clean.rgb().as_raw());
        let bits = |f: &Frame| {
            f.depth()
                .as_raw()
                .iter()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&frame), bits(&clean));
    }

    /// The same seed, view and frame give the same images; another seed, view or frame other
    /// noise, on most pixels.
    #[test]
    fn output_is_a_function_of_seed_view_and_frame() {
        let (camera, clean) = rendered(160, 120);
        for model in [SensorModel::RealSense, SensorModel::Kinect] {
            let run = |seed, view, index| {
                let mut f = clean.clone();
                Sensor::new(info(model), seed, view)
                    .unwrap()
                    .apply(&camera, &mut f, index)
                    .unwrap();
                f
            };
            let base = run(1, 0, 4);
            let again = run(1, 0, 4);
            assert_eq!(base.rgb().as_raw(), again.rgb().as_raw());
            assert_eq!(base.depth().as_raw(), again.depth().as_raw());
            for other in [run(2, 0, 4), run(1, 1, 4), run(1, 0, 5)] {
                let differ = |a: &[u8], b: &[u8]| a.iter().zip(b).filter(|(x, y)| x != y).count();
                let rgb = differ(base.rgb().as_raw(), other.rgb().as_raw());
                assert!(
                    rgb > base.rgb().as_raw().len() / 2,
                    "{model:?}: {rgb} bytes differ"
                );
                let depth = base
                    .depth()
                    .as_raw()
                    .iter()
                    .zip(other.depth().as_raw())
                    .filter(|(x, y)| x != y)
                    .count();
                assert!(depth > 160 * 120 / 4, "{model:?}: {depth} depths differ");
            }
        }
    }

    /// The table of step depths gives what the division gives, for every step count it holds
    /// and past its end; it holds 0 steps and every step count whose depth is in range:
    /// 21.2 / (0.28 · 1/32) = 2 422.9 for the D435 (1..=2 422), 43.5 / (0.5 · 1/8) = 696 for the
    /// Kinect (1..=696, the last exactly at 0.5 m).
    #[test]
    fn depth_step_table_gives_the_divided_depths() {
        for (model, len) in [(SensorModel::RealSense, 2423), (SensorModel::Kinect, 697)] {
            let p = SensorParams::of(model).unwrap().depth;
            let table = depth_of_steps(&p);
            assert_eq!(table.len(), len, "{model:?}");
            let (fb, step) = (p.focal_px * p.baseline_m, p.disparity_step_px);
            assert_eq!(quantised_depth(&table, 0.2 * step, fb, step), 0.0);
            for n in 1..len as u32 + 100 {
                let z = quantised_depth(&table, (n as f32 + 0.2) * step, fb, step);
                assert_eq!(z, fb / (n as f32 * step), "{model:?} {n}");
                assert_eq!(z >= p.min_range_m, (n as usize) < len, "{model:?} {n}");
            }
        }
    }

    #[test]
    fn jpeg_quality_out_of_range_is_an_error() {
        for q in [0u8, 101, 255] {
            let info = SensorInfo {
                model: SensorModel::Ideal,
                jpeg_quality: Some(q),
            };
            let err = Sensor::new(info, 0, 0).unwrap_err();
            assert!(
                matches!(err, SensorError::JpegQuality(v) if v == q),
                "{err}"
            );
            assert!(err.to_string().contains("1..=100"), "{err}");
        }
    }

    /// The JPEG round trip changes the colour a little (more at low quality) and leaves the
    /// depth alone.
    #[test]
    fn jpeg_round_trip_is_lossy_on_colour_only() {
        let (camera, clean) = rendered(160, 120);
        let error = |q: u8| {
            let mut f = clean.clone();
            let info = SensorInfo {
                model: SensorModel::Ideal,
                jpeg_quality: Some(q),
            };
            Sensor::new(info, 0, 0)
                .unwrap()
                .apply(&camera, &mut f, 0)
                .unwrap();
            assert_eq!(f.depth().as_raw(), clean.depth().as_raw());
            let raw = clean.rgb().as_raw();
            let sum: f64 = f
                .rgb()
                .as_raw()
                .iter()
                .zip(raw)
                .map(|(&a, &b)| (a as f64 - b as f64).abs())
                .sum();
            sum / raw.len() as f64
        };
        let (fine, coarse) = (error(95), error(20));
        assert!(fine > 0.0 && fine < 3.0, "q95: mean error {fine}");
        assert!(coarse > fine, "q20 {coarse} vs q95 {fine}");
    }
}
