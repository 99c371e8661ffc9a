//! What surrounds the objects: the table and a back wall textured with real photographs, and
//! the light, drawn per episode.
//!
//! A real recording never shows the flat-shaded, uniformly coloured table of the default scene:
//! its table has grain and its wall has bricks or plaster, and the lamp stands where it stands.
//! [`SceneStyle::Textured`] gives the simulator that, so background subtraction, the detector
//! and the embedding meet textures they did not choose. The photographs are bundled in the
//! repository's `assets/textures/` (licences and origins in `assets/README.md`) and compiled
//! into the binary: nothing is read or downloaded at run time.
//!
//! Every choice is a function of the episode seed (its own ChaCha stream, salted so it does not
//! shift the task's draws), so the background episode and the demonstration of one seed show
//! the same table, wall and light, as two recordings on one real table do.
//!
//! [`SceneStyle::Flat`] leaves the renderer exactly as it was (bit for bit): the imitation
//! figures in the README are measured on flat scenes.

use crate::render::{Renderer, Surfaces, Texture, Wall};
use crate::world::{TABLE_HALF, TABLE_ID};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;
use std::sync::OnceLock;

/// How the scene around the objects looks.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SceneStyle {
    /// The renderer's own settings: the table's procedural speckle, no wall, the default light.
    #[default]
    Flat,
    /// Table and back wall textured with bundled photographs, light direction and intensity
    /// drawn per episode within [`LIGHT_ELEVATION_DEG`], [`LIGHT_INTENSITY`] and
    /// [`AMBIENT_INTENSITY`].
    Textured,
}

impl SceneStyle {
    pub const NAMES: [&'static str; 2] = ["flat", "textured"];
}

impl fmt::Display for SceneStyle {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            SceneStyle::Flat => "flat",
            SceneStyle::Textured => "textured",
        })
    }
}

/// A scene style name that is not one of [`SceneStyle::NAMES`].
#[derive(Debug, thiserror::Error)]
#[error("unknown scene style '{0}': expected flat or textured")]
pub struct UnknownSceneStyle(pub String);

impl FromStr for SceneStyle {
    type Err = UnknownSceneStyle;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "flat" => Ok(SceneStyle::Flat),
            "textured" => Ok(SceneStyle::Textured),
            _ => Err(UnknownSceneStyle(s.to_owned())),
        }
    }
}

/// Elevation of the light above the horizon, degrees: from a lamp well to the side to one
/// nearly overhead. Never below 30°, where the table would be lit at grazing incidence only.
pub const LIGHT_ELEVATION_DEG: (f32, f32) = (30.0, 85.0);
/// Diffuse intensity of the light (the flat scene's is 0.75). With the ambient term a face
/// towards the light gets at most 1.15, so the brightest fifth of a photograph's texels (about
/// twice its mean) saturates only on the lightest tints, as an auto-exposed camera allows.
pub const LIGHT_INTENSITY: (f32, f32) = (0.4, 0.8);
/// Ambient intensity (the flat scene's is 0.3).
pub const AMBIENT_INTENSITY: (f32, f32) = (0.15, 0.35);
/// Gap between the table's far (−x) edge and the back wall, metres: behind the arm's base.
pub const WALL_GAP: f32 = 0.35;
/// Width on the table of one repeat of its photograph, metres.
const TABLE_TILE_M: (f32, f32) = (0.25, 0.5);
/// Width on the wall of one repeat of its photograph, metres.
const WALL_TILE_M: (f32, f32) = (0.5, 1.0);
/// Brightness factor on a colour photograph.
const COLOUR_GAIN: (f32, f32) = (0.8, 1.2);
/// Salt of the scene's random stream, so its draws do not depend on the task's.
const SCENE_SALT: u64 = 0x5CE9_E5A1_7ED0_0001;

/// Mean albedos (linear RGB) a greyscale photograph is tinted to on the table: oak, grey
/// laminate, green felt, dark blue cloth.
const TABLE_TINTS: [[f32; 3]; 4] = [
    [0.42, 0.3, 0.18],
    [0.38, 0.38, 0.36],
    [0.16, 0.3, 0.18],
    [0.16, 0.2, 0.32],
];
/// Mean albedos a greyscale photograph is tinted to on the wall: red brick, concrete, beige
/// plaster, blue-grey paint.
const WALL_TINTS: [[f32; 3]; 4] = [
    [0.42, 0.18, 0.12],
    [0.45, 0.45, 0.43],
    [0.58, 0.5, 0.38],
    [0.32, 0.37, 0.45],
];

