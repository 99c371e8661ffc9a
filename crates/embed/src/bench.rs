//! Figures for `dreamitate bench embed`: the per-frame cost of the state on one thread and
//! the cost of a training step, on a synthetic 160×120 frame with two objects (so the bench
//! needs no episode on disk).
//!
//! The flex backend parallelises convolutions and matrix products with rayon, and gemm's
//! `Parallelism::Rayon(0)` takes the *current* pool's thread count, so figures run inside a
//! one-thread rayon pool are one core; the training step runs on the global pool (every core,
//! as training does) and its label says how many threads that was.

use crate::centroid::CentroidConfig;
use crate::error::{EmbedError, Result};
use crate::frame::FrameFit;
use crate::model::{EMBEDDING_FORMAT_VERSION, Embedding, EmbeddingConfig, EmbeddingKind};
use crate::net::{NetConfig, triplet_loss};
use crate::perception::{FrameRef, ObjectObservation, Perception};
use crate::state::{AppearanceEncoder, StateBuilder, StateConfig};
use crate::triplet::TripletConfig;
use crate::tube::{CropConfig, crop};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use dreamitate_core::bench::{Figure, time_ms};
use dreamitate_core::{BBox, Camera, DepthImage, Frame, Intrinsics, Mask, Pose, Rgb, RgbImage};

fn scene() -> Result<(Frame, Camera, Vec<ObjectObservation>)> {
    let (w, h) = (160, 120);
    let boxes = [(60u32, 50u32, 14u32), (90, 45, 14)];
    let inside = |x: u32, y: u32, (bx, by, s): (u32, u32, u32)| {
        (bx..bx + s).contains(&x) && (by..by + s).contains(&y)
    };
    let rgb = RgbImage::from_fn(w, h, |x, y| {
        if inside(x, y, boxes[0]) {
            Rgb([200, 30, 30])
        } else if inside(x, y, boxes[1]) {
            Rgb([30, 40, 190])
        } else {
            Rgb([120, 110, 100])
        }
    });
    let mut depth = DepthImage::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let obj = boxes.iter().any(|b| inside(x, y, *b));
            depth.set(x, y, if obj { 0.75 } else { 0.8 + 0.001 * y as f32 });
        }
    }
    let camera = Camera {
        intrinsics: Intrinsics::from_fov_y(w, h, 50.0),
        pose: Pose::look_at([0.8, 0.0, 0.6], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
        depth_scale: 0.001,
    };
    let obs = ["red", "blue"]
        .iter()
        .zip(boxes)
        .map(|(l, b)| ObjectObservation {
            label: l.to_string(),
            score: 1.0,
            bbox: BBox::new(b.0 as f32, b.1 as f32, b.2 as f32, b.2 as f32),
            mask: Mask::from_fn(w, h, |x, y| inside(x, y, b)),
        })
        .collect();
    Ok((Frame::new(rgb, depth)?, camera, obs))
}

/// Measures the embedding of one crop and φ of a two-object frame on one thread, and one
/// training step (batch 16 triplets) on the machine's cores. With `detector` (a perception
/// source whose cost is the detector's, e.g. the detector with untrained weights: inference
/// costs the same whatever it has learnt), also φ with detection included: the detector runs
/// on the frame, then the state is built from the frame's known masks, so the figure does not
/// depend on what an untrained detector happens to find.
pub fn figures(detector: Option<&dyn Perception>) -> Result<Vec<Figure>> {
    let (frame, camera, obs) = scene()?;
    let net_cfg = NetConfig::default();
    let crop_cfg = CropConfig::default();
    let embedding = Embedding::new(
        EmbeddingConfig {
            format_version: EMBEDDING_FORMAT_VERSION,
            kind: EmbeddingKind::ObjectTubes,
            net: net_cfg,
            crop: crop_cfg,
            frame_fit: FrameFit::Stretch,
            labels: vec!["red".into(), "blue".into()],
            triplet: TripletConfig::default(),
            training: Default::default(),
        },
        net_cfg.init(&Device::flex(), 0)?,
    );
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| EmbedError::Config(format!("thread pool: {e}")))?;
    let c = crop(&frame, &obs[0].bbox, &crop_cfg)?;
    let mut figures = Vec::new();
    let mut failure = None;
    one.install(|| {
        figures.push(time_ms(
            "embed: one 48x48 RGB-D crop (1 thread)",
            5,
            50,
            || {
                if let Err(e) = embedding.embed(std::slice::from_ref(&c)) {
                    failure = Some(e);
                }
            },
        ));
        let builder = StateBuilder::new(
            vec!["red".into(), "blue".into()],
            StateConfig {
                centroid: CentroidConfig::default(),
                ..StateConfig::default()
            },
            Some(&embedding),
        );
        match builder {
            Ok(mut b) => {
                figures.push(time_ms(
                    "embed: phi of a 2-object 160x120 frame, given masks (1 thread)",
                    5,
                    50,
                    || {
                        if let Err(e) = b.update(&frame, &camera, &obs) {
                            failure = Some(e);
                        }
                    },
                ));
                if let Some(d) = detector {
                    let at = FrameRef { view: 0, index: 0 };
                    figures.push(time_ms(
                        "embed: phi of a 2-object 160x120 frame with the detector (1 thread)",
                        5,
                        50,
                        || {
                            let r = d.observe(&frame, at).map_err(Into::into).and_then(|found| {
                                std::hint::black_box(found);
                                b.update(&frame, &camera, &obs)
                            });
                            if let Err(e) = r {
                                failure = Some(e);
                            }
                        },
                    ));
                }
            }
            Err(e) => failure = Some(e),
        }
    });
    if let Some(e) = failure {
        return Err(e);
    }
    // One optimisation step at the default batch, as training runs it (all cores).
    let device = Device::flex().autodiff();
    let mut net = net_cfg.init(&device, 0)?;
    let mut optim = AdamConfig::new().init();
    let s = crop_cfg.size;
    let b = 16;
    let rgb: Vec<f32> = (0..3 * b * 3 * s * s)
        .map(|i| ((i * 7919) % 255) as f32 / 127.5 - 1.0)
        .collect();
    let depth: Vec<f32> = (0..3 * b * s * s)
        .map(|i| ((i * 104_729) % 200) as f32 / 100.0 - 1.0)
        .collect();
    let threads = rayon::current_num_threads();
    figures.push(time_ms(
        format!("embed: TCN training step, 16 triplets ({threads} threads)"),
        2,
        10,
        || {
            let r = Tensor::<4>::from_data(TensorData::new(rgb.clone(), [3 * b, 3, s, s]), &device);
            let d =
                Tensor::<4>::from_data(TensorData::new(depth.clone(), [3 * b, 1, s, s]), &device);
            let e = net.forward(r, d);
            let loss = triplet_loss(
                e.clone().narrow(0, 0, b),
                e.clone().narrow(0, b, b),
                e.narrow(0, 2 * b, b),
                2.0,
            );
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = optim.step(1e-3, net.clone(), grads);
        },
    ));
    Ok(figures)
}
