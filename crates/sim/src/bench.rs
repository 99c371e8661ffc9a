//! Rendering benchmark: frames per second of the ray-cast camera on a standard tabletop scene.
//!
//! The scene is built here from colliders directly (not from the task code) so the figure
//! measures the renderer alone and stays comparable as the tasks evolve: a table, five 5 cm
//! cubes, a bowl made of 13 convex parts, and a 7-link arm of boxes and capsules with a gripper,
//! seen from the default view. The reference is PyBullet's TinyRenderer on the same scene and
//! view (`bench/reference/pybullet_render.py`, optional): it renders RGB, depth and segmentation
//! on one core. `dreamitate bench render` runs it beside ours, repetition by repetition, through
//! the [`Reference`] callback of [`target_figures`].

use crate::render::{Appearance, Renderer, Texture};
use crate::sensor::{Sensor, SensorError, SensorInfo, SensorModel};
use crate::surfaces::SceneStyle;
use crate::views::default_view;
use dreamitate_core::bench::{Figure, rate_per_s};
use rapier3d::math::{Pose, Rot3, Vector};
use rapier3d::prelude::{ColliderBuilder, ColliderHandle, ColliderSet, SharedShape};
use std::collections::HashMap;
use std::hint::black_box;
use std::time::Instant;

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("could not build a {threads}-thread pool for the benchmark: {source}")]
    Pool {
        threads: usize,
        source: rayon::ThreadPoolBuildError,
    },
    #[error(transparent)]
    Sensor(#[from] SensorError),
    #[error("the reference renderer could not be measured: {0}")]
    Reference(String),
}

/// Instance ids of the standard scene.
pub const TABLE_ID: u16 = 1;
pub const ARM_ID: u16 = 2;
/// Cubes are `FIRST_CUBE_ID..FIRST_CUBE_ID + 5`.
pub const FIRST_CUBE_ID: u16 = 10;
pub const BOWL_ID: u16 = 20;

