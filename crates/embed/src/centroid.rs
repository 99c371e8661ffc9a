//! 3D object centroids from a visible mask and the depth image.
//!
//! The paper takes "the centroid of the X, Y, Z point cloud" of each object's box. Masks from a
//! detector (and even ground-truth masks after resizing) bleed over the object's silhouette, and
//! an edge pixel that hits the table or the wall behind lands centimetres away from the object,
//! so a plain mean is biased towards the background. We therefore (1) drop pixels without a
//! depth reading, (2) gate the remaining depths around their median (`max_depth_deviation_m`),
//! and (3) summarise the back-projected points with a per-axis median or a trimmed mean.

use crate::error::{EmbedError, Result};
use crate::positive;
use dreamitate_core::{BBox, Camera, DepthImage, Mask};
use serde::{Deserialize, Serialize};

/// Which frame the centroids are expressed in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum CentroidFrame {
    /// The camera's own frame (x right, y down, z forward): needs no extrinsics, the paper's
    /// choice.
    Camera,
    /// The world frame through the camera's `world_from_camera` pose: offsets then mean the
    /// same thing in every view, which is what lets several cameras share one state.
    #[default]
    World,
}

/// How the gated point cloud is summarised.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum CentroidEstimator {
    /// Per-axis median: ignores up to half the points being wrong.
    Median,
    /// Per-axis mean after dropping `trim` of the points at each end (0 ≤ trim < 0.5).
    TrimmedMean { trim: f64 },
    /// Per-axis midpoint between the `trim` and `1 − trim` quantiles: the centre of the
    /// visible points' box. In the world frame this recovers the centre of a resting object
    /// whose top and sides are in view (a camera above the table sees the whole top face, which
    /// spans the object's x–y extent, and the sides down to the table), where the mean of the
    /// visible surface sits in front of and above the centre by about half the object's size.
    BoxCentre { trim: f64 },
    /// The authors' choice: the ray through the centre of the *amodal* box, at the median
    /// visible depth (plus `surface_offset_m` along the ray). The amodal box still spans the
    /// whole object when an occluder hides part of it, so this degrades least under occlusion;
    /// without an amodal box it falls back to [`CentroidEstimator::BoxCentre`].
    AmodalRay,
}

/// Centroid settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CentroidConfig {
    pub frame: CentroidFrame,
    pub estimator: CentroidEstimator,
    /// Pixels whose depth differs from the mask's median depth by more than this are treated as
    /// background hits. Tabletop objects are a few centimetres deep, so 5 cm keeps the whole
    /// object and drops the table behind a silhouette edge.
    pub max_depth_deviation_m: f64,
    /// Moves the surface centroid this far further along the viewing ray. A camera sees only
    /// the near surface, so the point-cloud centroid lies in front of the object's centre by
    /// roughly its radius; set this to about half the object size to estimate the centre.
    /// Used by [`PushBack::Fixed`].
    pub surface_offset_m: f64,
    /// How far behind the visible surface the centre is taken to be. A saved configuration
    /// without this field predates the choice and meant [`PushBack::Fixed`].
    #[serde(default = "fixed")]
    pub push_back: PushBack,
    /// Fewer valid pixels than this counts as "no estimate" (a sliver of a mask is noise).
    pub min_pixels: usize,
    /// With a margin (metres): before [`CentroidEstimator::AmodalRay`] reads the amodal box,
    /// each of its sides that lies beyond the visible mask where the mask borders something
    /// farther than the object by more than the margin is brought in to the mask's edge
    /// (see [`tighten_open_sides`]). An object is hidden only by what lies in front of it, so
    /// where the depth behind the mask's edge falls away nothing hides it and the amodal box
    /// has no reason to extend past what is seen. A detector's box of an unoccluded cube on a
    /// photographed table is a few pixels too large (Block-on-Block's placed cube in the
    /// textured room: 17 × 21 px against 15 × 18 seen), which the upright box turns into a
    /// centroid 8 mm too deep. `None` (the default) reads the box as it is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub open_side_margin_m: Option<f64>,
}

fn fixed() -> PushBack {
    PushBack::Fixed
}

impl Default for CentroidConfig {
    fn default() -> Self {
        Self {
            frame: CentroidFrame::World,
            // Measured on simulated block-on-block (5 cm cubes, 3 episodes × 3 views × 101
            // frames, ground-truth masks): median error 3.7 mm over all objects, 3.2 mm for
            // partly occluded and 3.6 mm for held cubes, where the box centre has 1.7 mm for
            // unoccluded but 12–28 mm for occluded ones and the surface mean 17–22 mm.
            estimator: CentroidEstimator::AmodalRay,
            max_depth_deviation_m: 0.05,
            surface_offset_m: 0.02,
            // Measured on 36 simulated demonstrations (robot and hand, the three tasks, 3 views,
            // ground-truth masks), median error against the volume centre, resting objects at
            // least 90 % visible: cubes 2.9-3.5 mm, ring 3.4, tower 3.6 (fixed 2 cm: 22 mm),
            // bowl 3.6 (fixed: 40 mm; 5.2 mm at 40-60 % visible); held 2.8-4.2 mm.
            // With a 5-label detector's masks: tower 25 → 9-12 mm, held ring 10-22 → 6-7 mm;
            // held cubes 40-60 % visible 14-16 → 15-17 mm (before the height cut on the front:
            // 36-44, the mask bleeds onto the gripper); resting cubes 0.4-2.6 mm worse than the
            // fixed 2 cm (the upright box's extent follows the detector's box).
            push_back: PushBack::AUTO,
            min_pixels: 4,
            open_side_margin_m: None,
        }
    }
}

impl CentroidConfig {
    pub fn validate(&self) -> Result<()> {
        if let CentroidEstimator::TrimmedMean { trim } | CentroidEstimator::BoxCentre { trim } =
            self.estimator
            && !(0.0..0.5).contains(&trim)
        {
            return Err(EmbedError::Config(format!(
                "trimmed-mean fraction must be in [0, 0.5), got {trim}"
            )));
        }
        if let Some(m) = self.open_side_margin_m
            && !positive(m)
        {
            return Err(EmbedError::Config(format!(
                "open_side_margin_m must be > 0, got {m}"
            )));
        }
        if !positive(self.max_depth_deviation_m) || !self.surface_offset_m.is_finite() {
            return Err(EmbedError::Config(
                "max_depth_deviation_m must be > 0 and surface_offset_m finite".into(),
            ));
        }
        match self.push_back {
            PushBack::WidthFraction { fraction: q }
            | PushBack::UprightBox { near_quantile: q }
            | PushBack::Auto {
                near_quantile: q, ..
            }
            | PushBack::Auto { narrow_top: q, .. }
                if !(0.0..1.0).contains(&q) =>
            {
                Err(EmbedError::Config(format!(
                    "push-back fraction or quantile must be in [0, 1), got {q}"
                )))
            }
            _ => Ok(()),
        }
    }