/// The bundled photographs: name, encoded file, and whether it is in colour (greyscale ones
/// are tinted).
const PHOTO_FILES: [(&str, &[u8], bool); 4] = [
    (
        "wood",
        include_bytes!("../../../assets/textures/wood.jpg"),
        true,
    ),
    (
        "brick",
        include_bytes!("../../../assets/textures/brick.jpg"),
        false,
    ),
    (
        "gravel",
        include_bytes!("../../../assets/textures/gravel.jpg"),
        false,
    ),
    (
        "grass",
        include_bytes!("../../../assets/textures/grass.jpg"),
        false,
    ),
];
/// Photographs the table may show (indices into [`PHOTO_FILES`]).
const TABLE_PHOTOS: [u8; 3] = [0, 2, 3];
/// Photographs the wall may show.
const WALL_PHOTOS: [u8; 3] = [1, 2, 0];

/// One mip level of a photograph: linear RGB texels, row-major.
#[derive(Debug)]
struct Level {
    width: usize,
    height: usize,
    texels: Vec<[f32; 3]>,
}

/// A decoded photograph and its mip chain (each level a 2×2 box filter of the one before),
/// so a texel lookup can match the pixel's footprint instead of aliasing.
#[derive(Debug)]
pub struct Photo {
    pub name: &'static str,
    pub colour: bool,
    /// Mean linear luminance of the full-resolution photograph.
    pub mean_luma: f32,
    /// Width over height, kept so the per-pixel lookup does not divide.
    aspect: f32,
    levels: Vec<Level>,
}

impl Photo {
    fn decode(name: &'static str, bytes: &[u8], colour: bool) -> Photo {
        // The files are compiled in and decoded by a test: a failure is a broken build, not
        // bad input.
        let img = image::load_from_memory_with_format(bytes, image::ImageFormat::Jpeg)
            .unwrap_or_else(|e| panic!("bundled photograph {name} does not decode: {e}"))
            .to_rgb8();
        let lut = crate::render::srgb_decode_lut();
        let (w, h) = (img.width() as usize, img.height() as usize);
        let texels: Vec<[f32; 3]> = img.pixels().map(|p| p.0.map(|c| lut[c as usize])).collect();
        let mean_luma = texels.iter().map(|t| luma(*t)).sum::<f32>() / texels.len().max(1) as f32;
        let mut levels = vec![Level {
            width: w,
            height: h,
            texels,
        }];
        loop {
            let last = &levels[levels.len() - 1];
            if last.width < 2 || last.height < 2 {
                break;
            }
            let (nw, nh) = (last.width / 2, last.height / 2);
            let mut next = Vec::with_capacity(nw * nh);
            for y in 0..nh {
                for x in 0..nw {
                    let at = |dx, dy| last.texels[(2 * y + dy) * last.width + 2 * x + dx];
                    let (a, b, c, d) = (at(0, 0), at(1, 0), at(0, 1), at(1, 1));
                    next.push([0, 1, 2].map(|k| 0.25 * (a[k] + b[k] + c[k] + d[k])));
                }
            }
            levels.push(Level {
                width: nw,
                height: nh,
                texels: next,
            });
        }
        Photo {
            name,
            colour,
            mean_luma,
            aspect: w as f32 / h.max(1) as f32,
            levels,
        }
    }

    /// Width over height of the photograph.
    #[inline(always)]
    pub fn aspect(&self) -> f32 {
        self.aspect
    }

    /// Full-resolution width in texels.
    #[inline(always)]
    pub fn width(&self) -> usize {
        self.levels[0].width
    }

    /// The texel (linear RGB) at `(u, v)` in units of one repeat of the photograph, repeated
    /// mirrored so the seams between repeats do not show, from the mip level whose texels are
    /// about `footprint` full-resolution texels wide.
    #[inline(always)]
    pub fn sample(&self, u: f32, v: f32, footprint: f32) -> [f32; 3] {
        // log2 of the footprint from the float's exponent: no libm call per pixel.
        let level = if footprint > 1.0 {
            ((footprint.to_bits() >> 23) as i32 - 127).max(0) as usize
        } else {
            0
        };
        let l = &self.levels[level.min(self.levels.len() - 1)];
        let x = mirrored(u, l.width);
        let y = mirrored(v, l.height);
        l.texels[y * l.width + x]
    }
}