/// The standard benchmark scene: colliders and how each looks.
pub fn standard_scene() -> (ColliderSet, HashMap<ColliderHandle, Appearance>) {
    let mut set = ColliderSet::new();
    let mut looks = HashMap::new();
    let mut add = |builder: ColliderBuilder, look: Appearance| {
        let h = set.insert(builder.build());
        looks.insert(h, look);
    };
    let plain = |instance_id, colour| Appearance {
        instance_id,
        colour,
        texture: Texture::Plain,
    };

    // Table: 1.2 m × 0.9 m, top at z = 0.
    add(
        ColliderBuilder::cuboid(0.6, 0.45, 0.025).translation(Vector::new(0.0, 0.0, -0.025)),
        Appearance {
            instance_id: TABLE_ID,
            colour: [0.45, 0.32, 0.2],
            texture: Texture::Checker {
                cell: 0.1,
                colour: [0.38, 0.27, 0.17],
            },
        },
    );

    // Five cubes, turned about z, with every kind of texture.
    let cubes: [([f32; 3], f32, [f32; 3], Texture); 5] = [
        ([0.1, -0.15, 0.025], 0.3, [0.8, 0.1, 0.1], Texture::Plain),
        (
            [0.2, 0.1, 0.025],
            -0.5,
            [0.1, 0.2, 0.8],
            Texture::Stripes {
                width: 0.01,
                colour: [0.9, 0.9, 0.9],
            },
        ),
        (
            [-0.1, 0.2, 0.025],
            0.9,
            [0.1, 0.7, 0.2],
            Texture::Speckle {
                amount: 0.3,
                seed: 3,
            },
        ),
        (
            [0.0, -0.3, 0.025],
            0.0,
            [0.9, 0.8, 0.1],
            Texture::Checker {
                cell: 0.0125,
                colour: [0.2, 0.2, 0.2],
            },
        ),
        // Stacked on the first cube.
        ([0.1, -0.15, 0.075], 0.7, [0.7, 0.2, 0.7], Texture::Plain),
    ];
    for (i, (p, yaw, colour, texture)) in cubes.into_iter().enumerate() {
        add(
            ColliderBuilder::cuboid(0.025, 0.025, 0.025).position(Pose::from_parts(
                Vector::from(p),
                Rot3::from_rotation_z(yaw),
            )),
            Appearance {
                instance_id: FIRST_CUBE_ID + i as u16,
                colour,
                texture,
            },
        );
    }

    // Bowl at (0.15, 0.25): a square base and 12 wall slabs around it, one compound collider.
    let mut parts = vec![(
        Pose::translation(0.0, 0.0, 0.005),
        SharedShape::cuboid(0.05, 0.05, 0.005),
    )];
    for k in 0..12 {
        let a = k as f32 * std::f32::consts::TAU / 12.0;
        parts.push((
            Pose::from_parts(
                Vector::new(0.065 * a.cos(), 0.065 * a.sin(), 0.03),
                Rot3::from_rotation_z(a),
            ),
            SharedShape::cuboid(0.005, 0.018, 0.03),
        ));
    }
    add(
        ColliderBuilder::compound(parts).translation(Vector::new(0.15, 0.25, 0.0)),
        plain(BOWL_ID, [0.9, 0.5, 0.1]),
    );

    // Arm: base box behind the table area, six capsule links bending over the table, gripper.
    let grey = [0.7, 0.7, 0.72];
    add(
        ColliderBuilder::cuboid(0.08, 0.08, 0.08).translation(Vector::new(-0.5, 0.0, 0.08)),
        plain(ARM_ID, [0.3, 0.3, 0.32]),
    );
    let joints = [
        [-0.5, 0.0, 0.16],
        [-0.5, 0.0, 0.36],
        [-0.42, 0.02, 0.55],
        [-0.28, 0.04, 0.63],
        [-0.12, 0.05, 0.58],
        [0.0, 0.05, 0.45],
        [0.03, 0.05, 0.3],
    ];
    for pair in joints.windows(2) {
        add(
            ColliderBuilder::capsule_from_endpoints(
                Vector::from(pair[0]),
                Vector::from(pair[1]),
                0.05,
            ),
            plain(ARM_ID, grey),
        );
    }
    add(
        ColliderBuilder::cuboid(0.02, 0.06, 0.015).translation(Vector::new(0.03, 0.05, 0.24)),
        plain(ARM_ID, [0.2, 0.2, 0.2]),
    );
    for side in [-1.0, 1.0] {
        add(
            ColliderBuilder::cuboid(0.01, 0.006, 0.03).translation(Vector::new(
                0.03,
                0.05 + side * 0.045,
                0.195,
            )),
            plain(ARM_ID, [0.2, 0.2, 0.2]),
        );
    }
    (set, looks)
}

/// Seed of the textured scene the benchmark renders (table, wall and light of
/// [`SceneStyle::Textured`]).
pub const TEXTURED_SEED: u64 = 0;

/// The resolutions the figures are taken at.
pub const RESOLUTIONS: [(u32, u32); 3] = [(160, 120), (320, 240), (640, 480)];

/// A renderer measured in the same run as ours, run by run: frames per second of one run of
/// `frames` frames at `width`×`height`, or why it could not be measured.
pub type Reference<'a> = &'a mut dyn FnMut(u32, u32, usize) -> Result<f64, String>;

/// Frames per run at `w`×`h`: 640×480 takes a quarter of the frames, so a run lasts about as
/// long as at 320×240.
fn frames_at(base: usize, w: u32, h: u32) -> usize {
    if w * h > 320 * 240 {
        (base / 4).max(2)
    } else {
        base
    }
}

