//! Ray-cast RGB-D camera over the rapier colliders of the world.
//!
//! Every pixel casts one ray against the colliders that carry an [`Appearance`]; the nearest hit
//! gives the depth, the instance id (so the ground-truth instance image comes for free) and the
//! surface normal for Lambertian shading. Casting against the physics shapes themselves means the
//! picture always shows exactly the geometry the physics simulates, with no mesh export step.
//!
//! Speed comes from culling rather than from a general acceleration structure: once per frame
//! every visible collider's oriented local box is projected to a conservative screen rectangle and
//! a lower bound on its depth. The rectangles are binned into 8×8-pixel tiles, each tile's list
//! sorted near to far, so a pixel only tests the few colliders whose rectangle covers it and stops
//! as soon as the next collider cannot be nearer than the hit it already has. A tabletop scene has
//! a few dozen colliders, where a per-frame BVH build would cost more than it saves.
//!
//! Rays are built with a direction whose camera-frame z component is 1, so a ray's time of impact
//! *is* the depth along the optical axis, the quantity a depth camera reports.

use dreamitate_core::frame::black_out_rects;
use dreamitate_core::{BBox, Camera, DepthImage, Frame, InstanceImage, RgbImage};
use rapier3d::math::{Pose, Vector};
use rapier3d::parry::query::Ray;
use rapier3d::parry::shape::Shape;
use rapier3d::prelude::{ColliderHandle, ColliderSet};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::sync::OnceLock;

/// Side of the square screen tiles that collider rectangles are binned into, in pixels.
const TILE: u32 = 8;
/// Edge of the cubic cells of the speckle pattern, in metres: a few millimetres, so the pattern
/// reads as surface grain at the default resolution rather than as large blotches.
const SPECKLE_CELL: f32 = 0.005;
/// How far a hit point is pushed into the surface before the texture is looked up, so a face
/// lying exactly on a checker or stripe boundary does not flicker between the two colours.
const TEXTURE_INSET: f32 = 1e-4;
/// Corners closer to the camera plane than this (metres) make a collider's screen rectangle
/// unbounded, since the perspective projection of such points is meaningless.
const NEAR_PLANE: f32 = 1e-4;
/// Local boxes wider than this (metres) count as unbounded: parry gives half-spaces a box of
/// ±`f32::MAX / 2`, whose projected corners would be meaningless.
const UNBOUNDED: f32 = 1.0e6;
/// Entries of the linear → sRGB lookup table.
pub(crate) const SRGB_LUT_SIZE: usize = 4096;
/// 1/√3, the length scale of the stripe diagonal (the std constant is not stable yet).
const FRAC_1_SQRT_3: f32 = 0.577_350_26;

/// A procedural surface pattern, evaluated in the collider's local frame so that it moves and
/// turns with the object.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Texture {
    /// The base colour everywhere.
    Plain,
    /// A 3D checkerboard of cubic cells of side `cell` metres, alternating the base colour and
    /// `colour` (linear RGB).
    Checker { cell: f32, colour: [f32; 3] },
    /// Bands of `width` metres across the local (1, 1, 1) diagonal, alternating the base colour
    /// and `colour`; the diagonal makes the bands visible on every face of a box or cylinder.
    Stripes { width: f32, colour: [f32; 3] },
    /// Per-cell brightness noise: each 5 mm cell scales the base colour by a factor drawn
    /// uniformly from `1 ± amount`, the same for a given `seed` and cell.
    Speckle { amount: f32, seed: u64 },
    /// A bundled photograph ([`crate::surfaces::photos`], by index) projected onto the face
    /// along its dominant local axis, one repeat `tile` metres wide, repeated mirrored, shifted
    /// by `offset` repeats, each channel times `gain`. An index past the bundle shows the base
    /// colour.
    Photo {
        photo: u8,
        tile: f32,
        offset: [f32; 2],
        gain: [f32; 3],
    },
}

impl Texture {
    /// The surface colour (linear RGB) at `p`, a point in the collider's local frame on a face
    /// whose normal is `n` (same frame), seen by a pixel `footprint` metres wide there.
    fn albedo(&self, base: [f32; 3], p: Vector, n: Vector, footprint: f32) -> [f32; 3] {
        match *self {
            Texture::Plain => base,
            Texture::Checker { cell, colour } => {
                if !(cell > 0.0 && cell.is_finite()) {
                    return base;
                }
                let q = p / cell;
                let parity = floor_i64(q.x) + floor_i64(q.y) + floor_i64(q.z);
                if parity.rem_euclid(2) == 1 {
                    colour
                } else {
                    base
                }
            }
            Texture::Stripes { width, colour } => {
                if !(width > 0.0 && width.is_finite()) {
                    return base;
                }
                let along = (p.x + p.y + p.z) * FRAC_1_SQRT_3;
                if floor_i64(along / width).rem_euclid(2) == 1 {
                    colour
                } else {
                    base
                }
            }
            Texture::Speckle { amount, seed } => {
                let q = p * (1.0 / SPECKLE_CELL);
                let h = hash_cell(seed, floor_i64(q.x), floor_i64(q.y), floor_i64(q.z));
                // The top 24 bits give a uniform value in [0, 1) exactly representable in f32.
                let u = (h >> 40) as f32 / (1u64 << 24) as f32;
                let factor = (1.0 + amount * (2.0 * u - 1.0)).max(0.0);
                base.map(|c| c * factor)
            }
            Texture::Photo {
                photo,
                tile,
                offset,
                gain,
            } => {
                let Some(img) = crate::surfaces::photos().get(photo as usize) else {
                    return base;
                };
                if !(tile > 0.0 && tile.is_finite()) {
                    return base;
                }
                // Planar projection along the face's dominant axis: exact on the faces of a
                // box (the table) and on a plane (the wall), which is all it is used for.
                let a = n.abs();
                let (s, t) = if a.z >= a.x && a.z >= a.y {
                    (p.x, p.y)
                } else if a.x >= a.y {
                    (p.y, -p.z)
                } else {
                    (p.x, -p.z)
                };
                let inv = 1.0 / tile;
                let u = s * inv + offset[0];
                let v = t * inv * img.aspect() + offset[1];
                let texel = img.sample(u, v, footprint * inv * img.width() as f32);
                [0, 1, 2].map(|k| texel[k] * gain[k])
            }
        }
    }
}

/// `v.floor()` as an integer (saturating for absurd values): truncate and correct negatives,
/// since `floor` is a libm call on baseline x86-64 and textures need three per pixel.
fn floor_i64(v: f32) -> i64 {
    let t = v as i64;
    if (t as f32) > v { t - 1 } else { t }
}

/// SplitMix64-style mix of a seed and a 3D cell index: cheap, stateless and the same on every
/// platform, which a per-pixel pattern needs (a seeded RNG stream would depend on visit order).
fn hash_cell(seed: u64, x: i64, y: i64, z: i64) -> u64 {
    let mut h = seed ^ 0x9E37_79B9_7F4A_7C15;
    for v in [x, y, z] {
        h = h.wrapping_add(v as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h ^= h >> 31;
        h = h.wrapping_mul(0x94D0_49BB_1331_11EB);
        h ^= h >> 29;
    }
    h
}

/// How a collider looks to the camera. Colliders without one are invisible.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Appearance {
    /// Written to the instance image wherever this collider is the nearest hit; several
    /// colliders (the parts of one object) may share an id. 0 is reserved for "nothing hit".
    pub instance_id: u16,
    /// Base colour, linear RGB in 0..1.
    pub colour: [f32; 3],
    pub texture: Texture,
}