    /// The depth (along the optical axis) of the object's centre on the ray `ray` (camera
    /// frame, any length), from the gated visible depths `kept` (sorted ascending, median
    /// `med`) and the object's image box `w_px` × `h_px`.
    fn centre_depth(
        &self,
        kept: &[f64],
        med: f64,
        [w_px, h_px]: [f64; 2],
        ray: [f64; 3],
        camera: &Camera,
    ) -> f64 {
        let k = camera.intrinsics;
        let n = (ray[0] * ray[0] + ray[1] * ray[1] + ray[2] * ray[2]).sqrt();
        // Metres along the ray per metre of depth.
        let along = n / ray[2].abs().max(1e-9);
        match self.push_back {
            PushBack::Fixed => med + self.surface_offset_m / along,
            PushBack::WidthFraction { fraction } => med + fraction * w_px * med / k.fx / along,
            PushBack::MidHeight | PushBack::TopCentre => {
                kept[0] + 0.5 * upright_extent_m(med, [w_px, h_px], ray, camera) / along
            }
            PushBack::UprightBox { near_quantile } | PushBack::Auto { near_quantile, .. } => {
                let last = kept.len() - 1;
                let near = kept[((last as f64) * near_quantile).round() as usize];
                near + 0.5 * upright_extent_m(med, [w_px, h_px], ray, camera) / along
            }
        }
    }

    /// The depth gate around the median visible depth: [`Self::max_depth_deviation_m`], or
    /// with [`PushBack::UprightBox`] at least the object's own depth extent, so that the front
    /// and back of an object larger than the gate (a bowl) are not cut off.
    fn depth_gate_m(&self, med: f64, box_px: [f64; 2], ray: [f64; 3], camera: &Camera) -> f64 {
        match self.push_back {
            PushBack::UprightBox { .. }
            | PushBack::MidHeight
            | PushBack::TopCentre
            | PushBack::Auto { .. } => {
                let n = (ray[0] * ray[0] + ray[1] * ray[1] + ray[2] * ray[2]).sqrt();
                let along = n / ray[2].abs().max(1e-9);
                let extent = upright_extent_m(med, box_px, ray, camera) / along;
                self.max_depth_deviation_m.max(extent)
            }
            _ => self.max_depth_deviation_m,
        }
    }
}

/// Depth extent along the ray `ray` (camera frame) of an upright object whose image box is
/// `w_px` × `h_px` at depth `med`, taking it as deep as it is wide.
fn upright_extent_m(med: f64, box_px: [f64; 2], ray: [f64; 3], camera: &Camera) -> f64 {
    upright_box_m(med, box_px, ray, camera).0
}

/// The upright bounding box that [`upright_extent_m`] assumes: its depth extent along the ray
/// and its height.
fn upright_box_m(med: f64, [w_px, h_px]: [f64; 2], ray: [f64; 3], camera: &Camera) -> (f64, f64) {
    let k = camera.intrinsics;
    let n = (ray[0] * ray[0] + ray[1] * ray[1] + ray[2] * ray[2]).sqrt();
    // The ray's elevation below the world horizontal (world z is up).
    let o = camera.pose.transform_point([0.0; 3]);
    let t = camera
        .pose
        .transform_point([ray[0] / n, ray[1] / n, ray[2] / n]);
    let sin_elevation = (o[2] - t[2]).clamp(-1.0, 1.0);
    let (sin, cos) = (sin_elevation.abs(), (1.0 - sin_elevation.powi(2)).sqrt());
    // An upright object's bounding box, as deep as it is wide (W) and H tall, seen at that
    // elevation spans W·sin + H·cos across the image's vertical and W·cos + H·sin along the
    // ray: the first gives H, the second the depth extent.
    let width = w_px * med / k.fx;
    let image_height = h_px * med / k.fy;
    let height = ((image_height - width * sin) / cos.max(0.2)).max(0.0);
    (width * cos + height * sin, height)
}

/// How far above the object's top (its lowest visible point plus the upright box's height)
/// a visible point may lie and still count as the object's: about two pixels at the working
/// distance (8 mm each at 1 m for the 160 × 120 simulated views), for the sampling of the top
/// and a held object's tilt. 1 cm cut the bleed slightly better (held cubes with a detector's
/// masks 16.6 mm where 2 cm gives 17.7) but also cut true points of held objects with
/// ground-truth masks (held ring 2.9 → 3.2 mm), enough to cost imitate's held-out test 2 of
/// its 10 successes.
const ABOVE_TOP_MARGIN_M: f64 = 0.02;

/// Which of the world points `points` (non-empty) can belong to the object: those no higher
/// than its lowest one plus the height of the upright box its image box `box_px` implies at
/// depth `med` (plus [`ABOVE_TOP_MARGIN_M`]). A detector's mask of a held object bleeds onto
/// the gripper above it, which is nearer to an elevated camera than the object's front: the
/// nearest visible depth then lies on the gripper (held cubes: 3-4 cm too near) and its
/// points make the top slab look narrow (the gripper's fingers). The bleed sits above the
/// object, so its height gives it away; an occluder hides the bottom, which only lowers the
/// cut (it never raises it above the top).
fn within_height(
    points: &[[f64; 3]],
    med: f64,
    box_px: [f64; 2],
    ray: [f64; 3],
    camera: &Camera,
) -> Vec<bool> {
    let lowest = points.iter().map(|p| p[2]).fold(f64::INFINITY, f64::min);
    let (_, height) = upright_box_m(med, box_px, ray, camera);
    let cut = lowest + height + ABOVE_TOP_MARGIN_M;
    points.iter().map(|p| p[2] <= cut).collect()
}

/// Thickness of the top slab of visible points whose horizontal box gives
/// [`PushBack::TopCentre`]'s table-plane position.
const TOP_SLAB_M: f64 = 0.01;

/// Midpoint of the table-plane (world x, y) extent of the points within [`TOP_SLAB_M`] of the
/// highest (non-empty `points`), and the larger of that extent's two sides.
fn top_slab(points: &[[f64; 3]]) -> ([f64; 2], f64) {
    let top = points
        .iter()
        .map(|p| p[2])
        .fold(f64::NEG_INFINITY, f64::max);
    let mut c = [0.0; 2];
    let mut side: f64 = 0.0;
    for (a, c) in c.iter_mut().enumerate() {
        let slab = points.iter().filter(|p| p[2] >= top - TOP_SLAB_M);
        let (lo, hi) = slab.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p[a]), hi.max(p[a]))
        });
        *c = 0.5 * (lo + hi);
        side = side.max(hi - lo);
    }
    (c, side)
}

/// The depth at which the ray `ray` (camera frame) reaches the height midway between the
/// object's top and bottom (world z): the top is the highest gated visible point, the bottom
/// the lowest, or the top less the upright box's height where that is lower (an occluder
/// standing in front hides the bottom, not the top). `None` where the ray runs too flat for a
/// height to fix a depth.
fn mid_height_depth(
    points_z: &[f64],
    med: f64,
    box_px: [f64; 2],
    ray: [f64; 3],
    camera: &Camera,
) -> Option<f64> {
    let top = points_z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let lowest = points_z.iter().copied().fold(f64::INFINITY, f64::min);
    let (_, height) = upright_box_m(med, box_px, ray, camera);
    let middle = 0.5 * (top + lowest.min(top - height));
    let o = camera.pose.transform_point([0.0; 3]);
    let p = camera.pose.transform_point(ray);
    let n = (0..3).map(|a| (p[a] - o[a]).powi(2)).sum::<f64>().sqrt();
    // `p` lies at depth 1, so the ray parameter is the depth.
    let dz = p[2] - o[2];
    (dz < -0.2 * n && middle.is_finite()).then(|| (middle - o[2]) / dz)
}