/// The figures the renderer's speed target is about, at 160×120, 320×240 and 640×480: the
/// standard scene rendered with the RealSense sensor model applied to every frame (what a
/// recording with `--sensor realsense` costs) on a one-thread and on a two-thread rayon pool,
/// and, when `reference` is given, PyBullet's TinyRenderer on the same scene and view in the
/// same run. Every repetition measures ours on one thread, ours on two and the reference one
/// after the other, so a change of the machine's load between repetitions hits all three
/// alike; the ratios (ours / reference, two threads / one) are taken per repetition and
/// summarised like the rates. `quick` takes fewer frames and runs (for smoke tests).
pub fn target_figures(
    quick: bool,
    mut reference: Option<Reference<'_>>,
) -> Result<Vec<Figure>, BenchError> {
    let (colliders, looks) = standard_scene();
    let renderer = Renderer::default();
    let (base_frames, runs) = if quick { (8, 3) } else { (200, 7) };
    let pool = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|source| BenchError::Pool { threads, source })
    };
    let (one, two) = (pool(1)?, pool(2)?);
    let realsense = SensorInfo {
        model: SensorModel::RealSense,
        jpeg_quality: None,
    };
    let mut figures = Vec::new();
    for (w, h) in RESOLUTIONS {
        let frames = frames_at(base_frames, w, h);
        let camera = default_view(w, h);
        let mut sensor = Sensor::new(realsense, 0, 0)?;
        let mut index = 0u64;
        let mut run = |pool: &rayon::ThreadPool| -> Result<f64, BenchError> {
            pool.install(|| {
                let t = Instant::now();
                for _ in 0..frames {
                    let mut frame = renderer.render(&camera, &colliders, &looks).frame;
                    sensor.apply(&camera, &mut frame, index)?;
                    index += 1;
                    black_box(frame);
                }
                Ok(frames as f64 / t.elapsed().as_secs_f64())
            })
        };
        // Warm-up: buffers sized, tables built, pool threads started.
        run(&one)?;
        run(&two)?;
        let (mut ours1, mut ours2, mut theirs) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..runs {
            ours1.push(run(&one)?);
            ours2.push(run(&two)?);
            if let Some(r) = reference.as_mut() {
                theirs.push(r(w, h, frames).map_err(BenchError::Reference)?);
            }
        }
        let ratio =
            |a: &[f64], b: &[f64]| -> Vec<f64> { a.iter().zip(b).map(|(x, y)| x / y).collect() };
        let name = |what: &str| format!("render {w}x{h} + realsense, {what}");
        figures.push(Figure::from_values(name("1 thread"), "fps", &ours1));
        figures.push(Figure::from_values(name("2 threads"), "fps", &ours2));
        figures.push(Figure::from_values(
            name("2 threads / 1 thread"),
            "x",
            &ratio(&ours2, &ours1),
        ));
        if !theirs.is_empty() {
            figures.push(Figure::from_values(
                format!("PyBullet TinyRenderer {w}x{h}, 1 thread (same run)"),
                "fps",
                &theirs,
            ));
            figures.push(Figure::from_values(
                name("1 thread / TinyRenderer"),
                "x",
                &ratio(&ours1, &theirs),
            ));
            figures.push(Figure::from_values(
                name("2 threads / TinyRenderer"),
                "x",
                &ratio(&ours2, &theirs),
            ));
        }
    }
    Ok(figures)
}

