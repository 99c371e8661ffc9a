//! Time-contrastive training of the two-stream network on tubes (object tubes, or whole-frame
//! tubes for the frame-wide baseline), each view's tube separately.

use crate::error::{EmbedError, Result};
use crate::frame::{FrameFit, View, ViewRange, random_views, warp_crop};
use crate::model::{
    EMBEDDING_FORMAT_VERSION, Embedding, EmbeddingConfig, EmbeddingKind, TrainingSummary,
    batch_tensors, embed_with,
};
use crate::net::{NetConfig, TcnNet, triplet_loss};
use crate::triplet::{Triplet, TripletConfig, TripletSampler, time_order_accuracy};
use crate::tube::{Crop, CropConfig, Tube};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::Device;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::ops::ControlFlow;
use std::time::Instant;

/// Optimisation settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub steps: usize,
    /// Triplets per step.
    pub batch: usize,
    pub learning_rate: f64,
    pub seed: u64,
    pub triplet: TripletConfig,
    /// Triplets drawn to measure time-ordering accuracy after training.
    pub eval_samples: usize,
    /// Train on this many views of the tubes ([`crate::frame::random_views`]: each tube as it
    /// is, then random warps of it; the frame-wide baseline's 100 views of the
    /// demonstration); 0 trains on the tubes as they are.
    #[serde(default)]
    pub views: usize,
    #[serde(default)]
    pub view_range: ViewRange,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            steps: 600,
            batch: 16,
            learning_rate: 1e-3,
            seed: 0,
            triplet: TripletConfig::default(),
            eval_samples: 2000,
            views: 0,
            view_range: ViewRange::default(),
        }
    }
}

/// Most triplets a training step takes, checked before anything is allocated.
pub const MAX_BATCH: usize = 1024;

/// Progress after each step: (step, loss). Returning `Break` stops the training there (a
/// user's Ctrl-C): [`train`] then fails with [`EmbedError::Stopped`] and returns no model, so
/// a caller cannot save a half-trained network by mistake.
pub type Progress<'a> = &'a mut dyn FnMut(usize, f32) -> ControlFlow<()>;

/// Everything the training produced: the model and the per-step losses.
pub struct Trained {
    pub embedding: Embedding,
    pub losses: Vec<f32>,
}