/// How far behind the visible surface an object's centre is taken to be. A camera sees only the
/// near surface, so the visible depths lie in front of the centre by an amount that grows with
/// the object: one fixed distance is about half a 5 cm cube but not of a 12 cm bowl, whose
/// visible depths (inside walls, floor) do not even start at its front.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum PushBack {
    /// The median visible depth plus [`CentroidConfig::surface_offset_m`] along the ray.
    Fixed,
    /// The median visible depth plus `fraction` of the object's metric width (its image box's
    /// width at that depth) along the ray: for objects as deep as they are wide.
    WidthFraction { fraction: f64 },
    /// The nearest visible depth (its `near_quantile`, against stray pixels) plus half the depth
    /// extent along the ray of an upright box as deep as the object is wide and as tall as its
    /// image box implies at the ray's elevation: the centre of the object's bounding volume,
    /// whatever its visible surface looks like inside.
    UprightBox { near_quantile: f64 },
    /// For the amodal ray: the point where the ray reaches the height midway between the
    /// object's top and bottom (see `mid_height_depth`), for an object standing upright: a
    /// tower's nearest visible point is its pole's top, far behind its bounding box's front,
    /// but its top and base still fix its middle. Falls back to
    /// `UprightBox { near_quantile: 0 }` where the ray runs too flat, and is that for the other
    /// estimators.
    MidHeight,
    /// [`PushBack::MidHeight`]'s height, but the table-plane position from the top of the
    /// object (the midpoint of the horizontal extent of the visible points within 1 cm of the
    /// highest): an upright object's top (a cube's top face, a bowl's rim, a tower's pole) is
    /// centred on its axis where the image box of a tall object on a wide base is not. Wrong
    /// where something covers the top (a held object under the gripper).
    TopCentre,
    /// Chosen per object from what the frame shows: [`PushBack::TopCentre`] where the top of
    /// the object is much narrower than the object (the visible points within 1 cm of the
    /// highest span less than `narrow_top` of its metric width, i.e. of its image box's width
    /// at the median visible depth: a tower's pole is 0.24 of its base, a cube's, ring's or
    /// bowl's top nearly its whole width), else `UprightBox { near_quantile }`. The ray-based upright box is right for
    /// objects that fill their bounding box (cubes, rings, bowls) and does not need their top
    /// (a held object's top is under the gripper, where the top slab is a side and
    /// `TopCentre` is 15-20 mm off); only a narrow top on a wide base defeats the ray (its
    /// nearest visible point lies far behind the bounding box's front, and the box's centre
    /// ray passes beside the axis), and there the top is the object's axis.
    ///
    /// `TopCentre` is also taken for a container seen into (median visible depth behind the
    /// upright box's centre: a bowl). Unlike the plain variants, the front and the narrow-top
    /// test use only the visible points no higher than the object can reach (`within_height`:
    /// a detector's mask bleeding onto the gripper above a held object).
    Auto { near_quantile: f64, narrow_top: f64 },
}

impl Default for PushBack {
    fn default() -> Self {
        Self::AUTO
    }
}

impl PushBack {
    /// The default automatic choice (see [`CentroidConfig::default`] for what it measures).
    ///
    /// `narrow_top` 0.3: with ground-truth masks the tower's median error is 27 mm at 0.2 and
    /// 3.5 mm from 0.25 up (its top is about 0.24 of its base); with a detector's masks, which bleed
    /// onto the gripper and the background, 0.5 also took the top of held cubes (24 mm, where
    /// 0.3 gives 12 mm) and of rings (47 mm, 0.3: 9 mm). `near_quantile` 0: 0.05 already
    /// doubles the cubes' error with ground-truth masks (3 → 6-7 mm) and never helps the
    /// detector's.
    pub const AUTO: PushBack = PushBack::Auto {
        near_quantile: 0.0,
        narrow_top: 0.3,
    };
}