/// Lighting and camera-independent render settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Renderer {
    /// Direction *towards* the (directional) light, world frame; normalised when rendering.
    pub light_dir: [f32; 3],
    /// Diffuse intensity of the light.
    pub light: f32,
    /// Ambient intensity added everywhere, so faces turned away from the light stay visible.
    pub ambient: f32,
    /// Colour of pixels that hit nothing, linear RGB.
    pub background: [f32; 3],
    /// Hits farther than this (metres along the optical axis) count as misses.
    pub max_depth: f32,
    /// Photographs on the table and a back wall ([`crate::surfaces`]); `None`: the colliders'
    /// own appearances and no wall.
    #[serde(default)]
    pub surfaces: Option<Surfaces>,
}

/// The textured surroundings of a scene: what [`crate::surfaces::SceneStyle::Textured`] adds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Surfaces {
    /// Every collider of this instance shows `table` instead of its own texture. The instance
    /// image is unchanged: only the colour is.
    pub table_id: u16,
    pub table: Texture,
    pub wall: Option<Wall>,
}

/// An infinite plane seen where it is nearer than every collider: the wall behind the table.
/// It is no physics object and no instance (id 0 in the instance image), but a real camera sees
/// it, so it has depth like any surface.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Wall {
    /// A point of the plane and its normal, world frame.
    pub point: [f32; 3],
    pub normal: [f32; 3],
    /// What the wall shows; a procedural texture takes mid-grey as its base colour.
    pub texture: Texture,
}

/// A [`Wall`] prepared for one frame: the plane's terms in a pixel's ray coefficients.
struct WallPlane {
    normal: Vector,
    /// `n · (point − eye)`: the ray `eye + t·d` meets the plane at `t = num / (n · d)`.
    num: f32,
    /// `n · forward`, `n · right`, `n · down`, so `n · d = nf + a·nr + b·nd`.
    nf: f32,
    nr: f32,
    nd: f32,
    /// How the wall looks: instance 0, mid-grey under the texture.
    look: Appearance,
}

impl WallPlane {
    fn new(wall: &Wall, view: &View) -> Self {
        let normal = normalised(Vector::from(wall.normal));
        let w = &view.world;
        Self {
            normal,
            num: normal.dot(Vector::from(wall.point) - w.origin),
            nf: normal.dot(w.forward),
            nr: normal.dot(w.right),
            nd: normal.dot(w.down),
            look: Appearance {
                instance_id: 0,
                colour: [0.5; 3],
                texture: wall.texture,
            },
        }
    }

    /// The depth at which pixel ray `(a, b)` meets the plane, if in front of the camera.
    #[inline(always)]
    fn depth(&self, a: f32, b: f32) -> Option<f32> {
        let t = self.num / (self.nf + a * self.nr + b * self.nd);
        (t > 0.0 && t.is_finite()).then_some(t)
    }
}

impl Default for Renderer {
    fn default() -> Self {
        Self {
            // Above the table, slightly to the camera's side, like a ceiling lamp.
            light_dir: [0.4, 0.3, 1.0],
            light: 0.75,
            ambient: 0.3,
            background: [0.55, 0.6, 0.65],
            max_depth: 10.0,
            surfaces: None,
        }
    }
}

/// One rendered view: the RGB-D frame and its ground-truth instance image.
#[derive(Debug, Clone, PartialEq)]
pub struct Rendered {
    pub frame: Frame,
    pub instance: InstanceImage,
}

impl Renderer {
    /// Renders RGB, depth (metres along the optical axis, 0 where nothing is hit) and per-pixel
    /// instance ids (0 where nothing is hit). Rows are rendered in parallel on the current rayon
    /// pool; every pixel is computed independently, so the output does not depend on the number
    /// of threads.
    pub fn render(
        &self,
        camera: &Camera,
        colliders: &ColliderSet,
        appearance: &HashMap<ColliderHandle, Appearance>,
    ) -> Rendered {
        let mut scene = Scene::new(camera, colliders, appearance, |_| true, self.max_depth);
        if let Some(s) = &self.surfaces {
            for item in &mut scene.items {
                if item.appearance.instance_id == s.table_id {
                    item.appearance.texture = s.table;
                }
            }
        }
        let wall = self
            .surfaces
            .and_then(|s| s.wall)
            .map(|w| WallPlane::new(&w, &scene.view));
        let (width, height) = (scene.view.width, scene.view.height);
        let (w, h) = (width as usize, height as usize);
        let mut rgb = RgbImage::new(width, height);
        let mut depth = DepthImage::new(width, height);
        let mut ids = vec![0u16; w * h];
        if w > 0 && h > 0 {
            // The light in each collider's frame, so shading needs no per-pixel rotation.
            let light = normalised(Vector::from(self.light_dir));
            let local_light: Vec<Vector> = scene
                .items
                .iter()
                .map(|i| i.pose.inverse_transform_vector(light))
                .collect();
            let lut = srgb_lut();
            let background = self.background.map(|c| encode_srgb(lut, c));
            let inv_fx = scene.view.inv_fx;
            let rgb_buf: &mut [u8] = &mut rgb;
            rgb_buf
                .par_chunks_mut(3 * w)
                .zip(depth.as_raw_mut().par_chunks_mut(w))
                .zip(ids.par_chunks_mut(w))
                .enumerate()
                .for_each(|(y, ((rgb_row, depth_row), id_row))| {
                    for x in 0..w {
                        let px = &mut rgb_row[3 * x..3 * x + 3];
                        let hit = scene.trace(x as u32, y as u32);
                        // The wall where it is nearer than the nearest collider.
                        let on_wall = wall.as_ref().and_then(|wall| {
                            let (a, b) = scene.view.pixel(x as u32, y as u32);
                            let t = wall.depth(a, b)?;
                            let nearer = hit.as_ref().map_or(self.max_depth, |h| h.depth);
                            (t < nearer).then(|| (wall, t, scene.view.world.ray(a, b)))
                        });
                        if let Some((wall, t, ray)) = on_wall {
                            depth_row[x] = t;
                            let colour =
                                self.shade(&wall.look, &ray, t, wall.normal, light, t * inv_fx);
                            px.copy_from_slice(&colour.map(|c| encode_srgb(lut, c)));
                            continue;
                        }
                        match hit {
                            Some(hit) => {
                                let item = &scene.items[hit.item];
                                depth_row[x] = hit.depth;
                                id_row[x] = item.appearance.instance_id;
                                let colour = self.shade(
                                    &item.appearance,
                                    &hit.ray,
                                    hit.depth,
                                    hit.normal,
                                    local_light[hit.item],
                                    hit.depth * inv_fx,
                                );
                                px.copy_from_slice(&colour.map(|c| encode_srgb(lut, c)));
                            }
                            None => px.copy_from_slice(&background),
                        }
                    }
                });
        }
        Rendered {
            frame: Frame::new(rgb, depth).expect("RGB and depth share the camera's size"),
            instance: InstanceImage::from_raw(width, height, ids)
                .expect("buffer sized for the image"),
        }
    }

