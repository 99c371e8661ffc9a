//! The `detect` stage of `dreamitate bench`: inference and training speed of the standard
//! network at the simulator's 160×120.
//!
//! The flex backend parallelises its convolutions and matrix products with rayon (its `rayon`
//! feature; gemm's `Parallelism::Rayon(0)` takes the current pool's thread count), so
//! inference is measured inside a one-thread rayon pool — one core, as the target is stated —
//! and the training step on the global pool, every core, as training runs. The labels say
//! which. Weights are freshly initialised: speed does not depend on what the network has
//! learnt. The network's share of a training step is also timed on burn's autodiff, the
//! reference the training engine replaced, in the same run, with the ratio of the two.

use crate::data::SampleSource;
use crate::error::DetectError;
use crate::infer::Detector;
use crate::model::{ModelConfig, Net};
use crate::synthetic::Synthetic;
use crate::train::{Budget, TrainConfig, train};
use dreamitate_core::bench::{Figure, time_ms};
use std::ops::ControlFlow;

const W: u32 = 160;
const H: u32 = 120;
const LABELS: usize = 3;

/// Inference per frame (single and batched; stride-4 and stride-2 heads) and one training step,
/// median of several runs.
pub fn figures() -> Result<Vec<Figure>, DetectError> {
    let source = Synthetic::new(LABELS, W, H, 1)?;
    let config = ModelConfig::new(source.labels().to_vec(), W, H);
    let detector = Detector::from_net(config.clone(), &Net::new(&config, 0, &crate::device()));
    let frames: Vec<_> = (0..16)
        .map(|i| source.sample(i).map(|s| s.frame))
        .collect::<Result<_, _>>()?;
    let one_core = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| DetectError::Setup(format!("cannot build a one-thread pool: {e}")))?;
    let mut out = Vec::new();
    let mut i = 0;
    out.push(one_core.install(|| {
        time_ms(
            "detect: inference per 160x120 frame, 3 labels (1 thr)",
            5,
            30,
            || {
                detector.detect(&frames[i % frames.len()]);
                i += 1;
            },
        )
    }));
    let variants = [
        (
            "detect: same, stride-2 heads (v2) (1 thr)",
            config
                .clone()
                .with_head_stride(crate::model::FINE_HEAD_STRIDE),
        ),
        (
            "detect: same, full-resolution mask (v3) (1 thr)",
            config
                .clone()
                .with_mask_stride(crate::model::FULL_MASK_STRIDE),
        ),
    ];
    for (name, variant) in variants {
        let d = Detector::from_net(variant.clone(), &Net::new(&variant, 0, &crate::device()));
        out.push(one_core.install(|| {
            time_ms(name, 5, 30, || {
                d.detect(&frames[i % frames.len()]);
                i += 1;
            })
        }));
    }
    let batch = one_core.install(|| {
        time_ms("detect: inference, batch of 16 frames", 1, 5, || {
            detector.detect_batch(&frames);
        })
    });
    out.push(Figure {
        name: "detect: inference per frame in a batch of 16 (1 thr)".into(),
        median: batch.median / 16.0,
        min: batch.min / 16.0,
        max: batch.max / 16.0,
        ..batch
    });
    let dir = std::env::temp_dir().join(format!("dreamitate-detect-bench-{}", std::process::id()));
    let steps = 4;
    let run = || -> Result<(), DetectError> {
        let cfg = TrainConfig {
            budget: Budget::Steps(steps),
            checkpoint_every: 0,
            ..TrainConfig::default()
        };
        train(
            &source,
            config.clone(),
            cfg,
            &dir,
            crate::Start::Fresh,
            &mut |_| ControlFlow::Continue(()),
        )?;
        Ok(())
    };
    let mut failure = None;
    let step = time_ms("detect: training step", 1, 3, || {
        if let Err(e) = run() {
            failure = Some(e);
        }
    });
    let _ = std::fs::remove_dir_all(&dir);
    if let Some(e) = failure {
        return Err(e);
    }
    let b = TrainConfig::default().batch_size;
    let threads = rayon::current_num_threads();
    out.push(Figure {
        name: format!("detect: train step fwd+bwd+AdamW, batch {b} ({threads} thr)"),
        median: step.median / steps as f64,
        min: step.min / steps as f64,
        max: step.max / steps as f64,
        ..step
    });
    out.extend(network_step_against_burn(&source, &config, b)?);
    Ok(out)
}

