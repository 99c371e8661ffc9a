//! The `dream` stage of `dreamitate bench`: synthetic images per second, single core.
//!
//! Workload: a textured table background and a bank of three objects (each about a fifth of
//! the image height, as tabletop objects are in the simulated camera), 3 objects per image,
//! the paper's generator ([`DreamConfig::paper`], not the default tuned for the simulator's
//! view) with no edge blending: the mode the Python Cut-Paste-Learn generator is timed in
//! (~0.7 s per 640×480 image on this kind of machine, i.e. ~1.4 images/s).

use crate::bank::{CropSource, ObjectBank};
use crate::coco::write_dataset;
use crate::config::DreamConfig;
use crate::dreamer::Dreamer;
use crate::error::DreamError;
use dreamitate_core::bench::{Figure, rate_per_s};
use dreamitate_core::io::Existing;
use dreamitate_core::{DepthImage, Frame, Mask, Rgb, RgbImage};

/// A `width × height` scene: a textured table on a depth ramp (background) and the same scene
/// with three objects standing apart, plus their masks. Used by the benchmark and the tests.
pub fn demo_scene(width: u32, height: u32) -> (Frame, Frame, Vec<(String, Mask)>) {
    let table = |x: u32, y: u32| {
        let v = 110 + ((x / 8 + y / 8) % 2) as u8 * 20;
        Rgb([v, v - 10, v - 30])
    };
    let table_depth = |y: u32| 1.2 - 0.4 * y as f32 / height as f32;
    let bg_rgb = RgbImage::from_fn(width, height, table);
    let mut bg_depth = DepthImage::new(width, height);
    for y in 0..height {
        for x in 0..width {
            bg_depth.set(x, y, table_depth(y));
        }
    }
    let s = height as f32 / 5.0;
    let (cy, step) = (height as f32 * 0.5, width as f32 / 4.0);
    let shapes: [(&str, [u8; 3], f32); 3] = [
        ("red_block", [200, 40, 40], 1.0),
        ("green_ball", [40, 180, 60], 1.3),
        ("blue_block", [40, 60, 200], 0.8),
    ];
    let mut rgb = bg_rgb.clone();
    let mut depth = bg_depth.clone();
    let mut masks = Vec::new();
    for (k, (name, colour, aspect)) in shapes.iter().enumerate() {
        let cx = step * (k as f32 + 1.0);
        let (hw, hh) = (0.5 * s * aspect, 0.5 * s);
        let round = k == 1;
        let mask = Mask::from_fn(width, height, |x, y| {
            let (dx, dy) = ((x as f32 + 0.5 - cx) / hw, (y as f32 + 0.5 - cy) / hh);
            if round {
                dx * dx + dy * dy <= 1.0
            } else {
                dx.abs() <= 1.0 && dy.abs() <= 1.0
            }
        });
        for (x, y) in mask.pixels() {
            let shade = 1.0 - 0.3 * (y as f32 - (cy - hh)) / (2.0 * hh);
            rgb.put_pixel(x, y, Rgb(colour.map(|c| (c as f32 * shade) as u8)));
            depth.set(x, y, table_depth(y) - 0.04);
        }
        masks.push((name.to_string(), mask));
    }
    let background = Frame::new(bg_rgb, bg_depth).expect("same size by construction");
    let objects = Frame::new(rgb, depth).expect("same size by construction");
    (background, objects, masks)
}

/// The demo scene's bank: one crop per object.
pub fn demo_bank(width: u32, height: u32) -> Result<(ObjectBank, Frame), DreamError> {
    let (background, objects, masks) = demo_scene(width, height);
    let mut bank = ObjectBank::new();
    for (label, mask) in &masks {
        bank.add_crop(label, &objects, mask, CropSource::new("demo scene"))?;
    }
    Ok((bank, background))
}

/// Images per second at 160×120 and 640×480, in memory and written as PNG + COCO, on one core.
pub fn figures() -> Result<Vec<Figure>, DreamError> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| DreamError::Invalid(format!("cannot start a thread pool: {e}")))?;
    let scratch =
        std::env::temp_dir().join(format!("dreamitate-bench-dream-{}", std::process::id()));
    let mut out = Vec::new();
    for (w, h, n_mem, n_disk) in [(160u32, 120u32, 400u64, 100u64), (640, 480, 100, 20)] {
        let (bank, background) = demo_bank(w, h)?;
        for (blur, tag) in [(0.0, "in memory"), (1.0, "in memory, edge blur")] {
            let config = DreamConfig {
                edge_blur_probability: blur,
                ..DreamConfig::paper()
            };
            let dreamer = Dreamer::new(bank.clone(), vec![background.clone()], config, 1)?;
            let mut next = 0u64;
            // Names fit the 56-column table of `dreamitate bench`.
            let name = match (w, blur > 0.0) {
                (640, false) => format!("dream {w}x{h} 3 obj, {tag}, 1 core [Python CPL ~1.4]"),
                _ => format!("dream {w}x{h} 3 obj, {tag}, 1 core"),
            };
            out.push(rate_per_s(name, "images/s", n_mem as f64, 1, 5, || {
                for _ in 0..n_mem {
                    std::hint::black_box(dreamer.sample(next));
                    next += 1;
                }
            }));
        }
        let dreamer = Dreamer::new(bank, vec![background], DreamConfig::paper(), 1)?;
        let mut failure = None;
        let dir = scratch.join(format!("{w}x{h}"));
        let fig = pool.install(|| {
            rate_per_s(
                format!("dream {w}x{h} 3 obj, written as PNG + COCO, 1 core"),
                "images/s",
                n_disk as f64,
                1,
                5,
                || {
                    if let Err(e) =
                        write_dataset(&dir, &dreamer, n_disk, Existing::Replace, &|_| {})
                    {
                        failure = Some(e);
                    }
                },
            )
        });
        let _ = std::fs::remove_dir_all(&scratch);
        if let Some(e) = failure {
            return Err(e);
        }
        out.push(fig);
    }
    Ok(out)
}