    /// Each requested instance rendered alone (all its colliders): the box of its whole
    /// silhouette clipped to the image (the amodal box) and the silhouette's pixel count. `None`
    /// for an id that is not in view (or is 0).
    ///
    /// Uses the same per-pixel test as [`Renderer::render`], so for an unoccluded object the box
    /// and the area equal those of its mask in the full render exactly. Both come from one pass
    /// because recordings need both for every object and every frame.
    pub fn silhouettes(
        &self,
        camera: &Camera,
        colliders: &ColliderSet,
        appearance: &HashMap<ColliderHandle, Appearance>,
        ids: &[u16],
    ) -> Vec<Option<Silhouette>> {
        ids.iter()
            .map(|&id| {
                if id == 0 {
                    return None;
                }
                let scene = Scene::new(
                    camera,
                    colliders,
                    appearance,
                    |a| a.instance_id == id,
                    self.max_depth,
                );
                scene.silhouette()
            })
            .collect()
    }

    /// Lambertian shading of a hit at `depth` along `ray` on a face of outward `normal` that
    /// looks like `app`, linear RGB; everything in the surface's frame, where the texture lives
    /// too (`light` is the light direction in that frame). `footprint`: the pixel's width at
    /// the hit, metres.
    #[inline(always)]
    fn shade(
        &self,
        app: &Appearance,
        ray: &Ray,
        depth: f32,
        normal: Vector,
        light: Vector,
        footprint: f32,
    ) -> [f32; 3] {
        // Normals face the viewer: a ray that starts inside a shape sees its inner side lit.
        let n = if normal.dot(ray.dir) > 0.0 {
            -normal
        } else {
            normal
        };
        let albedo = match app.texture {
            Texture::Plain => app.colour,
            texture => {
                let local = ray.point_at(depth) - n * TEXTURE_INSET;
                texture.albedo(app.colour, local, n, footprint)
            }
        };
        let intensity = self.ambient + self.light * n.dot(light).max(0.0);
        albedo.map(|c| c * intensity)
    }
}

/// The paper's artificial black-out: `count` rectangles, each side drawn uniformly from
/// `1..=max_size` pixels (at most the image size) and placed uniformly inside the image, have
/// their RGB set to zero.
///
/// Depth is left unchanged on purpose: the black-out stands for a disturbance of the colour image
/// the detector sees (as in the paper, where it degrades the blob detector), not for a missing
/// depth reading, and the depth of a detected box centre is still what a depth sensor would give.
/// The ground-truth instance image is not part of the frame and is unaffected as well.
pub fn black_out_patches(frame: &mut Frame, count: usize, max_size: u32, rng: &mut impl rand::Rng) {
    let (w, h) = (frame.width(), frame.height());
    if count == 0 || max_size == 0 || w == 0 || h == 0 {
        return;
    }
    let empty = Frame::new(RgbImage::new(0, 0), DepthImage::new(0, 0)).expect("0x0 sizes agree");
    let (mut rgb, depth) = std::mem::replace(frame, empty).into_parts();
    black_out_rects(&mut rgb, count, max_size, |r| rng.random_range(r));
    *frame = Frame::new(rgb, depth).expect("black-out keeps the image size");
}

fn normalised(v: Vector) -> Vector {
    let n = v.length();
    if n > 0.0 && n.is_finite() {
        v / n
    } else {
        Vector::Z
    }
}

/// Lookup table from linear intensity to 8-bit sRGB: `powf` per channel would cost more than
/// the ray casts of a pixel.
pub(crate) fn srgb_lut() -> &'static [u8; SRGB_LUT_SIZE] {
    static LUT: OnceLock<[u8; SRGB_LUT_SIZE]> = OnceLock::new();
    LUT.get_or_init(|| {
        let mut lut = [0u8; SRGB_LUT_SIZE];
        for (i, v) in lut.iter_mut().enumerate() {
            let l = i as f64 / (SRGB_LUT_SIZE - 1) as f64;
            let s = if l <= 0.003_130_8 {
                12.92 * l
            } else {
                1.055 * l.powf(1.0 / 2.4) - 0.055
            };
            *v = (s * 255.0).round().clamp(0.0, 255.0) as u8;
        }
        lut
    })
}

/// 8-bit sRGB to linear 0..1, the inverse of the sRGB transfer curve [`srgb_lut`] applies: the
/// sensor model works on light, not on encoded values.
pub(crate) fn srgb_decode_lut() -> &'static [f32; 256] {
    static LUT: OnceLock<[f32; 256]> = OnceLock::new();
    LUT.get_or_init(|| {
        let mut lut = [0f32; 256];
        for (i, v) in lut.iter_mut().enumerate() {
            let s = i as f64 / 255.0;
            let l = if s <= 0.040_45 {
                s / 12.92
            } else {
                ((s + 0.055) / 1.055).powf(2.4)
            };
            *v = l as f32;
        }
        lut
    })
}

/// Linear 0..1 (clamped; NaN reads as 0) to 8-bit sRGB.
pub(crate) fn encode_srgb(lut: &[u8; SRGB_LUT_SIZE], linear: f32) -> u8 {
    // Adding 0.5 and truncating rounds a non-negative value without a libm call.
    let i = (linear.clamp(0.0, 1.0) * (SRGB_LUT_SIZE - 1) as f32 + 0.5) as usize;
    lut[i.min(SRGB_LUT_SIZE - 1)]
}

/// Camera geometry in the renderer's f32 world maths.
struct View {
    /// Camera centre and axes (x right, y down, z forward) in world coordinates.
    world: Basis,
    fx: f32,
    fy: f32,
    inv_fx: f32,
    inv_fy: f32,
    cx: f32,
    cy: f32,
    width: u32,
    height: u32,
}

impl View {
    fn new(camera: &Camera) -> Self {
        let iso = camera.pose.isometry();
        let r = iso.rotation.to_rotation_matrix();
        let m = r.matrix();
        let col = |j: usize| Vector::new(m[(0, j)] as f32, m[(1, j)] as f32, m[(2, j)] as f32);
        let t = iso.translation.vector;
        let k = &camera.intrinsics;
        Self {
            world: Basis {
                origin: Vector::new(t.x as f32, t.y as f32, t.z as f32),
                right: col(0),
                down: col(1),
                forward: col(2),
            },
            fx: k.fx as f32,
            fy: k.fy as f32,
            inv_fx: (1.0 / k.fx) as f32,
            inv_fy: (1.0 / k.fy) as f32,
            cx: k.cx as f32,
            cy: k.cy as f32,
            width: k.width,
            height: k.height,
        }
    }

    /// Coefficients of the right and down axes in the direction of the ray through the centre
    /// of pixel `(x, y)`; with the forward axis at 1, the ray's time of impact is the depth.
    fn pixel(&self, x: u32, y: u32) -> (f32, f32) {
        (
            (x as f32 + 0.5 - self.cx) * self.inv_fx,
            (y as f32 + 0.5 - self.cy) * self.inv_fy,
        )
    }