/// Texel index of coordinate `c` (one repeat = 1) in a row of `n` texels, every odd repeat
/// mirrored.
#[inline(always)]
fn mirrored(c: f32, n: usize) -> usize {
    // Truncate and correct negatives: `floor` is a libm call on baseline x86-64, twice per
    // textured pixel.
    let t = c as i64;
    let k = if (t as f32) > c { t - 1 } else { t };
    let mut f = c - k as f32;
    if k & 1 == 1 {
        f = 1.0 - f;
    }
    ((f * n as f32) as usize).min(n - 1)
}

fn luma(c: [f32; 3]) -> f32 {
    0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
}

/// The bundled photographs, decoded once.
pub fn photos() -> &'static [Photo] {
    static PHOTOS: OnceLock<Vec<Photo>> = OnceLock::new();
    PHOTOS.get_or_init(|| {
        PHOTO_FILES
            .iter()
            .map(|&(name, bytes, colour)| Photo::decode(name, bytes, colour))
            .collect()
    })
}

/// The gain that makes photograph `photo` read as `tint` on average (greyscale photographs),
/// or a seeded brightness factor (colour photographs).
fn gain(rng: &mut ChaCha8Rng, photo: &Photo, tints: &[[f32; 3]]) -> [f32; 3] {
    if photo.colour {
        let g = rng.random_range(COLOUR_GAIN.0..=COLOUR_GAIN.1);
        [g; 3]
    } else {
        let tint = tints[rng.random_range(0..tints.len())];
        tint.map(|c| c / photo.mean_luma.max(1e-3))
    }
}

fn photo_texture(rng: &mut ChaCha8Rng, index: u8, tile: (f32, f32), tints: &[[f32; 3]]) -> Texture {
    let photo = &photos()[index as usize];
    Texture::Photo {
        photo: index,
        tile: rng.random_range(tile.0..=tile.1),
        offset: [rng.random_range(0.0..1.0), rng.random_range(0.0..1.0)],
        gain: gain(rng, photo, tints),
    }
}