/// The 3D centroid of the masked object, or `Ok(None)` when fewer than `min_pixels` mask pixels
/// have a usable depth (an object hidden behind another, or out of the depth range). `amodal`
/// is the object's amodal box, used by [`CentroidEstimator::AmodalRay`].
pub fn centroid(
    mask: &Mask,
    amodal: Option<&BBox>,
    depth: &DepthImage,
    camera: &Camera,
    config: &CentroidConfig,
) -> Result<Option<[f64; 3]>> {
    if (mask.width(), mask.height()) != (depth.width(), depth.height()) {
        return Err(EmbedError::Size(format!(
            "mask is {}x{} but depth is {}x{}",
            mask.width(),
            mask.height(),
            depth.width(),
            depth.height()
        )));
    }
    let k = camera.intrinsics;
    if (k.width, k.height) != (depth.width(), depth.height()) {
        return Err(EmbedError::Size(format!(
            "camera is {}x{} but depth is {}x{}",
            k.width,
            k.height,
            depth.width(),
            depth.height()
        )));
    }
    let samples: Vec<(u32, u32, f64)> = mask
        .pixels()
        .filter_map(|(x, y)| {
            let d = depth.get(x, y) as f64;
            (d.is_finite() && d > 0.0).then_some((x, y, d))
        })
        .collect();
    if samples.len() < config.min_pixels.max(1) {
        return Ok(None);
    }
    let mut depths: Vec<f64> = samples.iter().map(|s| s.2).collect();
    let med = median(&mut depths);
    let tightened = match (config.open_side_margin_m, amodal) {
        (Some(margin), Some(b)) if b.is_finite() && !b.is_empty() => {
            Some(tighten_open_sides(mask, b, depth, margin))
        }
        _ => None,
    };
    let amodal = tightened.as_ref().or(amodal);
    if let (CentroidEstimator::AmodalRay, Some(b)) = (config.estimator, amodal)
        && b.is_finite()
        && !b.is_empty()
    {
        let [u, v] = b.centre();
        let ray = k.back_project(u as f64, v as f64, 1.0);
        let box_px = [b.w as f64, b.h as f64];
        let gate = config.depth_gate_m(med, box_px, ray, camera);
        let gated: Vec<(u32, u32, f64)> = samples
            .iter()
            .copied()
            .filter(|s| (s.2 - med).abs() <= gate)
            .collect();
        let points: Vec<[f64; 3]> = gated
            .iter()
            .map(|&(x, y, d)| camera.back_project_world(x as f64 + 0.5, y as f64 + 0.5, d))
            .collect();
        // `Auto` judges the front and the top only from the points that can belong to the
        // object (see `within_height`); the others use every gated point.
        let auto = matches!(config.push_back, PushBack::Auto { .. });
        let own = within_height(&points, med, box_px, ray, camera);
        let mut kept: Vec<f64> = gated
            .iter()
            .zip(&own)
            .filter(|(_, own)| !auto || **own)
            .map(|(s, _)| s.2)
            .collect();
        kept.sort_by(f64::total_cmp);
        if kept.len() < config.min_pixels.max(1) {
            return Ok(None);
        }
        let mut d = config.centre_depth(&kept, med, box_px, ray, camera);
        let mut top_centre = None;
        if let PushBack::MidHeight | PushBack::TopCentre | PushBack::Auto { .. } = config.push_back
        {
            let owned: Vec<[f64; 3]> = points
                .iter()
                .zip(&own)
                .filter(|(_, own)| !auto || **own)
                .map(|(p, _)| *p)
                .collect();
            // Whether the top is narrow from the object's own points (the gripper's fingers
            // above a held cube look like a narrow top); where it is, its centre from every
            // gated point, since the height cut can fall below a tall object's top and the
            // slab under a cut is a side, not the top.
            let (_, side) = top_slab(&owned);
            let (top, _) = top_slab(&points);
            let use_top = match config.push_back {
                PushBack::TopCentre => true,
                // A container seen into (a bowl: its floor and far wall) is the one shape whose
                // median visible depth lies behind the upright box's centre, where a solid
                // object shows only its near half. Its rim is a circle around its axis whose
                // front is often hidden (the panels), so the rim's top gives its centre where
                // the nearest visible depth does not (bowl, ground truth: 6.3 → 3.6 mm).
                PushBack::Auto { narrow_top, .. } => {
                    side < narrow_top * box_px[0] * med / k.fx || med > d
                }
                _ => false,
            };
            // The height from every gated point: a tower's pole can rise above the height its
            // image box implies, and a wrong top height moves the centre along the ray.
            let z: Vec<f64> = points.iter().map(|p| p[2]).collect();
            if (use_top || config.push_back == PushBack::MidHeight)
                && let Some(mid) = mid_height_depth(&z, med, box_px, ray, camera)
            {
                d = mid;
                if use_top {
                    top_centre = Some(top);
                }
            }
        }
        let mut p = camera.back_project_world(u as f64, v as f64, d);
        if let Some([x, y]) = top_centre {
            (p[0], p[1]) = (x, y);
        }
        return Ok(Some(match config.frame {
            CentroidFrame::Camera => camera.pose.inverse().transform_point(p),
            CentroidFrame::World => p,
        }));
    }
    let kept: Vec<(u32, u32, f64)> = samples
        .into_iter()
        .filter(|s| (s.2 - med).abs() <= config.max_depth_deviation_m)
        .collect();
    if kept.len() < config.min_pixels.max(1) {
        return Ok(None);
    }
    // The object's image box: the amodal box where there is one, else the kept pixels'.
    let (box_px, centre_px) = match amodal {
        Some(b) if b.is_finite() && !b.is_empty() => ([b.w as f64, b.h as f64], b.centre()),
        _ => {
            let span = |a: fn(&(u32, u32, f64)) -> u32| {
                let lo = kept.iter().map(a).min().unwrap_or(0);
                let hi = kept.iter().map(a).max().unwrap_or(0);
                (lo as f32, (hi + 1 - lo) as f32)
            };
            let ((x0, w), (y0, h)) = (span(|s| s.0), span(|s| s.1));
            ([w as f64, h as f64], [x0 + w / 2.0, y0 + h / 2.0])
        }
    };
    let mut kept_depths: Vec<f64> = kept.iter().map(|s| s.2).collect();
    kept_depths.sort_by(f64::total_cmp);
    let ray = k.back_project(centre_px[0] as f64, centre_px[1] as f64, 1.0);
    // Every point moves along its own ray by as much as the centre's ray moves from the median
    // visible depth to the centre's depth.
    let along = (ray[0] * ray[0] + ray[1] * ray[1] + ray[2] * ray[2]).sqrt();
    let push = (config.centre_depth(&kept_depths, med, box_px, ray, camera) - med) * along;
    // Each kept pixel's point, pushed along its viewing ray, in the output frame.
    let mut points: [Vec<f64>; 3] = Default::default();
    for &(x, y, d) in &kept {
        let mut p = k.back_project(x as f64 + 0.5, y as f64 + 0.5, d);
        if push != 0.0 {
            let n = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            for v in &mut p {
                *v += *v / n * push;
            }
        }
        if config.frame == CentroidFrame::World {
            p = camera.pose.transform_point(p);
        }
        for a in 0..3 {
            points[a].push(p[a]);
        }
    }
    let mut c = [0.0; 3];
    for a in 0..3 {
        c[a] = match config.estimator {
            CentroidEstimator::Median => median(&mut points[a]),
            CentroidEstimator::TrimmedMean { trim } => trimmed_mean(&mut points[a], trim),
            CentroidEstimator::BoxCentre { trim } => box_centre(&mut points[a], trim),
            CentroidEstimator::AmodalRay => box_centre(&mut points[a], 0.0),
        };
    }
    Ok(Some(c))
}

/// The margin [`CentroidConfig::open_side_margin_m`] takes where the pipeline turns it on (a
/// detector in a textured room): a 5 cm cube's edge stands 3-10 cm in front of the table or
/// wall behind it in the simulated views, while its own faces change depth by under 1 cm a
/// pixel, so 1.5 cm tells the two apart.
pub const OPEN_SIDE_MARGIN_M: f64 = 0.015;

/// How far past the mask's last pixel of a row or column [`tighten_open_sides`] looks for the
/// object's continuation (a detector's mask, predicted at half resolution, can stop a pixel
/// short of the object's edge) and then for what lies behind it.
const OPEN_SIDE_REACH_PX: i64 = 2;
/// Share of a side's rows (or columns) that must look past the object onto something farther
/// for the side to count as open: a few rows meeting an occluder (a finger beside a held cube)
/// keep the side closed.
const OPEN_SIDE_SHARE: f64 = 0.9;