    fn to_camera(&self, p: Vector) -> Vector {
        let w = &self.world;
        let d = p - w.origin;
        Vector::new(d.dot(w.right), d.dot(w.down), d.dot(w.forward))
    }

    /// The camera basis in the frame of a collider at `pose`.
    fn in_frame(&self, pose: &Pose) -> Basis {
        let w = &self.world;
        Basis {
            origin: pose.inverse_transform_point(w.origin),
            right: pose.inverse_transform_vector(w.right),
            down: pose.inverse_transform_vector(w.down),
            forward: pose.inverse_transform_vector(w.forward),
        }
    }
}

/// Half-open pixel rectangle `[x0, x1) × [y0, y1)`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Rect {
    x0: u32,
    y0: u32,
    x1: u32,
    y1: u32,
}

impl Rect {
    fn contains(&self, x: u32, y: u32) -> bool {
        x >= self.x0 && x < self.x1 && y >= self.y0 && y < self.y1
    }

    fn union(&self, o: &Rect) -> Rect {
        Rect {
            x0: self.x0.min(o.x0),
            y0: self.y0.min(o.y0),
            x1: self.x1.max(o.x1),
            y1: self.y1.max(o.y1),
        }
    }
}

/// A visible collider prepared for one frame.
struct Item<'a> {
    shape: &'a dyn Shape,
    /// Half extents when the shape is a cuboid (table, cubes, links), which is cast with an
    /// inlined slab test instead of parry's general one; profiling showed parry's box ray cast
    /// (through `clip_aabb_line`) at a third of the frame time.
    cuboid: Option<Vector>,
    pose: Pose,
    appearance: Appearance,
    /// Screen pixels whose centre ray can hit the collider (conservative).
    rect: Rect,
    /// Lower bound on the depth of any point of the collider.
    z_min: f32,
    /// The camera's origin and axes in the collider's frame: every pixel's ray is built in the
    /// local frame directly, which saves a pose transform per ray and collider.
    local: Basis,
}

/// A ray origin and the three camera axes that span pixel ray directions, in some frame.
#[derive(Clone, Copy)]
struct Basis {
    origin: Vector,
    right: Vector,
    down: Vector,
    forward: Vector,
}

impl Basis {
    /// The ray whose direction is `forward + a·right + b·down`.
    fn ray(&self, a: f32, b: f32) -> Ray {
        Ray::new(self.origin, self.forward + self.right * a + self.down * b)
    }
}

/// The nearest hit of a pixel's ray, in the frame of the collider hit.
struct Hit {
    item: usize,
    depth: f32,
    /// Outward surface normal, collider frame.
    normal: Vector,
    /// The ray in the collider frame (time of impact = depth).
    ray: Ray,
}

/// The visible colliders of one frame, culled and binned for one camera.
struct Scene<'a> {
    view: View,
    max_depth: f32,
    /// Sorted near to far by `z_min` (ties in collider-handle order, for determinism).
    items: Vec<Item<'a>>,
    tiles_x: u32,
    /// Tile `t` holds `tile_items[tile_start[t]..tile_start[t + 1]]`, near to far.
    tile_start: Vec<u32>,
    tile_items: Vec<u32>,
}

impl<'a> Scene<'a> {
    fn new(
        camera: &Camera,
        colliders: &'a ColliderSet,
        appearance: &HashMap<ColliderHandle, Appearance>,
        keep: impl Fn(&Appearance) -> bool,
        max_depth: f32,
    ) -> Self {
        let view = View::new(camera);
        // HashMap order is random: sort by handle so ties between equal depths resolve the same
        // way on every run.
        let mut entries: Vec<(&ColliderHandle, &Appearance)> =
            appearance.iter().filter(|(_, a)| keep(a)).collect();
        entries.sort_by_key(|(h, _)| h.into_raw_parts());
        let mut items: Vec<Item<'a>> = entries
            .into_iter()
            .filter_map(|(&handle, &app)| {
                let collider = colliders.get(handle)?;
                if !collider.is_enabled() {
                    return None;
                }
                let shape = collider.shape();
                let pose = *collider.position();
                let (rect, z_min) = screen_bounds(&view, shape, &pose, max_depth)?;
                Some(Item {
                    shape,
                    cuboid: shape.as_cuboid().map(|c| c.half_extents),
                    pose,
                    appearance: app,
                    rect,
                    z_min,
                    local: view.in_frame(&pose),
                })
            })
            .collect();
        items.sort_by(|a, b| a.z_min.total_cmp(&b.z_min));

        let tiles_x = view.width.div_ceil(TILE);
        let tiles_y = view.height.div_ceil(TILE);
        let n_tiles = (tiles_x * tiles_y) as usize;
        let tile_range = |r: &Rect| {
            (
                r.x0 / TILE..(r.x1 - 1) / TILE + 1,
                r.y0 / TILE..(r.y1 - 1) / TILE + 1,
            )
        };
        let mut counts = vec![0u32; n_tiles + 1];
        for item in &items {
            let (xs, ys) = tile_range(&item.rect);
            for ty in ys {
                for tx in xs.clone() {
                    counts[(ty * tiles_x + tx) as usize + 1] += 1;
                }
            }
        }
        for t in 0..n_tiles {
            counts[t + 1] += counts[t];
        }
        let tile_start = counts;
        let mut fill = tile_start.clone();
        let mut tile_items = vec![0u32; tile_start[n_tiles] as usize];
        for (i, item) in items.iter().enumerate() {
            let (xs, ys) = tile_range(&item.rect);
            for ty in ys {
                for tx in xs.clone() {
                    let t = (ty * tiles_x + tx) as usize;
                    tile_items[fill[t] as usize] = i as u32;
                    fill[t] += 1;
                }
            }
        }
        Self {
            view,
            max_depth,
            items,
            tiles_x,
            tile_start,
            tile_items,
        }
    }

    /// The nearest hit through pixel `(x, y)`.
    #[inline(always)]
    fn trace(&self, x: u32, y: u32) -> Option<Hit> {
        let (a, b) = self.view.pixel(x, y);
        let t = ((y / TILE) * self.tiles_x + x / TILE) as usize;
        let candidates =
            &self.tile_items[self.tile_start[t] as usize..self.tile_start[t + 1] as usize];
        let mut best = self.max_depth;
        let mut hit = None;
        for &i in candidates {
            let item = &self.items[i as usize];
            if item.z_min >= best {
                break;
            }
            if !item.rect.contains(x, y) {
                continue;
            }
            // Rotations preserve lengths, so the local ray's time of impact is the depth too.
            let ray = item.local.ray(a, b);
            let found = match item.cuboid {
                Some(half) => cast_box(half, &ray),
                None => item
                    .shape
                    .cast_local_ray_and_get_normal(&ray, best, false)
                    .map(|h| (h.time_of_impact, h.normal)),
            };
            if let Some((depth, normal)) = found
                && depth > 0.0
                && depth < best
            {
                best = depth;
                hit = Some(Hit {
                    item: i as usize,
                    depth,
                    normal,
                    ray,
                });
            }
        }
        hit
    }