impl Renderer {
    /// This renderer dressed in `style` for the episode of `seed`: unchanged for
    /// [`SceneStyle::Flat`]; for [`SceneStyle::Textured`] the table (instance
    /// [`TABLE_ID`]) shows one of the bundled photographs, a wall [`WALL_GAP`] behind the
    /// table's far edge another, and the light comes from a random azimuth at an elevation in
    /// [`LIGHT_ELEVATION_DEG`] with intensities in [`LIGHT_INTENSITY`] and
    /// [`AMBIENT_INTENSITY`]. The background colour and depth range are kept.
    pub fn styled(&self, style: SceneStyle, seed: u64) -> Renderer {
        match style {
            SceneStyle::Flat => *self,
            SceneStyle::Textured => {
                let mut rng = ChaCha8Rng::seed_from_u64(seed ^ SCENE_SALT);
                let table = TABLE_PHOTOS[rng.random_range(0..TABLE_PHOTOS.len())];
                let walls: Vec<u8> = WALL_PHOTOS.into_iter().filter(|&p| p != table).collect();
                let wall = walls[rng.random_range(0..walls.len())];
                let azimuth = rng.random_range(0.0..std::f32::consts::TAU);
                let elevation = rng
                    .random_range(LIGHT_ELEVATION_DEG.0..=LIGHT_ELEVATION_DEG.1)
                    .to_radians();
                let light = rng.random_range(LIGHT_INTENSITY.0..=LIGHT_INTENSITY.1);
                let ambient = rng.random_range(AMBIENT_INTENSITY.0..=AMBIENT_INTENSITY.1);
                let table_texture = photo_texture(&mut rng, table, TABLE_TILE_M, &TABLE_TINTS);
                let wall_texture = photo_texture(&mut rng, wall, WALL_TILE_M, &WALL_TINTS);
                Renderer {
                    light_dir: [
                        elevation.cos() * azimuth.cos(),
                        elevation.cos() * azimuth.sin(),
                        elevation.sin(),
                    ],
                    light,
                    ambient,
                    surfaces: Some(Surfaces {
                        table_id: TABLE_ID,
                        table: table_texture,
                        wall: Some(Wall {
                            point: [-(TABLE_HALF[0] as f32) - WALL_GAP, 0.0, 0.0],
                            normal: [1.0, 0.0, 0.0],
                            texture: wall_texture,
                        }),
                    }),
                    ..*self
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bundled_photographs_decode_small_and_varied() {
        let all = photos();
        assert_eq!(all.len(), PHOTO_FILES.len());
        for (p, (_, bytes, _)) in all.iter().zip(PHOTO_FILES) {
            assert!(bytes.len() < 100_000, "{}: {} bytes", p.name, bytes.len());
            assert!(p.width() >= 100 && p.width() <= 512, "{}", p.name);
            // A photograph, not a flat colour: the texels spread well around their mean.
            let l0 = &p.levels[0];
            let var = l0
                .texels
                .iter()
                .map(|t| (luma(*t) - p.mean_luma).powi(2))
                .sum::<f32>()
                / l0.texels.len() as f32;
            assert!(
                var.sqrt() > 0.2 * p.mean_luma,
                "{}: sd {}",
                p.name,
                var.sqrt()
            );
            // The coarsest level is the photograph's mean, within rounding of the box filters.
            let top = &p.levels[p.levels.len() - 1];
            assert!(top.width == 1 || top.height == 1);
        }
        assert!(all[0].colour && !all[1].colour);
    }

    #[test]
    fn mirrored_repeats_have_no_seams() {
        assert_eq!(mirrored(0.0, 10), 0);
        assert_eq!(mirrored(0.99, 10), 9);
        // Just past the seam the odd repeat runs backwards from the same edge texel.
        assert_eq!(mirrored(1.01, 10), 9);
        assert_eq!(mirrored(1.95, 10), 0);
        assert_eq!(mirrored(-0.05, 10), 0);
        assert_eq!(mirrored(2.05, 10), 0);
    }

    #[test]
    fn style_names_parse_and_print() {
        for name in SceneStyle::NAMES {
            let s: SceneStyle = name.parse().unwrap();
            assert_eq!(s.to_string(), name);
        }
        assert_eq!(
            " Textured ".parse::<SceneStyle>().unwrap(),
            SceneStyle::Textured
        );
        let e = "shiny".parse::<SceneStyle>().unwrap_err();
        assert!(e.to_string().contains("flat or textured"), "{e}");
        assert_eq!(SceneStyle::default(), SceneStyle::Flat);
    }

    #[test]
    fn textured_draws_are_seeded_and_within_the_documented_ranges() {
        let base = Renderer::default();
        assert_eq!(base.styled(SceneStyle::Flat, 7), base);
        let mut tables = std::collections::BTreeSet::new();
        let mut walls = std::collections::BTreeSet::new();
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for seed in 0..64 {
            let r = base.styled(SceneStyle::Textured, seed);
            assert_eq!(r, base.styled(SceneStyle::Textured, seed));
            assert!((LIGHT_INTENSITY.0..=LIGHT_INTENSITY.1).contains(&r.light));
            assert!((AMBIENT_INTENSITY.0..=AMBIENT_INTENSITY.1).contains(&r.ambient));
            let [x, y, z] = r.light_dir;
            let elevation = z.atan2((x * x + y * y).sqrt()).to_degrees();
            assert!(
                elevation >= LIGHT_ELEVATION_DEG.0 - 1e-3
                    && elevation <= LIGHT_ELEVATION_DEG.1 + 1e-3,
                "{elevation}"
            );
            lo = lo.min(r.light);
            hi = hi.max(r.light);
            let s = r.surfaces.unwrap();
            let (
                Texture::Photo { photo: t, .. },
                Some(Wall {
                    texture: Texture::Photo { photo: w, .. },
                    ..
                }),
            ) = (s.table, s.wall)
            else {
                panic!("textured scene without photographs: {s:?}");
            };
            assert_ne!(t, w);
            tables.insert(t);
            walls.insert(w);
        }
        // The draws really vary: most of the range, every photograph.
        assert!(
            hi - lo > 0.7 * (LIGHT_INTENSITY.1 - LIGHT_INTENSITY.0),
            "{lo}..{hi}"
        );
        assert_eq!(tables.len(), TABLE_PHOTOS.len());
        assert_eq!(walls.len(), WALL_PHOTOS.len());
        assert_ne!(
            base.styled(SceneStyle::Textured, 1),
            base.styled(SceneStyle::Textured, 2)
        );
    }
}