/// `amodal` with each side that the visible mask shows unoccluded brought in to the mask's
/// edge: for the left side, every row of the mask is followed from its leftmost pixel outward
/// over up to [`OPEN_SIDE_REACH_PX`] pixels whose depth stays within `margin` of that pixel's
/// (the object continuing past a short mask), and the pixel beyond is looked at. Where it lies
/// farther than the object by more than `margin` (or has no depth, or is off the image) the
/// row ends at the reached pixel; where it is still at the object's depth below the object in
/// the image, a surface the object stands on, the column ends at the mask's own pixel; where
/// it is nearer (an occluder), or at the object's depth on another side (something standing
/// on it), the line may hide more of the object. A side whose rows end in at least
/// [`OPEN_SIDE_SHARE`] of the cases without an occluder is open, and a box side beyond its
/// outermost row end moves in to it; a side the mask meets at an occluder keeps the box's
/// side. Sides only move inwards, and never past the
/// box's centre line on their axis' other side, so an occluded object keeps its amodal extent.
pub fn tighten_open_sides(mask: &Mask, amodal: &BBox, depth: &DepthImage, margin: f64) -> BBox {
    let (w, h) = (mask.width() as i64, mask.height() as i64);
    let d = |x: i64, y: i64| -> Option<f64> {
        if x < 0 || y < 0 || x >= w || y >= h {
            return None;
        }
        let v = depth.get(x as u32, y as u32) as f64;
        (v.is_finite() && v > 0.0).then_some(v)
    };
    let on = |x: i64, y: i64| x >= 0 && y >= 0 && x < w && y < h && mask.get(x as u32, y as u32);
    // For a side scanned along lines `line` (rows for left/right, columns for top/bottom) in
    // direction `step` across them: the reached edge per line where the line looks past the
    // object, or None for the side where too few lines do.
    let side = |horizontal: bool, outward: i64| -> Option<i64> {
        let (lines, across) = if horizontal { (h, w) } else { (w, h) };
        let at = |line: i64, c: i64| if horizontal { (c, line) } else { (line, c) };
        let mut seen = 0usize;
        let mut open = 0usize;
        let mut edge: Option<i64> = None;
        for line in 0..lines {
            let mut cells = (0..across).filter(|&c| {
                let (x, y) = at(line, c);
                on(x, y)
            });
            let first = if outward < 0 {
                cells.next()
            } else {
                cells.next_back()
            };
            let Some(start) = first else { continue };
            let (x, y) = at(line, start);
            let Some(inside) = d(x, y) else { continue };
            seen += 1;
            let mut c = start;
            for _ in 0..OPEN_SIDE_REACH_PX {
                let (x, y) = at(line, c + outward);
                match d(x, y) {
                    Some(v) if (v - inside).abs() <= margin => c += outward,
                    _ => break,
                }
            }
            let (x, y) = at(line, c + outward);
            match d(x, y) {
                // Something in front of the object: it may hide more of it.
                Some(v) if v < inside - margin => {}
                // A surface touching the object's image bottom at its depth is what it
                // stands on (the cube under a placed one) and hides nothing: the object ends
                // where its mask does. Touching any other side, it can hide the object (the
                // placed cube over the lower one's top face): the side stays closed.
                Some(v) if v <= inside + margin => {
                    if !horizontal && outward > 0 {
                        open += 1;
                        c = start;
                    }
                }
                _ => open += 1,
            }
            edge = Some(match edge {
                None => c,
                Some(e) if outward < 0 => e.min(c),
                Some(e) => e.max(c),
            });
        }
        (seen > 0 && open as f64 >= OPEN_SIDE_SHARE * seen as f64)
            .then_some(edge)
            .flatten()
    };
    let [cx, cy] = amodal.centre();
    let (mut x0, mut y0, mut x1, mut y1) = (amodal.x, amodal.y, amodal.x1(), amodal.y1());
    if let Some(e) = side(true, -1) {
        x0 = x0.max(e as f32).min(cx);
    }
    if let Some(e) = side(true, 1) {
        x1 = x1.min(e as f32 + 1.0).max(cx);
    }
    if let Some(e) = side(false, -1) {
        y0 = y0.max(e as f32).min(cy);
    }
    if let Some(e) = side(false, 1) {
        y1 = y1.min(e as f32 + 1.0).max(cy);
    }
    BBox::from_corners(x0, y0, x1, y1)
}

/// Which pixels an object's centroid was measured from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CentroidSource {
    /// The detection's visible mask (the normal case).
    VisibleMask,
    /// The visible mask had fewer than `min_pixels` pixels with depth, so the centroid is the
    /// amodal box's centre ray at the median depth of the box's pixels. A held or occluded
    /// object can be visible in only a sliver (Block-in-Bowl: the detector's mask of the cube
    /// is often 0–3 pixels), while its amodal box still spans it; a box estimate is coarser
    /// (it mixes in whatever lies behind the object) but is an estimate, where the mask gives
    /// none and an object that has never been measured leaves the state undefined.
    AmodalBox,
}

/// An object's centroid from its visible mask, else from the pixels of its amodal box (see
/// [`CentroidSource::AmodalBox`]), with which was used; `Ok(None)` where neither has enough
/// depth.
pub fn object_centroid(
    mask: &Mask,
    amodal: &BBox,
    depth: &DepthImage,
    camera: &Camera,
    config: &CentroidConfig,
) -> Result<Option<([f64; 3], CentroidSource)>> {
    if let Some(c) = centroid(mask, Some(amodal), depth, camera, config)? {
        return Ok(Some((c, CentroidSource::VisibleMask)));
    }
    let b = amodal;
    if !b.is_finite() || b.is_empty() {
        return Ok(None);
    }
    let (x0, y0) = (b.x.floor(), b.y.floor());
    let (x1, y1) = ((b.x + b.w).ceil(), (b.y + b.h).ceil());
    let inside = Mask::from_fn(depth.width(), depth.height(), |x, y| {
        let (x, y) = (x as f32, y as f32);
        x >= x0 && x < x1 && y >= y0 && y < y1
    });
    Ok(centroid(&inside, Some(b), depth, camera, config)?.map(|c| (c, CentroidSource::AmodalBox)))
}

/// Midpoint of the `trim` and `1 − trim` quantiles (reorders the slice).
fn box_centre(v: &mut [f64], trim: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    let last = v.len() - 1;
    let lo = ((last as f64) * trim).round() as usize;
    let hi = ((last as f64) * (1.0 - trim)).round() as usize;
    0.5 * (v[lo] + v[hi])
}

/// Median of a non-empty slice (reorders it).
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Mean after dropping `trim` of the values at each end (reorders the slice).
fn trimmed_mean(v: &mut [f64], trim: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    let cut = ((v.len() as f64) * trim).floor() as usize;
    let kept = &v[cut..v.len() - cut];
    kept.iter().sum::<f64>() / kept.len() as f64
}