    /// Box around, and number of, the pixels whose ray hits any of the scene's colliders, or
    /// `None` when there are none.
    fn silhouette(&self) -> Option<Silhouette> {
        let area = self
            .items
            .iter()
            .map(|i| i.rect)
            .reduce(|a, b| a.union(&b))?;
        let rows = (area.y0..area.y1).into_par_iter().filter_map(|y| {
            let (mut first, mut last, mut count) = (u32::MAX, 0, 0u32);
            for x in area.x0..area.x1 {
                if self.trace(x, y).is_some() {
                    (first, last, count) = (first.min(x), x, count + 1);
                }
            }
            let rect = Rect {
                x0: first,
                y0: y,
                x1: last + 1,
                y1: y + 1,
            };
            (count > 0).then_some((rect, count))
        });
        let (r, pixels) = rows.reduce_with(|a, b| (a.0.union(&b.0), a.1 + b.1))?;
        Some(Silhouette {
            bbox: BBox::from_corners(r.x0 as f32, r.y0 as f32, r.x1 as f32, r.y1 as f32),
            pixels,
        })
    }
}

/// One object's whole silhouette in one camera, as if nothing stood in front of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Silhouette {
    /// The amodal box, clipped to the image.
    pub bbox: BBox,
    /// Pixels of the silhouette: divided into the visible mask's area, the visible fraction.
    pub pixels: u32,
}

/// Ray against the box `[-half, half]` in its own frame: time of impact and outward normal of
/// the face hit, the exit face when the ray starts inside (parry's `solid = false`).
#[inline(always)]
fn cast_box(half: Vector, ray: &Ray) -> Option<(f32, Vector)> {
    let inv = Vector::ONE / ray.dir;
    let t0 = (-half - ray.origin) * inv;
    let t1 = (half - ray.origin) * inv;
    let near = t0.min(t1);
    let far = t0.max(t1);
    let t_near = near.max_element();
    let t_far = far.min_element();
    if !(t_near <= t_far && t_far > 0.0) {
        return None;
    }
    // The face is on the axis that sets the bound; along it the ray runs against (entry) or
    // with (exit) the outward normal.
    let (t, axis_t, sign) = if t_near > 0.0 {
        (t_near, near, -1.0)
    } else {
        (t_far, far, 1.0)
    };
    let axis = if axis_t.x == t {
        Vector::X
    } else if axis_t.y == t {
        Vector::Y
    } else {
        Vector::Z
    };
    let normal = axis * (sign * (axis * ray.dir).element_sum().signum());
    Some((t, normal))
}

/// Conservative screen rectangle and depth lower bound of a collider, or `None` when it cannot
/// appear in the image (behind the camera, beyond `max_depth`, or projecting outside).
fn screen_bounds(
    view: &View,
    shape: &dyn Shape,
    pose: &Pose,
    max_depth: f32,
) -> Option<(Rect, f32)> {
    let full = Rect {
        x0: 0,
        y0: 0,
        x1: view.width,
        y1: view.height,
    };
    if view.width == 0 || view.height == 0 {
        return None;
    }
    let aabb = shape.compute_local_aabb();
    let (lo, hi) = (aabb.mins, aabb.maxs);
    if !(lo.is_finite() && hi.is_finite()) || (hi - lo).max_element() > UNBOUNDED {
        // Unbounded shapes (half-spaces) can cover any pixel at any depth.
        return Some((full, 0.0));
    }
    let corners = (0..8).map(|c| {
        let local = Vector::new(
            if c & 1 == 0 { lo.x } else { hi.x },
            if c & 2 == 0 { lo.y } else { hi.y },
            if c & 4 == 0 { lo.z } else { hi.z },
        );
        view.to_camera(pose.transform_point(local))
    });
    let (mut z_min, mut z_max) = (f32::INFINITY, f32::NEG_INFINITY);
    let (mut u_min, mut u_max) = (f32::INFINITY, f32::NEG_INFINITY);
    let (mut v_min, mut v_max) = (f32::INFINITY, f32::NEG_INFINITY);
    let mut straddles = false;
    for c in corners {
        z_min = z_min.min(c.z);
        z_max = z_max.max(c.z);
        if c.z <= NEAR_PLANE {
            straddles = true;
            continue;
        }
        let u = view.fx * c.x / c.z + view.cx;
        let v = view.fy * c.y / c.z + view.cy;
        u_min = u_min.min(u);
        u_max = u_max.max(u);
        v_min = v_min.min(v);
        v_max = v_max.max(v);
    }
    if z_max.is_nan() || z_max <= 0.0 || z_min >= max_depth {
        return None;
    }
    if straddles {
        return Some((full, z_min.max(0.0)));
    }
    // Pixel x is covered when its centre x + 0.5 lies in [u_min, u_max]; one pixel of margin
    // absorbs rounding in the projection.
    let lo_px = |v: f32, n: u32| ((v - 0.5).floor() - 1.0).clamp(0.0, n as f32) as u32;
    let hi_px = |v: f32, n: u32| ((v - 0.5).floor() + 2.0).clamp(0.0, n as f32) as u32;
    let rect = Rect {
        x0: lo_px(u_min, view.width),
        y0: lo_px(v_min, view.height),
        x1: hi_px(u_max, view.width),
        y1: hi_px(v_max, view.height),
    };
    (rect.x0 < rect.x1 && rect.y0 < rect.y1).then_some((rect, z_min))
}

#[cfg(test)]
mod tests {
    use super::*;
    use dreamitate_core::{Intrinsics, Mask};
    use rand::SeedableRng;
    use rapier3d::prelude::ColliderBuilder;

    fn look(id: u16) -> Appearance {
        Appearance {
            instance_id: id,
            colour: [0.5, 0.5, 0.5],
            texture: Texture::Plain,
        }
    }

    fn camera(eye: [f64; 3], target: [f64; 3], w: u32, h: u32) -> Camera {
        Camera {
            intrinsics: Intrinsics::from_fov_y(w, h, 60.0),
            pose: dreamitate_core::Pose::look_at(eye, target, [0.0, 0.0, 1.0]),
            depth_scale: 0.001,
        }
    }

    /// A camera 1 m above the origin looking straight down.
    /// Image x along world +x, image y along world -y.
    fn top_down() -> Camera {
        Camera {
            pose: dreamitate_core::Pose::look_at([0.0, 0.0, 1.0], [0.0; 3], [0.0, 1.0, 0.0]),
            ..camera([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], 64, 48)
        }
    }

    fn add(
        set: &mut ColliderSet,
        looks: &mut HashMap<ColliderHandle, Appearance>,
        b: ColliderBuilder,
        a: Option<Appearance>,
    ) -> ColliderHandle {
        let h = set.insert(b.build());
        if let Some(a) = a {
            looks.insert(h, a);
        }
        h
    }

