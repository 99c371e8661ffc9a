//! Rendering benchmark: frames per second of the ray-cast camera on a standard tabletop scene.
//!
//! The scene is built here from colliders directly (not from the task code) so the figure
//! measures the renderer alone and stays comparable as the tasks evolve: a table, five 5 cm
//! cubes, a bowl made of 13 convex parts, and a 7-link arm of boxes and capsules with a gripper,
//! seen from the default view. The reference is PyBullet's TinyRenderer on the same scene and
//! view (`bench/reference/pybullet_render.py`, optional, run by hand): it renders RGB, depth and
//! segmentation on one core, like the figures here.

use crate::render::{Appearance, Renderer, Texture};
use crate::sensor::{Sensor, SensorError, SensorInfo, SensorModel};
use crate::surfaces::SceneStyle;
use crate::views::default_view;
use dreamitate_core::bench::{Figure, rate_per_s};
use rapier3d::math::{Pose, Rot3, Vector};
use rapier3d::prelude::{ColliderBuilder, ColliderHandle, ColliderSet, SharedShape};
use std::collections::HashMap;
use std::hint::black_box;

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("could not build a {threads}-thread pool for the benchmark: {source}")]
    Pool {
        threads: usize,
        source: rayon::ThreadPoolBuildError,
    },
    #[error(transparent)]
    Sensor(#[from] SensorError),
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

/// Render rates of the standard scene at 160×120, 320×240 and 640×480: on one core (a
/// one-thread rayon pool, the figure the target and the PyBullet reference are about),
/// then on every core of the global pool when there is more than one; the same on one core with
/// the RealSense sensor model applied to every frame (what a recording with `--sensor
/// realsense` costs); the textured scene ([`SceneStyle::Textured`], seed [`TEXTURED_SEED`]) on
/// one core without and with the sensor; plus the cost of the amodal boxes of the six task
/// objects. 640×480 takes a quarter of the frames per run, so a run lasts about as long as at
/// 320×240. `quick` takes fewer frames and runs (for smoke tests).
pub fn figures(quick: bool) -> Result<Vec<Figure>, BenchError> {
    let (colliders, looks) = standard_scene();
    let flat = Renderer::default();
    let textured = flat.styled(SceneStyle::Textured, TEXTURED_SEED);
    let (base_frames, warmup, runs) = if quick { (8, 1, 3) } else { (200, 1, 7) };
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|source| BenchError::Pool { threads: 1, source })?;
    let all = rayon::current_num_threads();
    let mut figures = Vec::new();
    for (w, h) in [(160u32, 120u32), (320, 240), (640, 480)] {
        let frames = if w * h > 320 * 240 {
            (base_frames / 4).max(2)
        } else {
            base_frames
        };
        let camera = default_view(w, h);
        let measure = |label: String, renderer: &Renderer| {
            rate_per_s(label, "fps", frames as f64, warmup, runs, || {
                for _ in 0..frames {
                    black_box(renderer.render(&camera, &colliders, &looks));
                }
            })
        };
        figures.push(one.install(|| {
            measure(
                format!("render {w}x{h}, 1 core (ref. PyBullet TinyRenderer)"),
                &flat,
            )
        }));
        if all > 1 {
            figures.push(measure(format!("render {w}x{h}, {all} cores"), &flat));
        }
        figures
            .push(one.install(|| measure(format!("render {w}x{h} textured, 1 core"), &textured)));
        let realsense = SensorInfo {
            model: SensorModel::RealSense,
            jpeg_quality: None,
        };
        for (scene, renderer) in [("", &flat), (" textured", &textured)] {
            let mut sensor = Sensor::new(realsense, 0, 0)?;
            let mut failed = None;
            figures.push(one.install(|| {
                rate_per_s(
                    format!("render {w}x{h}{scene} + realsense sensor, 1 core"),
                    "fps",
                    frames as f64,
                    warmup,
                    runs,
                    || {
                        for i in 0..frames {
                            let mut frame = renderer.render(&camera, &colliders, &looks).frame;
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
    }
    let frames = base_frames;
    let camera = default_view(160, 120);
    let ids: Vec<u16> = (FIRST_CUBE_ID..FIRST_CUBE_ID + 5)
        .chain([BOWL_ID])
        .collect();
    figures.push(one.install(|| {
        rate_per_s(
            "amodal silhouettes of 6 objects 160x120, 1 core",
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
        let figs = figures(true).unwrap();
        assert!(figs.len() >= 13);
        assert!(figs.iter().any(|f| f.name.contains("realsense")));
        assert!(
            figs.iter()
                .any(|f| f.name.contains("640x480 textured + realsense"))
        );
        for f in figs {
            assert!(f.median > 0.0 && f.median.is_finite(), "{f:?}");
            assert_eq!(f.runs, 3);
        }
    }
}