/// Trains a network on `tubes` and measures time ordering on them and on `heldout` tubes.
#[allow(clippy::too_many_arguments)]
pub fn train(
    tubes: &[Tube],
    heldout: &[Tube],
    kind: EmbeddingKind,
    labels: Vec<String>,
    net_config: NetConfig,
    crop: CropConfig,
    config: &TrainConfig,
    perception: &str,
    progress: Progress<'_>,
) -> Result<Trained> {
    crop.validate()?;
    if !(1..=MAX_BATCH).contains(&config.batch) {
        return Err(EmbedError::Config(format!(
            "batch {} must be 1 to {MAX_BATCH} triplets a step (each holds three crops and \
             their activations)",
            config.batch
        )));
    }
    let net_config = NetConfig {
        input_size: crop.size,
        ..net_config
    };
    // Without views each tube is sampled as it is; with them a triplet's tube index is a view.
    let views: Vec<View> = if config.views == 0 {
        Vec::new()
    } else {
        random_views(tubes.len(), config.views, &config.view_range, config.seed)?
    };
    let sampler = TripletSampler::new(
        if views.is_empty() {
            tubes.iter().map(|t| t.frames.clone()).collect()
        } else {
            views.iter().map(|v| tubes[v.tube].frames.clone()).collect()
        },
        config.triplet,
    )?;
    let start = Instant::now();
    let device = Device::flex().autodiff();
    let mut net: TcnNet = net_config.init(&device, config.seed)?;
    let mut optim = AdamConfig::new().init();
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0x7c3a_91e5);
    let mut losses = Vec::with_capacity(config.steps);
    let b = config.batch.max(1);
    for step in 0..config.steps {
        let triplets: Vec<_> = (0..b).map(|_| sampler.sample(&mut rng)).collect();
        let picks: [fn(&Triplet) -> usize; 3] = [
            |t: &Triplet| t.anchor,
            |t: &Triplet| t.positive,
            |t: &Triplet| t.negative,
        ];
        let warped: Vec<Crop> = if views.is_empty() {
            Vec::new()
        } else {
            picks
                .iter()
                .flat_map(|pick| triplets.iter().map(move |t| (t, pick(t))))
                .map(|(t, i)| {
                    let v = &views[t.tube];
                    warp_crop(&tubes[v.tube].crops[i], crop.size, &v.warp)
                })
                .collect::<Result<_>>()?
        };
        let crops: Vec<&Crop> = if views.is_empty() {
            picks
                .iter()
                .flat_map(|pick| triplets.iter().map(move |t| &tubes[t.tube].crops[pick(t)]))
                .collect()
        } else {
            warped.iter().collect()
        };
        let (rgb, depth) = batch_tensors(&crops, crop.size, &device)?;
        let e = net.forward(rgb, depth);
        let loss = triplet_loss(
            e.clone().narrow(0, 0, b),
            e.clone().narrow(0, b, b),
            e.narrow(0, 2 * b, b),
            config.triplet.margin,
        );
        let value = loss.clone().into_scalar::<f32>();
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        net = optim.step(config.learning_rate, net, grads);
        losses.push(value);
        if progress(step, value).is_break() {
            return Err(EmbedError::Stopped {
                step: step + 1,
                steps: config.steps,
            });
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    let tenth = (losses.len() / 10).max(1);
    let mean = |v: &[f32]| v.iter().map(|&x| x as f64).sum::<f64>() / v.len().max(1) as f64;
    let embedding = Embedding::new(
        EmbeddingConfig {
            format_version: EMBEDDING_FORMAT_VERSION,
            kind,
            net: net_config,
            crop,
            frame_fit: match kind {
                EmbeddingKind::FrameWide => FrameFit::Letterbox,
                EmbeddingKind::ObjectTubes => FrameFit::Stretch,
            },
            labels,
            triplet: config.triplet,
            training: TrainingSummary {
                steps: config.steps,
                batch: b,
                seed: config.seed,
                tubes: tubes.len(),
                views: views.len(),
                crops: tubes.iter().map(|t| t.crops.len()).sum(),
                seconds,
                first_loss: mean(&losses[..tenth.min(losses.len())]),
                final_loss: mean(&losses[losses.len().saturating_sub(tenth)..]),
                train_order_accuracy: 0.0,
                heldout_order_accuracy: None,
                perception: perception.to_string(),
            },
        },
        net,
    );
    let mut embedding = embedding;
    let train_acc = order_accuracy(&embedding, tubes, config)?;
    embedding.config.training.train_order_accuracy = train_acc.unwrap_or(0.0);
    embedding.config.training.heldout_order_accuracy = order_accuracy(&embedding, heldout, config)?;
    Ok(Trained { embedding, losses })
}

/// Time-ordering accuracy of an embedding on some tubes; `None` where no triplet fits.
pub fn order_accuracy(
    embedding: &Embedding,
    tubes: &[Tube],
    config: &TrainConfig,
) -> Result<Option<f64>> {
    net_order_accuracy(
        embedding.net(),
        &Device::flex(),
        embedding.config.crop.size,
        tubes,
        config,
    )
}

/// [`order_accuracy`] for a bare network (e.g. an untrained one, as a baseline).
pub fn net_order_accuracy(
    net: &TcnNet,
    device: &Device,
    size: usize,
    tubes: &[Tube],
    config: &TrainConfig,
) -> Result<Option<f64>> {
    let Ok(sampler) = TripletSampler::new(
        tubes.iter().map(|t| t.frames.clone()).collect(),
        config.triplet,
    ) else {
        return Ok(None);
    };
    let emb = tubes
        .iter()
        .map(|t| embed_with(net, &t.crops, size, device))
        .collect::<Result<Vec<_>>>()?;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0x51ed_270b);
    Ok(Some(time_order_accuracy(
        &sampler,
        &emb,
        config.eval_samples,
        &mut rng,
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tube of a synthetic object that slides and changes colour over `n` frames, with a
    /// depth bump moving the other way, plus per-frame nuisances (a distractor square at a
    /// random place, a random brightness offset) that an untrained network cannot tell from
    /// the signal.
    fn synthetic_tube(n: usize, view: usize, size: usize) -> Tube {
        use rand::Rng;
        let mut rng = ChaCha8Rng::seed_from_u64(100 + view as u64);
        let mut crops = Vec::new();
        for f in 0..n {
            let t = f as f32 / (n - 1) as f32;
            let cx = 0.3 + 0.4 * t;
            let (dx, dy): (f32, f32) = (rng.random_range(0.1..0.9), rng.random_range(0.1..0.9));
            let bright: f32 = rng.random_range(-0.4..0.4);
            let mut rgb = vec![0.0f32; 3 * size * size];
            let mut depth = vec![0.0f32; size * size];
            for j in 0..size {
                for i in 0..size {
                    let (x, y) = (
                        (i as f32 + 0.5) / size as f32,
                        (j as f32 + 0.5) / size as f32,
                    );
                    let inside = (x - cx).abs() < 0.12 && (y - 0.5).abs() < 0.12;
                    let distractor = (x - dx).abs() < 0.15 && (y - dy).abs() < 0.15;
                    let o = j * size + i;
                    let (r, g) = if inside {
                        (0.6 - 0.6 * t, 0.6 * t)
                    } else if distractor {
                        (0.9, 0.9)
                    } else {
                        (-0.5, -0.5)
                    };
                    rgb[o] = r + bright;
                    rgb[size * size + o] = g + bright;
                    rgb[2 * size * size + o] = if distractor { 0.9 } else { -0.5 } + bright;
                    let dd = ((x - (1.0 - cx)).powi(2) + (y - 0.5).powi(2)).sqrt();
                    let dist_d = ((x - dy).powi(2) + (y - dx).powi(2)).sqrt();
                    depth[o] = if dd < 0.15 {
                        -1.0
                    } else if dist_d < 0.15 {
                        -2.0
                    } else {
                        0.0
                    };
                }
            }
            crops.push(Crop { rgb, depth });
        }
        Tube {
            label: "obj".into(),
            view,
            frames: (0..n).collect(),
            crops,
        }
    }

    #[test]
    fn an_oversized_batch_is_refused_before_training() {
        let crop = CropConfig {
            size: 32,
            ..Default::default()
        };
        let tubes = vec![synthetic_tube(10, 0, crop.size)];
        let cfg = TrainConfig {
            batch: 100_000,
            ..Default::default()
        };
        let err = train(
            &tubes,
            &[],
            EmbeddingKind::ObjectTubes,
            vec!["obj".into()],
            NetConfig::default(),
            crop,
            &cfg,
            "synthetic",
            &mut |_, _| ControlFlow::Continue(()),
        )
        .map(|_| ())
        .unwrap_err()
        .to_string();
        assert!(err.contains("batch 100000 must be 1 to 1024"), "{err}");
    }

    #[test]
    fn a_progress_callback_stops_the_training_at_its_step() {
        let crop = CropConfig {
            size: 32,
            ..Default::default()
        };
        let tubes = vec![synthetic_tube(10, 0, crop.size)];
        let cfg = TrainConfig {
            steps: 1000,
            batch: 2,
            ..Default::default()
        };
        let mut seen = Vec::new();
        let err = train(
            &tubes,
            &[],
            EmbeddingKind::ObjectTubes,
            vec!["obj".into()],
            NetConfig::default(),
            crop,
            &cfg,
            "synthetic",
            &mut |step, _| {
                seen.push(step);
                if step == 2 {
                    ControlFlow::Break(())
                } else {
                    ControlFlow::Continue(())
                }
            },
        )
        .map(|_| ())
        .unwrap_err();
        assert!(
            matches!(
                err,
                EmbedError::Stopped {
                    step: 3,
                    steps: 1000
                }
            ),
            "{err}"
        );
        assert_eq!(seen, [0, 1, 2]);
    }

    /// The learning tests' budget but for the steps (and views).
    fn learning_test_config() -> TrainConfig {
        TrainConfig {
            batch: 8,
            learning_rate: 3e-3,
            seed: 5,
            eval_samples: 1000,
            ..Default::default()
        }
    }

    /// Trains `net` on two synthetic views' tubes and checks that it learns to order a third,
    /// held-out view's frames in time: accuracy above 0.8 and 0.15 above the untrained
    /// network's. Returns the training's output and the held-out tubes.
    fn trains_to_order_heldout_frames(
        kind: EmbeddingKind,
        labels: Vec<String>,
        net: NetConfig,
        crop: CropConfig,
        cfg: &TrainConfig,
    ) -> (Trained, Vec<Tube>) {
        let train_tubes: Vec<Tube> = (0..2).map(|v| synthetic_tube(30, v, crop.size)).collect();
        let heldout = vec![synthetic_tube(30, 2, crop.size)];
        let untrained = net.init(&Device::flex(), cfg.seed).unwrap();
        let before = net_order_accuracy(&untrained, &Device::flex(), crop.size, &heldout, cfg)
            .unwrap()
            .unwrap();
        let out = train(
            &train_tubes,
            &heldout,
            kind,
            labels,
            net,
            crop,
            cfg,
            "synthetic",
            &mut |_, _| ControlFlow::Continue(()),
        )
        .unwrap();
        let after = out
            .embedding
            .config
            .training
            .heldout_order_accuracy
            .unwrap();
        assert!(
            after > 0.8 && after > before + 0.15,
            "held-out order accuracy {before} → {after}"
        );
        (out, heldout)
    }

    #[test]
    fn short_training_lowers_loss_and_orders_heldout_frames() {
        let crop = CropConfig {
            size: 32,
            ..Default::default()
        };
        let net = NetConfig {
            rgb_channels: [8, 16, 16],
            depth_channels: [8, 8, 8],
            ..Default::default()
        };
        let cfg = TrainConfig {
            steps: 120,
            ..learning_test_config()
        };
        let (out, heldout) = trains_to_order_heldout_frames(
            EmbeddingKind::ObjectTubes,
            vec!["obj".into()],
            net,
            crop,
            &cfg,
        );
        let s = &out.embedding.config.training;
        assert!(s.final_loss < 0.7 * s.first_loss, "{s:?}");

        // The saved model embeds exactly like the trained one.
        let tmp = tempfile::tempdir().unwrap();
        out.embedding.save(tmp.path()).unwrap();
        let loaded = Embedding::load(tmp.path()).unwrap();
        use crate::state::AppearanceEncoder;
        let a = out.embedding.embed(&heldout[0].crops[..3]).unwrap();
        let b = loaded.embed(&heldout[0].crops[..3]).unwrap();
        assert_eq!(a, b);
        // (serde_json's float parsing may differ in the last bit, so compare what rebuilds the
        // network rather than the timing record.)
        let (l, o) = (&loaded.config, &out.embedding.config);
        assert_eq!(
            (l.kind, l.net, l.crop, &l.labels),
            (o.kind, o.net, o.crop, &o.labels)
        );
        assert_eq!(l.training.steps, o.training.steps);
    }

    /// The frame-wide baseline's training: a large input through the strided stem, trained on
    /// random warps of its views, still learns to order a held-out view's frames in time.
    #[test]
    fn the_frame_wide_network_learns_through_its_stem_and_views() {
        use crate::net::Stem;
        let crop = CropConfig {
            size: 128,
            padding: 0.0,
            ..Default::default()
        };
        let net = NetConfig {
            rgb_channels: [8, 16, 16],
            depth_channels: [8, 8, 8],
            input_size: crop.size,
            stem: Stem::for_input(crop.size),
            ..Default::default()
        };
        assert_eq!(net.stem.map(|s| s.stride), Some(2));
        let cfg = TrainConfig {
            steps: 80,
            views: 10,
            ..learning_test_config()
        };
        let (out, _) =
            trains_to_order_heldout_frames(EmbeddingKind::FrameWide, Vec::new(), net, crop, &cfg);
        let s = &out.embedding.config.training;
        assert_eq!(s.views, 10);
        assert_eq!(out.embedding.config.frame_fit, FrameFit::Letterbox);
        // Fewer views than tubes cannot be dealt round them.
        let train_tubes: Vec<Tube> = (0..2).map(|v| synthetic_tube(30, v, crop.size)).collect();
        let bad = TrainConfig { views: 1, ..cfg };
        let err = train(
            &train_tubes,
            &[],
            EmbeddingKind::FrameWide,
            Vec::new(),
            net,
            crop,
            &bad,
            "frame",
            &mut |_, _| ControlFlow::Continue(()),
        )
        .map(|_| ())
        .unwrap_err();
        assert!(err.to_string().contains("cannot cover"), "{err}");
    }
}