    #[test]
    fn box_top_face_depth_is_the_analytic_z_distance() {
        let mut set = ColliderSet::new();
        let mut looks = HashMap::new();
        // Top face at z = 0.25, camera at z = 1: depth 0.75 wherever the face is seen, also off
        // the optical axis, because depth is measured along the axis, not along the ray.
        add(
            &mut set,
            &mut looks,
            ColliderBuilder::cuboid(0.2, 0.2, 0.05).translation(Vector::new(0.0, 0.0, 0.2)),
            Some(look(7)),
        );
        let cam = top_down();
        let r = Renderer::default().render(&cam, &set, &looks);
        for (x, y) in [(32, 24), (23, 15), (41, 33), (31, 23)] {
            let d = r.frame.depth().get(x, y);
            assert!((d - 0.75).abs() < 1e-3, "pixel ({x},{y}): depth {d}");
            assert_eq!(r.instance.get(x, y), 7);
        }
        // Back-projecting the pixel with its depth lands on the face.
        let p = cam.back_project_world(23.5, 15.5, r.frame.depth().get(23, 15) as f64);
        assert!((p[2] - 0.25).abs() < 1e-3, "{p:?}");
    }

    #[test]
    fn sphere_depth_matches_the_analytic_intersection() {
        let mut set = ColliderSet::new();
        let mut looks = HashMap::new();
        let centre = [0.05, -0.03, 0.3];
        let radius = 0.12;
        add(
            &mut set,
            &mut looks,
            ColliderBuilder::ball(radius as f32).translation(Vector::new(
                centre[0] as f32,
                centre[1] as f32,
                centre[2] as f32,
            )),
            Some(look(3)),
        );
        let cam = camera([0.6, -0.4, 0.8], [0.0, 0.0, 0.2], 80, 60);
        let r = Renderer::default().render(&cam, &set, &looks);
        let c = cam.pose.inverse().transform_point(centre);
        let mut checked = 0;
        for y in 0..60 {
            for x in 0..80 {
                // Ray o + t d with o = 0 in the camera frame, d = (a, b, 1): t is the depth.
                let d = cam.intrinsics.ray(x as f64 + 0.5, y as f64 + 0.5);
                let dd: f64 = d.iter().map(|v| v * v).sum();
                let dc: f64 = d.iter().zip(&c).map(|(a, b)| a * b).sum();
                let cc: f64 = c.iter().map(|v| v * v).sum();
                let disc = dc * dc - dd * (cc - radius * radius);
                let got = r.frame.depth().get(x, y);
                // Skip silhouette pixels where f32 rounding may decide hit or miss.
                if disc > 1e-4 {
                    let t = (dc - disc.sqrt()) / dd;
                    assert!((got as f64 - t).abs() < 1e-3, "({x},{y}): {got} vs {t}");
                    assert_eq!(r.instance.get(x, y), 3);
                    checked += 1;
                } else if disc < -1e-4 {
                    assert_eq!((got, r.instance.get(x, y)), (0.0, 0), "({x},{y})");
                }
            }
        }
        assert!(checked > 150, "only {checked} pixels on the sphere");
    }

    #[test]
    fn ids_name_the_object_hit_and_misses_are_empty() {
        let mut set = ColliderSet::new();
        let mut looks = HashMap::new();
        for (id, x) in [(11u16, -0.2f32), (12, 0.2)] {
            add(
                &mut set,
                &mut looks,
                ColliderBuilder::cuboid(0.05, 0.05, 0.05).translation(Vector::new(x, 0.0, 0.05)),
                Some(look(id)),
            );
        }
        // A collider without an appearance is invisible: it must not hide the cube below it.
        add(
            &mut set,
            &mut looks,
            ColliderBuilder::cuboid(0.1, 0.1, 0.01).translation(Vector::new(0.2, 0.0, 0.5)),
            None,
        );
        let cam = top_down();
        let renderer = Renderer::default();
        let r = renderer.render(&cam, &set, &looks);
        for (id, x) in [(11u16, -0.2), (12, 0.2)] {
            let [u, v] = cam.project_world([x, 0.0, 0.1]).unwrap();
            let (u, v) = (u as u32, v as u32);
            assert_eq!(r.instance.get(u, v), id);
            assert!((r.frame.depth().get(u, v) - 0.9).abs() < 1e-3);
        }
        // The image corner looks past both cubes at nothing.
        assert_eq!(r.instance.get(0, 0), 0);
        assert_eq!(r.frame.depth().get(0, 0), 0.0);
        let lut = srgb_lut();
        let bg = renderer.background.map(|c| encode_srgb(lut, c));
        assert_eq!(r.frame.rgb().get_pixel(0, 0).0, bg);
        // Depth is zero exactly where the id is zero.
        for (d, id) in r.frame.depth().as_raw().iter().zip(r.instance.as_raw()) {
            assert_eq!(*d == 0.0, *id == 0);
        }
    }

    #[test]
    fn shading_is_lambertian_with_ambient() {
        let mut set = ColliderSet::new();
        let mut looks = HashMap::new();
        add(
            &mut set,
            &mut looks,
            ColliderBuilder::cuboid(0.2, 0.2, 0.05),
            Some(look(1)),
        );
        let renderer = Renderer {
            light_dir: [0.0, 0.6, 0.8],
            light: 0.5,
            ambient: 0.2,
            ..Renderer::default()
        };
        let r = renderer.render(&top_down(), &set, &looks);
        // Top face normal (0, 0, 1): intensity 0.2 + 0.5 * 0.8 = 0.6 on albedo 0.5.
        let expected = encode_srgb(srgb_lut(), 0.5 * 0.6);
        assert_eq!(r.frame.rgb().get_pixel(32, 24).0, [expected; 3]);
        // The sRGB encoding of 0.3 is about 149 of 255.
        assert!((148..=150).contains(&expected), "{expected}");
    }

    #[test]
    fn textures_move_with_the_object() {
        let checker = Appearance {
            instance_id: 5,
            colour: [0.8, 0.1, 0.1],
            texture: Texture::Checker {
                cell: 0.02,
                colour: [0.1, 0.1, 0.8],
            },
        };
        let speckle = Appearance {
            instance_id: 6,
            colour: [0.2, 0.7, 0.2],
            texture: Texture::Speckle {
                amount: 0.4,
                seed: 9,
            },
        };
        let render_at = |shift: [f64; 3]| {
            let mut set = ColliderSet::new();
            let mut looks = HashMap::new();
            let s = Vector::new(shift[0] as f32, shift[1] as f32, shift[2] as f32);
            add(
                &mut set,
                &mut looks,
                ColliderBuilder::cuboid(0.1, 0.1, 0.05).position(Pose::from_parts(
                    s,
                    rapier3d::math::Rot3::from_rotation_z(0.3),
                )),
                Some(checker),
            );
            add(
                &mut set,
                &mut looks,
                ColliderBuilder::ball(0.05).translation(s + Vector::new(0.0, 0.0, 0.1)),
                Some(speckle),
            );
            let cam = camera(
                [0.5 + shift[0], 0.3 + shift[1], 0.6 + shift[2]],
                shift,
                64,
                48,
            );
            Renderer::default().render(&cam, &set, &looks)
        };
        let here = render_at([0.0; 3]);
        // Moved by a non-multiple of the cell size: a world-frame pattern would change.
        let there = render_at([0.013, -0.007, 0.0]);
        let (a, b) = (here.frame.rgb().as_raw(), there.frame.rgb().as_raw());
        let differing = a.iter().zip(b).filter(|(p, q)| p.abs_diff(**q) > 2).count();
        assert!(differing < a.len() / 200, "{differing} channels differ");
        assert_eq!(here.instance, there.instance);
        // The patterns are really there: the box shows both checker colours, the ball varies.
        let colours_of = |id: u16| {
            let mut c: Vec<[u8; 3]> = here
                .instance
                .mask_of(id)
                .pixels()
                .map(|(x, y)| here.frame.rgb().get_pixel(x, y).0)
                .collect();
            c.sort();
            c.dedup();
            c
        };
        assert!(colours_of(5).iter().any(|c| c[0] > c[2]));
        assert!(colours_of(5).iter().any(|c| c[2] > c[0]));
        assert!(colours_of(6).len() > 10);
        // Stripes alternate along the local diagonal: 1 cm bands, both colours.
        let stripes = Texture::Stripes {
            width: 0.01,
            colour: [1.0, 1.0, 1.0],
        };
        let base = [0.0, 0.0, 0.0];
        let d = Vector::ONE * FRAC_1_SQRT_3;
        assert_eq!(stripes.albedo(base, d * 0.005, Vector::Z, 0.0), base);
        assert_eq!(stripes.albedo(base, d * 0.015, Vector::Z, 0.0), [1.0; 3]);
        assert_eq!(stripes.albedo(base, d * -0.005, Vector::Z, 0.0), [1.0; 3]);
        assert_eq!(
            stripes.albedo(base, Vector::new(0.015, -0.015, 0.0), Vector::Z, 0.0),
            base
        );
    }