/// The network's part of a training step, forward + backward + AdamW on one batch, on the
/// engine and on burn's autodiff (the flex backend: what trained the detector before the
/// engine), with the same weights and output gradients, and the ratio of the two medians.
fn network_step_against_burn(
    source: &Synthetic,
    config: &ModelConfig,
    b: usize,
) -> Result<Vec<Figure>, DetectError> {
    use crate::engine::{AdamW, Engine, Outputs, Params};
    use crate::kernels::Maps;
    use burn::module::Module;
    use burn::optim::{AdamWConfig, GradientsParams};
    use burn::tensor::{Tensor, TensorData};
    let device = crate::device().autodiff();
    let input: Vec<f32> = (0..b as u64)
        .map(|i| {
            source
                .sample(i)
                .map(|s| crate::data::encode_input(config, &s.frame))
        })
        .collect::<Result<Vec<_>, _>>()?
        .concat();
    let (h, w) = (config.input_height as usize, config.input_width as usize);
    let c = config.in_channels();
    let engine = Engine::new(config);
    let net = Net::new(config, 0, &device);
    let mut params = Params::from_net(&net.valid())?;
    let mut adam = AdamW::new(&params, 1e-4, 1e-8);
    // Output gradients: a fixed ramp, so both sides back-propagate the same numbers.
    let ramp = |len: usize| -> Vec<f32> { (0..len).map(|i| (i % 7) as f32 / 7.0 - 0.4).collect() };
    let ramp_like = |m: &Maps| Maps::new(ramp(m.data.len()), m.b, m.c, m.h, m.w);
    let ours = time_ms("detect: network fwd+bwd+AdamW, engine", 1, 5, || {
        let (out, tape) = engine.forward(&params, Maps::new(input.clone(), b, c, h, w));
        let d = Outputs {
            heat: ramp_like(&out.heat),
            boxes: ramp_like(&out.boxes),
            mask: ramp_like(&out.mask),
        };
        let grads = engine.backward(&params, &tape, d);
        engine.update_running_stats(&mut params, &tape);
        adam.step(1e-3, &mut params, &grads);
    });
    let mut net = Some(net);
    let mut optim = AdamWConfig::new()
        .with_weight_decay(1e-4)
        .with_epsilon(1e-8)
        .init();
    let burn = time_ms(
        "detect: network fwd+bwd+AdamW, burn autodiff (reference)",
        1,
        5,
        || {
            let Some(current) = net.take() else { return };
            let x = Tensor::<4>::from_data(TensorData::new(input.clone(), [b, c, h, w]), &device);
            let out = current.forward(x);
            let lin = |o: Tensor<4>| {
                let dims = o.dims();
                let r = ramp(dims.iter().product());
                (o * Tensor::<4>::from_data(TensorData::new(r, dims), &device)).sum()
            };
            let objective = lin(out.heat) + lin(out.boxes) + lin(out.mask);
            let grads = GradientsParams::from_grads(objective.backward(), &current);
            net = Some(optim.step(1e-3, current, grads));
        },
    );
    let ratio = burn.median / ours.median;
    let speedup = Figure {
        name: format!("detect: network step, burn / engine (batch {b})"),
        unit: "x".into(),
        median: ratio,
        min: burn.min / ours.max,
        max: burn.max / ours.min,
        runs: ours.runs,
    };
    Ok(vec![ours, burn, speedup])
}