/// φ_spatial: the offset of every non-anchor centroid from the anchor's, in task order.
pub fn spatial_offsets(anchor: [f64; 3], others: &[[f64; 3]]) -> Vec<f64> {
    others
        .iter()
        .flat_map(|c| (0..3).map(move |a| c[a] - anchor[a]))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use dreamitate_core::{Intrinsics, Pose};

    fn camera() -> Camera {
        Camera {
            intrinsics: Intrinsics::from_fov_y(64, 48, 60.0),
            pose: Pose::look_at([0.5, -0.3, 0.7], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
            depth_scale: 0.001,
        }
    }

    /// A fronto-parallel square patch at a known depth, surrounded by a far background.
    fn plane_patch(
        cam: &Camera,
        x0: u32,
        y0: u32,
        side: u32,
        z: f32,
        bg: f32,
    ) -> (Mask, DepthImage) {
        let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
        let inside = |x: u32, y: u32| (x0..x0 + side).contains(&x) && (y0..y0 + side).contains(&y);
        let mut depth = DepthImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                depth.set(x, y, if inside(x, y) { z } else { bg });
            }
        }
        (Mask::from_fn(w, h, inside), depth)
    }

    #[test]
    fn plane_patch_centroid_is_exact() {
        let cam = camera();
        let (x0, y0, side, z) = (10, 7, 9, 0.8f32);
        let (mask, depth) = plane_patch(&cam, x0, y0, side, z, 2.0);
        // The patch is symmetric about its centre pixel, so the exact centroid is that pixel's
        // back-projection.
        let uc = x0 as f64 + side as f64 / 2.0;
        let vc = y0 as f64 + side as f64 / 2.0;
        let expected_cam = cam.intrinsics.back_project(uc, vc, z as f64);
        for estimator in [
            CentroidEstimator::Median,
            CentroidEstimator::TrimmedMean { trim: 0.0 },
            CentroidEstimator::TrimmedMean { trim: 0.2 },
            CentroidEstimator::BoxCentre { trim: 0.0 },
            CentroidEstimator::BoxCentre { trim: 0.05 },
        ] {
            for (frame, expected) in [
                (CentroidFrame::Camera, expected_cam),
                (CentroidFrame::World, cam.pose.transform_point(expected_cam)),
            ] {
                let cfg = CentroidConfig {
                    frame,
                    estimator,
                    surface_offset_m: 0.0,
                    push_back: PushBack::Fixed,
                    ..Default::default()
                };
                let c = centroid(&mask, None, &depth, &cam, &cfg).unwrap().unwrap();
                for a in 0..3 {
                    assert!(
                        (c[a] - expected[a]).abs() < 1e-6,
                        "{estimator:?} {c:?} {expected:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn amodal_ray_uses_the_box_centre_even_when_half_hidden() {
        let cam = camera();
        let (x0, y0, side, z) = (10, 7, 9, 0.8f32);
        let (mask, depth) = plane_patch(&cam, x0, y0, side, z, 2.0);
        // Only the left half is visible; the amodal box still covers the whole patch.
        let half = Mask::from_fn(64, 48, |x, y| mask.get(x, y) && x < x0 + side / 2);
        let amodal = BBox::new(x0 as f32, y0 as f32, side as f32, side as f32);
        let cfg = CentroidConfig {
            frame: CentroidFrame::Camera,
            estimator: CentroidEstimator::AmodalRay,
            surface_offset_m: 0.0,
            push_back: PushBack::Fixed,
            ..Default::default()
        };
        let c = centroid(&half, Some(&amodal), &depth, &cam, &cfg)
            .unwrap()
            .unwrap();
        let [u, v] = amodal.centre();
        let expected = cam.intrinsics.back_project(u as f64, v as f64, z as f64);
        for a in 0..3 {
            assert!((c[a] - expected[a]).abs() < 1e-6, "{c:?} vs {expected:?}");
        }
    }

    #[test]
    fn edge_pixels_on_the_background_are_ignored() {
        let cam = camera();
        let (x0, y0, side, z) = (20, 10, 11, 0.6f32);
        let (_, depth) = plane_patch(&cam, x0, y0, side, z, 1.5);
        // A mask one pixel too wide on every side: its rim sees the background at 1.5 m.
        let fat = Mask::from_fn(64, 48, |x, y| {
            (x0 - 1..x0 + side + 1).contains(&x) && (y0 - 1..y0 + side + 1).contains(&y)
        });
        let cfg = CentroidConfig {
            frame: CentroidFrame::Camera,
            estimator: CentroidEstimator::TrimmedMean { trim: 0.0 },
            surface_offset_m: 0.0,
            push_back: PushBack::Fixed,
            ..Default::default()
        };
        let c = centroid(&fat, None, &depth, &cam, &cfg).unwrap().unwrap();
        assert!((c[2] - z as f64).abs() < 1e-6, "{c:?}");
    }

    #[test]
    fn no_depth_is_none_and_sizes_are_checked() {
        let cam = camera();
        let mask = Mask::from_fn(64, 48, |x, y| x < 5 && y < 5);
        let depth = DepthImage::new(64, 48);
        let cfg = CentroidConfig::default();
        assert_eq!(centroid(&mask, None, &depth, &cam, &cfg).unwrap(), None);
        assert_eq!(
            centroid(&Mask::new(64, 48), None, &depth, &cam, &cfg).unwrap(),
            None
        );
        let small = DepthImage::new(8, 8);
        assert!(centroid(&mask, None, &small, &cam, &cfg).is_err());
    }

    #[test]
    fn surface_offset_moves_along_the_ray() {
        let cam = camera();
        let (mask, depth) = plane_patch(&cam, 27, 19, 10, 1.0, 3.0);
        let cfg = CentroidConfig {
            frame: CentroidFrame::Camera,
            surface_offset_m: 0.02,
            push_back: PushBack::Fixed,
            ..Default::default()
        };
        let c = centroid(&mask, None, &depth, &cam, &cfg).unwrap().unwrap();
        let n = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
        assert!((n - 1.02).abs() < 1e-3, "{c:?}");
    }

    #[test]
    fn width_fraction_pushes_back_by_a_share_of_the_metric_width() {
        let cam = camera();
        let (side, z) = (10u32, 1.0f32);
        let (mask, depth) = plane_patch(&cam, 27, 19, side, z, 3.0);
        let amodal = BBox::new(27.0, 19.0, side as f32, side as f32);
        let cfg = CentroidConfig {
            frame: CentroidFrame::Camera,
            push_back: PushBack::WidthFraction { fraction: 0.5 },
            ..Default::default()
        };
        let c = centroid(&mask, Some(&amodal), &depth, &cam, &cfg)
            .unwrap()
            .unwrap();
        let [u, v] = amodal.centre();
        let surface = cam.intrinsics.back_project(u as f64, v as f64, z as f64);
        let moved = error_to(c, surface);
        // Half of 10 px at 1 m: 5 px · 1 m / fx.
        let expected = 0.5 * side as f64 * z as f64 / cam.intrinsics.fx;
        assert!((moved - expected).abs() < 1e-6, "{moved} vs {expected}");
    }

    /// Depth image and mask of an axis-aligned box standing on the table (z = 0) with half
    /// extents `half`, ray-cast exactly, seen from an elevated camera.
    fn box_on_table(cam: &Camera, half: [f64; 3]) -> (Mask, DepthImage, BBox) {
        boxes_on_table(
            cam,
            &[([-half[0], -half[1], 0.0], [half[0], half[1], 2.0 * half[2]])],
        )
    }

    /// The same for one object made of axis-aligned boxes `(lo, hi)` (its nearest hit).
    fn boxes_on_table(cam: &Camera, boxes: &[([f64; 3], [f64; 3])]) -> (Mask, DepthImage, BBox) {
        let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
        let origin = cam.pose.transform_point([0.0; 3]);
        let hit = |x: u32, y: u32| {
            let p = cam.back_project_world(x as f64 + 0.5, y as f64 + 0.5, 1.0);
            boxes
                .iter()
                .filter_map(|(lo, hi)| {
                    // Slab test; `t` is in units of depth because `p` lies at depth 1.
                    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
                    for a in 0..3 {
                        let d = p[a] - origin[a];
                        let (ta, tb) = ((lo[a] - origin[a]) / d, (hi[a] - origin[a]) / d);
                        t0 = t0.max(ta.min(tb));
                        t1 = t1.min(ta.max(tb));
                    }
                    (t0 <= t1).then_some(t0)
                })
                .min_by(f64::total_cmp)
        };
        let mut depth = DepthImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                depth.set(x, y, hit(x, y).unwrap_or(0.0) as f32);
            }
        }
        let mask = Mask::from_fn(w, h, |x, y| hit(x, y).is_some());
        let amodal = mask.bbox().expect("the object is in view");
        (mask, depth, amodal)
    }

    /// A tower: a 2.4 cm pole 8 cm tall on a 10 × 10 × 1 cm base. The ray-based upright box
    /// misses its centre by centimetres (its nearest visible point is the pole's top, far
    /// behind the bounding box's front); the automatic choice sees the narrow top and takes
    /// the top's centre, as for a cube it keeps the upright box.
    #[test]
    fn auto_push_back_takes_the_top_of_a_narrow_topped_object() {
        let cam = Camera {
            intrinsics: Intrinsics::from_fov_y(320, 240, 50.0),
            pose: Pose::look_at([0.6, 0.0, 0.45], [0.0, 0.0, 0.03], [0.0, 0.0, 1.0]),
            depth_scale: 0.001,
        };
        let tower = [
            ([-0.05, -0.05, 0.0], [0.05, 0.05, 0.01]),
            ([-0.012, -0.012, 0.01], [0.012, 0.012, 0.09]),
        ];
        let (mask, depth, amodal) = boxes_on_table(&cam, &tower);
        let centre = [0.0, 0.0, 0.045];
        let err = |push_back| error_of(push_back, &mask, &amodal, &depth, &cam, centre);
        let (auto, top, upright) = (
            err(PushBack::AUTO),
            err(PushBack::TopCentre),
            err(PushBack::UprightBox { near_quantile: 0.0 }),
        );
        assert!(auto < 0.005 && auto == top, "auto {auto}, top centre {top}");
        assert!(upright > 0.01, "upright box {upright}");
        // A cube's top spans its width: the upright box.
        let (mask, depth, amodal) = box_on_table(&cam, [0.025; 3]);
        let at = |push_back| {
            let cfg = CentroidConfig {
                push_back,
                ..Default::default()
            };
            centroid(&mask, Some(&amodal), &depth, &cam, &cfg).unwrap()
        };
        assert_eq!(
            at(PushBack::AUTO),
            at(PushBack::UprightBox { near_quantile: 0.0 })
        );
    }

    #[test]
    fn upright_box_push_back_finds_the_centre_of_small_and_large_boxes() {
        let cam = Camera {
            intrinsics: Intrinsics::from_fov_y(320, 240, 50.0),
            pose: Pose::look_at([0.6, 0.0, 0.45], [0.0, 0.0, 0.03], [0.0, 0.0, 1.0]),
            depth_scale: 0.001,
        };
        let upright = [
            PushBack::UprightBox { near_quantile: 0.0 },
            PushBack::MidHeight,
            PushBack::TopCentre,
            PushBack::AUTO,
        ];
        // A 5 cm cube (the fixed 2 cm push-back was tuned on these) and a 14 × 14 × 6 cm box.
        for (half, fixed_ok) in [([0.025; 3], true), ([0.07, 0.07, 0.03], false)] {
            let (mask, depth, amodal) = box_on_table(&cam, half);
            let centre = [0.0, 0.0, half[2]];
            let err = |push_back| error_of(push_back, &mask, &amodal, &depth, &cam, centre);
            for push_back in upright {
                let e = err(push_back);
                // Within 1 mm for the cube; the large box's image-box centre ray passes
                // beside its centre (perspective), which costs the ray-based variants ~3-6 mm.
                assert!(e < 0.007, "{half:?}: {push_back:?} off by {e}");
            }
            let e_fixed = err(PushBack::Fixed);
            assert_eq!(e_fixed < 0.01, fixed_ok, "{half:?}: fixed off by {e_fixed}");
        }
    }

    /// Ray-casts several objects, each a union of axis-aligned boxes `(lo, hi)`: per pixel the
    /// nearest hit's depth (0 for none) and which object it belongs to.
    fn scene(
        cam: &Camera,
        objects: &[&[([f64; 3], [f64; 3])]],
    ) -> (DepthImage, Vec<Option<usize>>) {
        let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
        let mut depth = DepthImage::new(w, h);
        let mut owner = vec![None; (w * h) as usize];
        for (i, boxes) in objects.iter().enumerate() {
            let (mask, d, _) = boxes_on_table(cam, boxes);
            for (x, y) in mask.pixels() {
                let (here, old) = (d.get(x, y), depth.get(x, y));
                if old == 0.0 || here < old {
                    depth.set(x, y, here);
                    owner[(y * w + x) as usize] = Some(i);
                }
            }
        }
        (depth, owner)
    }

    fn error_to(c: [f64; 3], centre: [f64; 3]) -> f64 {
        (0..3)
            .map(|a| (c[a] - centre[a]).powi(2))
            .sum::<f64>()
            .sqrt()
    }

    /// Distance from `centre` of the centroid `push_back` gives (world frame, the default).
    fn error_of(
        push_back: PushBack,
        mask: &Mask,
        amodal: &BBox,
        depth: &DepthImage,
        cam: &Camera,
        centre: [f64; 3],
    ) -> f64 {
        let cfg = CentroidConfig {
            push_back,
            ..Default::default()
        };
        let c = centroid(mask, Some(amodal), depth, cam, &cfg)
            .unwrap()
            .expect("the object is seen");
        error_to(c, centre)
    }

    /// A 5 cm cube with a gripper (a 4 × 6 × 3 cm block) 3 cm above it, and a mask that bleeds
    /// over the gripper, as a detector's does, with the cube's own amodal box. The gripper is
    /// nearer to the camera than the cube's front, so the plain upright box starts there and
    /// lands centimetres in front of the centre; `Auto` drops the points above the cube.
    #[test]
    fn auto_push_back_ignores_mask_bleed_onto_a_gripper_above() {
        let cam = Camera {
            intrinsics: Intrinsics::from_fov_y(160, 120, 50.0),
            pose: Pose::look_at([0.8, 0.0, 0.6], [0.0, 0.0, 0.03], [0.0, 0.0, 1.0]),
            depth_scale: 0.001,
        };
        let cube: &[([f64; 3], [f64; 3])] = &[([-0.025, -0.025, 0.0], [0.025, 0.025, 0.05])];
        let gripper: &[([f64; 3], [f64; 3])] = &[([-0.02, -0.03, 0.08], [0.02, 0.03, 0.11])];
        let (depth, owner) = scene(&cam, &[cube, gripper]);
        let (_, _, amodal) = boxes_on_table(&cam, cube);
        let bled = Mask::from_fn(160, 120, |x, y| owner[(y * 160 + x) as usize].is_some());
        let err = |push_back| error_of(push_back, &bled, &amodal, &depth, &cam, [0.0, 0.0, 0.025]);
        let (auto, upright) = (
            err(PushBack::AUTO),
            err(PushBack::UprightBox { near_quantile: 0.0 }),
        );
        assert!(auto < 0.005, "auto {auto}");
        assert!(upright > 0.01, "upright box {upright}");
    }

    /// An open 14 × 14 × 6 cm container (5 mm walls and floor): the camera sees its floor and
    /// far wall, so its median visible depth lies behind the upright box's centre; `Auto` takes
    /// the centre of its rim (the top), as `TopCentre` does, where the plain upright box is
    /// pulled off by the box-centre ray passing beside the centre (perspective).
    #[test]
    fn auto_push_back_finds_the_centre_of_a_container_seen_into() {
        let cam = Camera {
            intrinsics: Intrinsics::from_fov_y(160, 120, 50.0),
            pose: Pose::look_at([0.8, 0.0, 0.6], [0.0, 0.0, 0.03], [0.0, 0.0, 1.0]),
            depth_scale: 0.001,
        };
        let (r, t, h) = (0.07, 0.005, 0.06);
        let bowl = [
            ([-r, -r, 0.0], [r, r, t]),
            ([-r, -r, 0.0], [-r + t, r, h]),
            ([r - t, -r, 0.0], [r, r, h]),
            ([-r, -r, 0.0], [r, -r + t, h]),
            ([-r, r - t, 0.0], [r, r, h]),
        ];
        let (mask, depth, amodal) = boxes_on_table(&cam, &bowl);
        let err =
            |push_back| error_of(push_back, &mask, &amodal, &depth, &cam, [0.0, 0.0, h / 2.0]);
        let (auto, upright) = (
            err(PushBack::AUTO),
            err(PushBack::UprightBox { near_quantile: 0.0 }),
        );
        assert!(
            auto < 0.005 && auto == err(PushBack::TopCentre),
            "auto {auto}"
        );
        assert!(auto + 0.002 < upright, "auto {auto}, upright box {upright}");
    }

    #[test]
    fn bad_push_back_is_refused() {
        for push_back in [
            PushBack::WidthFraction { fraction: -0.1 },
            PushBack::UprightBox { near_quantile: 1.0 },
            PushBack::Auto {
                near_quantile: 0.0,
                narrow_top: f64::NAN,
            },
        ] {
            let cfg = CentroidConfig {
                push_back,
                ..Default::default()
            };
            assert!(cfg.validate().is_err(), "{push_back:?}");
        }
    }

    #[test]
    fn offsets_are_relative_to_the_anchor() {
        let o = spatial_offsets([1.0, 2.0, 3.0], &[[1.5, 2.0, 2.0], [0.0, 0.0, 0.0]]);
        assert_eq!(o, vec![0.5, 0.0, -1.0, -1.0, -2.0, -3.0]);
    }

    /// A 10 × 10 px object at 0.9 m (rows 20-29, columns 30-39) on a background at `bg`,
    /// with `paint` setting other pixels (an occluder or a touching surface).
    fn square_on(bg: f32, paint: impl Fn(u32, u32) -> Option<f32>) -> (Mask, DepthImage) {
        let inside = |x: u32, y: u32| (30..40).contains(&x) && (20..30).contains(&y);
        let mut depth = DepthImage::new(64, 48);
        for y in 0..48 {
            for x in 0..64 {
                let v = if inside(x, y) {
                    0.9
                } else {
                    paint(x, y).unwrap_or(bg)
                };
                depth.set(x, y, v);
            }
        }
        (Mask::from_fn(64, 48, inside), depth)
    }

    #[test]
    fn open_sides_come_in_to_the_mask_and_occluded_ones_keep_the_box() {
        // A box 3 px too large on every side.
        let inflated = BBox::new(27.0, 17.0, 16.0, 16.0);
        // Nothing but far table around: every side comes in to the mask's 10 × 10.
        let (mask, depth) = square_on(1.1, |_, _| None);
        let b = tighten_open_sides(&mask, &inflated, &depth, OPEN_SIDE_MARGIN_M);
        assert_eq!([b.x, b.y, b.w, b.h], [30.0, 20.0, 10.0, 10.0]);
        // A gripper in front above the object (rows 14-19, 5 cm nearer): the top side keeps
        // the box's, the others come in.
        let (mask, depth) = square_on(1.1, |_, y| (14..20).contains(&y).then_some(0.85));
        let b = tighten_open_sides(&mask, &inflated, &depth, OPEN_SIDE_MARGIN_M);
        assert_eq!([b.x, b.y, b.x1(), b.y1()], [30.0, 17.0, 40.0, 30.0]);
        // The cube it stands on below (rows 30-39 at its depth): the bottom ends at the mask.
        let (mask, depth) = square_on(1.1, |x, y| {
            ((30..40).contains(&x) && (30..40).contains(&y)).then_some(0.905)
        });
        let b = tighten_open_sides(&mask, &inflated, &depth, OPEN_SIDE_MARGIN_M);
        assert_eq!([b.x, b.y, b.x1(), b.y1()], [30.0, 20.0, 40.0, 30.0]);
        // A cube standing on it (rows 10-19 at its depth) may hide its top face: kept.
        let (mask, depth) = square_on(1.1, |x, y| {
            ((30..40).contains(&x) && (10..20).contains(&y)).then_some(0.9)
        });
        let b = tighten_open_sides(&mask, &inflated, &depth, OPEN_SIDE_MARGIN_M);
        assert_eq!([b.x, b.y, b.x1(), b.y1()], [30.0, 17.0, 40.0, 30.0]);
        // A box already inside the mask is never grown.
        let small = BBox::new(31.0, 21.0, 8.0, 8.0);
        let (mask, depth) = square_on(1.1, |_, _| None);
        let b = tighten_open_sides(&mask, &small, &depth, OPEN_SIDE_MARGIN_M);
        assert_eq!([b.x, b.y, b.w, b.h], [31.0, 21.0, 8.0, 8.0]);
    }

    #[test]
    fn a_mask_a_pixel_short_of_the_object_reaches_its_edge() {
        // The object spans columns 30-41 at the same depth but the mask stops at 39.
        let (mask, depth) = square_on(1.1, |x, y| {
            ((40..42).contains(&x) && (20..30).contains(&y)).then_some(0.9)
        });
        let inflated = BBox::new(27.0, 17.0, 18.0, 16.0);
        let b = tighten_open_sides(&mask, &inflated, &depth, OPEN_SIDE_MARGIN_M);
        assert_eq!(b.x1(), 42.0);
    }

    #[test]
    fn tightening_is_off_by_default_and_takes_a_positive_margin() {
        let cfg = CentroidConfig::default();
        assert_eq!(cfg.open_side_margin_m, None);
        // A saved configuration without the field loads as before, and the default writes
        // none, so runs that leave it off keep their files byte for byte.
        let json = serde_json::to_value(cfg).unwrap();
        assert!(json.get("open_side_margin_m").is_none(), "{json}");
        assert_eq!(serde_json::from_value::<CentroidConfig>(json).unwrap(), cfg);
        for bad in [0.0, -0.01, f64::NAN] {
            let c = CentroidConfig {
                open_side_margin_m: Some(bad),
                ..cfg
            };
            assert!(c.validate().is_err(), "{bad}");
        }
    }

    #[test]
    fn a_tightened_box_moves_an_unoccluded_cubes_centroid_onto_its_centre() {
        let cam = camera();
        // A square patch seen against a far background, its box 3 px too large on the right
        // and bottom: the centre ray is off and the upright box too deep without tightening.
        let (mask, depth) = plane_patch(&cam, 20, 15, 10, 0.8, 2.0);
        let exact = BBox::new(20.0, 15.0, 10.0, 10.0);
        let inflated = BBox::new(20.0, 15.0, 13.0, 13.0);
        let cfg = CentroidConfig::default();
        let on = CentroidConfig {
            open_side_margin_m: Some(OPEN_SIDE_MARGIN_M),
            ..cfg
        };
        let at = |b: &BBox, c: &CentroidConfig| {
            centroid(&mask, Some(b), &depth, &cam, c).unwrap().unwrap()
        };
        let truth = at(&exact, &cfg);
        let dist = |p: [f64; 3]| {
            (0..3)
                .map(|a| (p[a] - truth[a]).powi(2))
                .sum::<f64>()
                .sqrt()
        };
        assert!(
            dist(at(&inflated, &cfg)) > 0.005,
            "{}",
            dist(at(&inflated, &cfg))
        );
        assert!(
            dist(at(&inflated, &on)) < 1e-9,
            "{}",
            dist(at(&inflated, &on))
        );
    }
}