    #[test]
    fn amodal_box_ignores_occluders_while_the_visible_mask_shrinks() {
        let mut set = ColliderSet::new();
        let mut looks = HashMap::new();
        add(
            &mut set,
            &mut looks,
            ColliderBuilder::cuboid(0.4, 0.4, 0.02).translation(Vector::new(0.0, 0.0, -0.02)),
            Some(look(1)),
        );
        add(
            &mut set,
            &mut looks,
            ColliderBuilder::cuboid(0.04, 0.04, 0.04).translation(Vector::new(0.0, 0.0, 0.04)),
            Some(look(2)),
        );
        // Two parts of one occluder, both in front of the cube's left half.
        let occluder = [
            add(
                &mut set,
                &mut looks,
                ColliderBuilder::cuboid(0.02, 0.04, 0.05).translation(Vector::new(0.2, 0.04, 0.05)),
                Some(look(3)),
            ),
            add(
                &mut set,
                &mut looks,
                ColliderBuilder::ball(0.02).translation(Vector::new(0.2, 0.04, 0.12)),
                Some(look(3)),
            ),
        ];
        let cam = camera([0.6, 0.0, 0.12], [0.0, 0.0, 0.04], 160, 120);
        let renderer = Renderer::default();
        let with = renderer.render(&cam, &set, &looks);
        let mut alone = looks.clone();
        for h in occluder {
            alone.remove(&h);
        }
        let without = renderer.render(&cam, &set, &alone);
        let visible: Mask = with.instance.mask_of(2);
        let full: Mask = without.instance.mask_of(2);
        assert!(visible.area() > 0 && visible.area() + 50 < full.area());
        let amodal = renderer.silhouettes(&cam, &set, &looks, &[2, 3, 0, 99]);
        let whole = amodal[0].expect("occluded object in view");
        assert_eq!(Some(whole.bbox), full.bbox());
        assert_eq!(whole.pixels as usize, full.area());
        assert_ne!(Some(whole.bbox), visible.bbox());
        let occluder = amodal[1].expect("occluder in view");
        assert_eq!(Some(occluder.bbox), with.instance.mask_of(3).bbox());
        assert_eq!(occluder.pixels as usize, with.instance.mask_of(3).area());
        assert_eq!(amodal[2], None);
        assert_eq!(amodal[3], None);
    }

    #[test]
    fn amodal_box_is_clipped_to_the_image() {
        let mut set = ColliderSet::new();
        let mut looks = HashMap::new();
        add(
            &mut set,
            &mut looks,
            ColliderBuilder::cuboid(0.6, 0.05, 0.05).translation(Vector::new(0.5, 0.0, 0.0)),
            Some(look(4)),
        );
        let cam = top_down();
        let b = Renderer::default().silhouettes(&cam, &set, &looks, &[4])[0]
            .unwrap()
            .bbox;
        assert_eq!((b.x1(), b.w > 0.0), (64.0, true));
        assert!(
            b.x > 20.0 && b.x < 32.0 && b.y > 0.0 && b.y1() < 48.0,
            "{b:?}"
        );
    }

    #[test]
    fn inlined_box_cast_agrees_with_parry() {
        use rand::Rng;
        use rapier3d::parry::query::RayCast;
        use rapier3d::parry::shape::Cuboid;
        let half = Vector::new(0.3, 0.05, 0.12);
        let cuboid = Cuboid::new(half);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let mut hits = 0;
        for i in 0..2000 {
            // Origins outside and (every fourth) inside the box, directions anywhere.
            let scale = if i % 4 == 0 { 0.9 } else { 3.0 };
            let o = Vector::new(
                rng.random_range(-1.0..1.0) * half.x * scale,
                rng.random_range(-1.0..1.0) * half.y * scale,
                rng.random_range(-1.0..1.0) * half.z * scale,
            );
            let target = Vector::new(
                rng.random_range(-1.0..1.0) * half.x,
                rng.random_range(-1.0..1.0) * half.y,
                rng.random_range(-1.0..1.0) * half.z,
            ) * 1.5;
            let ray = Ray::new(o, target - o);
            let ours = cast_box(half, &ray);
            let theirs = cuboid
                .cast_local_ray_and_get_normal(&ray, f32::MAX, false)
                .map(|h| (h.time_of_impact, h.normal));
            match (ours, theirs) {
                (Some((t, n)), Some((u, m))) => {
                    assert!((t - u).abs() < 1e-5, "ray {ray:?}: {t} vs {u}");
                    // From inside, parry's normal faces the ray; shading flips it either way.
                    let inside = o.abs().cmplt(half).all();
                    let m = if inside && n.dot(m) < 0.0 { -m } else { m };
                    assert!((n - m).length() < 1e-5, "ray {ray:?}: {n} vs {m}");
                    hits += 1;
                }
                (None, None) => {}
                other => panic!("ray {ray:?}: {other:?}"),
            }
        }
        assert!(hits > 500, "{hits}");
    }