/// [`target_figures`] followed by the figures that show where the time goes, on one thread:
/// the render alone, the textured scene ([`SceneStyle::Textured`], seed [`TEXTURED_SEED`]) with
/// the sensor, and the amodal boxes of the six task objects.
pub fn figures(quick: bool, reference: Option<Reference<'_>>) -> Result<Vec<Figure>, BenchError> {
    let mut figures = target_figures(quick, reference)?;
    let (colliders, looks) = standard_scene();
    let flat = Renderer::default();
    let textured = flat.styled(SceneStyle::Textured, TEXTURED_SEED);
    let (base_frames, warmup, runs) = if quick { (8, 1, 3) } else { (200, 1, 7) };
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|source| BenchError::Pool { threads: 1, source })?;
    let realsense = SensorInfo {
        model: SensorModel::RealSense,
        jpeg_quality: None,
    };
    for (w, h) in RESOLUTIONS {
        let frames = frames_at(base_frames, w, h);
        let camera = default_view(w, h);
        figures.push(one.install(|| {
            rate_per_s(
                format!("render {w}x{h} (no sensor), 1 thread"),
                "fps",
                frames as f64,
                warmup,
                runs,
                || {
                    for _ in 0..frames {
                        black_box(flat.render(&camera, &colliders, &looks));
                    }
                },
            )
        }));
        let mut sensor = Sensor::new(realsense, 0, 0)?;
        let mut failed = None;
        figures.push(one.install(|| {
            rate_per_s(
                format!("render {w}x{h} textured + realsense, 1 thread"),
                "fps",
                frames as f64,
                warmup,
                runs,
                || {
                    for i in 0..frames {
                        let mut frame = textured.render(&camera, &colliders, &looks).frame;
                        if let Err(e) = sensor.apply(&camera, &mut frame, i as u64) {
                            failed = Some(e);
                        }
                        black_box(frame);
                    }
                },
            )
        }));
        if let Some(e) = failed {
            return Err(e.into());
        }
    }
    let frames = base_frames;
    let camera = default_view(160, 120);
    let ids: Vec<u16> = (FIRST_CUBE_ID..FIRST_CUBE_ID + 5)
        .chain([BOWL_ID])
        .collect();
    figures.push(one.install(|| {
        rate_per_s(
            "amodal silhouettes of 6 objects 160x120, 1 thread",
            "frames/s",
            frames as f64,
            warmup,
            runs,
            || {
                for _ in 0..frames {
                    black_box(flat.silhouettes(&camera, &colliders, &looks, &ids));
                }
            },
        )
    }));
    Ok(figures)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standard_scene_shows_every_object() {
        let (colliders, looks) = standard_scene();
        let r = Renderer::default().render(&default_view(160, 120), &colliders, &looks);
        let ids = r.instance.as_raw();
        for id in [TABLE_ID, ARM_ID, BOWL_ID]
            .into_iter()
            .chain(FIRST_CUBE_ID..FIRST_CUBE_ID + 5)
        {
            assert!(ids.contains(&id), "instance {id} not visible");
        }
        // Some background is visible above the table's far edge.
        assert!(ids.contains(&0));
    }

    #[test]
    fn quick_figures_are_positive_rates() {
        let figs = figures(true, None).unwrap();
        // Three target figures and two more per resolution, and the silhouettes.
        assert_eq!(figs.len(), 3 * 3 + 3 * 2 + 1);
        assert_eq!(figs[0].name, "render 160x120 + realsense, 1 thread");
        assert_eq!(figs[7].name, "render 640x480 + realsense, 2 threads");
        assert!(
            figs.iter()
                .any(|f| f.name.contains("640x480 textured + realsense"))
        );
        for f in figs {
            assert!(f.median > 0.0 && f.median.is_finite(), "{f:?}");
            assert_eq!(f.runs, 3);
        }
    }

    #[test]
    fn the_reference_runs_between_our_runs_and_gives_the_ratios() {
        // A stand-in reference that reports 10 fps and records what it was asked for.
        let mut asked = Vec::new();
        let mut reference = |w: u32, h: u32, frames: usize| {
            asked.push((w, h, frames));
            Ok(10.0)
        };
        let figs = target_figures(true, Some(&mut reference)).unwrap();
        let want: Vec<_> = [(160, 120, 8), (320, 240, 8), (640, 480, 2)]
            .into_iter()
            .flat_map(|a| [a; 3])
            .collect();
        assert_eq!(asked, want);
        assert_eq!(figs.len(), 3 * 6);
        let (ours, theirs, ratio) = (&figs[0], &figs[3], &figs[4]);
        assert_eq!(theirs.median, 10.0);
        assert_eq!(
            ratio.name,
            "render 160x120 + realsense, 1 thread / TinyRenderer"
        );
        // Per-repetition ratios: their median lies within the range of ours / 10.
        assert!(
            ratio.median >= ours.min / 10.0 && ratio.median <= ours.max / 10.0,
            "{ratio:?} {ours:?}"
        );
        let mut failing = |_: u32, _: u32, _: usize| Err("no python".to_string());
        assert!(matches!(
            target_figures(true, Some(&mut failing)),
            Err(BenchError::Reference(m)) if m == "no python"
        ));
    }
}