    #[test]
    fn unbounded_shapes_and_cameras_inside_shapes_render() {
        // A ground half-space seen from 1 m: depth 1 on the optical axis, more off it.
        let mut set = ColliderSet::new();
        let mut looks = HashMap::new();
        add(
            &mut set,
            &mut looks,
            ColliderBuilder::new(rapier3d::prelude::SharedShape::halfspace(Vector::Z)),
            Some(look(1)),
        );
        let cam = top_down();
        let r = Renderer::default().render(&cam, &set, &looks);
        assert!(r.instance.as_raw().iter().all(|&id| id == 1));
        assert!((r.frame.depth().get(32, 24) - 1.0).abs() < 1e-3);
        // A camera inside a closed room (a box) sees its inner walls: the wall ahead is 2 m away.
        let mut set = ColliderSet::new();
        let mut looks = HashMap::new();
        add(
            &mut set,
            &mut looks,
            ColliderBuilder::cuboid(2.0, 3.0, 1.5),
            Some(look(9)),
        );
        let cam = camera([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], 32, 24);
        let r = Renderer::default().render(&cam, &set, &looks);
        assert!(r.instance.as_raw().iter().all(|&id| id == 9));
        assert!((r.frame.depth().get(16, 12) - 2.0).abs() < 1e-3);
        // Degenerate cameras give empty or blank images, not panics.
        let mut empty = cam;
        empty.intrinsics.width = 0;
        let r = Renderer::default().render(&empty, &set, &looks);
        assert_eq!((r.frame.width(), r.instance.as_raw().len()), (0, 0));
        let mut broken = cam;
        broken.pose.translation[0] = f64::NAN;
        let r = Renderer::default().render(&broken, &set, &looks);
        assert!(r.frame.depth().as_raw().iter().all(|&d| d == 0.0));
        assert!(r.instance.as_raw().iter().all(|&id| id == 0));
    }

    /// The textured scene of `seed` under the flat scene's light, so only the photographs
    /// differ from the flat render.
    fn textured_only(seed: u64) -> Renderer {
        let styled = Renderer::default().styled(crate::surfaces::SceneStyle::Textured, seed);
        Renderer {
            surfaces: styled.surfaces,
            ..Renderer::default()
        }
    }

    #[test]
    fn photographs_change_the_table_and_wall_only() {
        let (set, looks) = crate::bench::standard_scene();
        let cam = crate::views::default_view(160, 120);
        let flat = Renderer::default().render(&cam, &set, &looks);
        for seed in [0, 1, 2] {
            let tex = textured_only(seed).render(&cam, &set, &looks);
            // Ground truth is untouched: the wall is no instance, the table keeps its id.
            assert_eq!(tex.instance, flat.instance, "seed {seed}");
            let (mut table, mut table_changed, mut wall) = (0, 0, 0);
            for (i, &id) in flat.instance.as_raw().iter().enumerate() {
                let (x, y) = ((i % 160) as u32, (i / 160) as u32);
                let (a, b) = (
                    flat.frame.rgb().get_pixel(x, y),
                    tex.frame.rgb().get_pixel(x, y),
                );
                let (da, db) = (flat.frame.depth().get(x, y), tex.frame.depth().get(x, y));
                match id {
                    crate::bench::TABLE_ID => {
                        table += 1;
                        table_changed += usize::from(a != b);
                        assert_eq!(da, db);
                    }
                    // Where nothing was hit, the wall is seen: a depth beyond the table.
                    0 => {
                        assert!(db > 1.4 && db < 3.0, "({x},{y}): {db}");
                        wall += usize::from(a != b);
                    }
                    // Objects covering the table are exactly as before.
                    _ => assert_eq!((a, da), (b, db), "seed {seed} ({x},{y}) id {id}"),
                }
            }
            assert!(table > 5000, "{table}");
            assert!(table_changed * 10 > table * 9, "{table_changed} of {table}");
            assert!(wall > 100, "{wall}");
        }
    }

    #[test]
    fn textured_frames_are_seeded_and_vary_within_the_light_ranges() {
        use crate::surfaces::{
            AMBIENT_INTENSITY, LIGHT_ELEVATION_DEG, LIGHT_INTENSITY, SceneStyle,
        };
        let (set, looks) = crate::bench::standard_scene();
        let cam = crate::views::default_view(160, 120);
        let render = |seed| {
            Renderer::default()
                .styled(SceneStyle::Textured, seed)
                .render(&cam, &set, &looks)
        };
        let a = render(3);
        assert_eq!(a, render(3));
        assert_ne!(a.frame.rgb(), render(4).frame.rgb());
        // The light on a plain upward face (albedo 0.5): ambient + light · sin(elevation),
        // within the ranges the module documents, and spread over most of them.
        let mut cube = ColliderSet::new();
        let mut cube_looks = HashMap::new();
        add(
            &mut cube,
            &mut cube_looks,
            ColliderBuilder::cuboid(0.2, 0.2, 0.05),
            Some(look(7)),
        );
        let lo = AMBIENT_INTENSITY.0 + LIGHT_INTENSITY.0 * LIGHT_ELEVATION_DEG.0.to_radians().sin();
        let hi = AMBIENT_INTENSITY.1 + LIGHT_INTENSITY.1;
        let decode = srgb_decode_lut();
        let (mut least, mut most) = (f32::INFINITY, f32::NEG_INFINITY);
        for seed in 0..40 {
            let r = Renderer::default().styled(SceneStyle::Textured, seed);
            let shown = r.render(&top_down(), &cube, &cube_looks);
            assert_eq!(shown.instance.get(32, 24), 7);
            let level = shown.frame.rgb().get_pixel(32, 24).0[1];
            let intensity = decode[level as usize] / 0.5;
            let l = normalised(Vector::from(r.light_dir));
            let want = r.ambient + r.light * l.z.max(0.0);
            // One 8-bit level of sRGB near mid-grey is about 1 % in linear light.
            assert!(
                (intensity - want).abs() < 0.02 * want,
                "seed {seed}: {intensity} vs {want}"
            );
            assert!(
                intensity > lo - 0.02 && intensity < hi + 0.02,
                "seed {seed}: {intensity}"
            );
            least = least.min(intensity);
            most = most.max(intensity);
        }
        assert!(
            most - least > 0.5 * (hi - lo),
            "{least}..{most} of {lo}..{hi}"
        );
    }

    #[test]
    fn output_is_the_same_on_any_number_of_threads() {
        let (set, looks) = crate::bench::standard_scene();
        let cam = crate::views::default_view(160, 120);
        let render_on = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| Renderer::default().render(&cam, &set, &looks))
        };
        assert_eq!(render_on(1), render_on(3));
    }

    #[test]
    fn black_out_only_blackens_rgb_and_keeps_depth() {
        let (set, looks) = crate::bench::standard_scene();
        let cam = crate::views::default_view(160, 120);
        let original = Renderer::default().render(&cam, &set, &looks).frame;
        let run = |seed| {
            let mut f = original.clone();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            black_out_patches(&mut f, 5, 20, &mut rng);
            f
        };
        let f = run(1);
        assert_eq!(f, run(1));
        assert_ne!(f, run(2));
        assert_eq!(f.depth(), original.depth());
        let mut black = 0;
        for (p, q) in f.rgb().pixels().zip(original.rgb().pixels()) {
            if p != q {
                assert_eq!(p.0, [0, 0, 0]);
            }
            black += usize::from(p.0 == [0, 0, 0]);
        }
        // At least one full-size patch worth of pixels and at most five.
        assert!((1..=5 * 400).contains(&black), "{black}");
        // Patches larger than the image and empty images are handled, not panics.
        let mut g = original.clone();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        black_out_patches(&mut g, 2, 10_000, &mut rng);
        assert_ne!(g, original);
        let mut empty = Frame::new(RgbImage::new(0, 0), DepthImage::new(0, 0)).unwrap();
        black_out_patches(&mut empty, 3, 5, &mut rng);
    }
}
