//! The second trainer: the burn [`Net`] trained with burn's autodiff, on [`crate::device`] (an
//! NVIDIA GPU with the `cuda` feature, else the flex CPU backend).
//!
//! Why a second trainer: the [`engine`](crate::engine) is what trains a detector in minutes on
//! two CPU cores, but it runs only there; where a GPU is present, this one trains the same
//! network on it. Everything but the arithmetic's backend is the engine run's, so the two
//! are interchangeable:
//! * the same batches, from the same seeded stream ([`train`](crate::train)'s batch maker);
//! * the same loss: [`loss_and_grad`] on the outputs read back, its gradient with respect to
//!   the outputs fed to burn's backward pass (the gradient of `Σ output · d_output`);
//! * the same optimiser: burn's AdamW, whose update rule the engine copies, with the engine's
//!   betas, epsilon and weight decay (taken from the engine's optimizer, not restated), the
//!   same warm-up and cosine schedule, no gradient clipping (the engine has none);
//! * the same files: weights, batch-norm statistics and AdamW moments leave through the
//!   engine's [`Params`] and [`AdamW`], so `detector run`, `eval`, `--resume` and the
//!   pipeline read its checkpoints unchanged.
//!
//! Its weights follow the engine's to float rounding (a test bounds the difference after a
//! few steps on every architecture): the two sum their reductions in different orders.

use crate::engine::{AdamW, Outputs, Params};
use crate::error::DetectError;
use crate::kernels::Maps;
use crate::loss::{LossValue, loss_and_grad};
use crate::model::{ModelConfig, Net};
use crate::train::{Batch, MaskLoss, Steps};
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::optim::{AdamWConfig, AdamWState, AdaptiveMomentumState, GradientsParams, Optimizer};
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};

/// What runs a training's steps ([`crate::TrainConfig::trainer`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Trainer {
    /// The CPU [`engine`](crate::engine): the fastest on CPU cores.
    #[default]
    Engine,
    /// Burn's autodiff over the burn network on [`crate::device`]: the GPU in a build with
    /// the `cuda` feature, otherwise the flex CPU backend (slower than the engine there).
    Burn,
}

impl Trainer {
    /// Whether this is the engine (which `train.json` does not name).
    pub fn is_engine(&self) -> bool {
        *self == Trainer::Engine
    }
}

/// The state one burn run's steps change: the network on the autodiff device, burn's AdamW
/// with its moments, and the step count.
pub(crate) struct BurnSteps {
    net: Net,
    /// The autodiff device the network trains on.
    device: Device,
    model: ModelConfig,
    mask_loss: MaskLoss,
    optim: burn::optim::AdamW,
    /// The engine's optimizer the hyper-parameters came from: its moments' names and shapes
    /// are the checkpoint's.
    template: AdamW,
    /// Parameter id of each trainable tensor, in the graph's weight order.
    ids: Vec<ParamId>,
    /// AdamW's moments of each parameter, flattened so every tensor's state has one rank;
    /// absent before its first step.
    moments: HashMap<ParamId, AdamWState<1>>,
    /// Updates done (the engine's `AdamW::time`).
    time: u64,
}

impl BurnSteps {
    /// Starts from `net`'s weights and `optim`'s hyper-parameters, moments and update count
    /// (a fresh optimizer, or one read from a checkpoint).
    pub(crate) fn new(
        net: &Net,
        model: &ModelConfig,
        optim: &AdamW,
        mask_loss: MaskLoss,
    ) -> Result<Self, DetectError> {
        let device = crate::device().autodiff();
        // On this build's device, where `train` turns autodiff on for every parameter.
        let net = net.clone().fork(&crate::device()).train();
        let mut visitor = ParamIds::default();
        net.visit(&mut visitor);
        let ids = net
            .graph()
            .weights()
            .iter()
            .map(|spec| {
                visitor.ids.get(&spec.name).copied().ok_or_else(|| {
                    DetectError::Setup(format!("the network has no parameter '{}'", spec.name))
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let config = AdamWConfig::new()
            .with_beta_1(optim.beta_1)
            .with_beta_2(optim.beta_2)
            .with_epsilon(optim.epsilon)
            .with_weight_decay(optim.weight_decay);
        let mut moments = HashMap::new();
        if optim.time > 0 {
            let inner = crate::device();
            let flat = |t: &crate::engine::Tensor| {
                Tensor::<1>::from_data(TensorData::new(t.data.clone(), [t.data.len()]), &inner)
            };
            for ((id, m), v) in ids.iter().zip(&optim.moment_1).zip(&optim.moment_2) {
                let momentum = AdaptiveMomentumState {
                    time: optim.time as usize,
                    moment_1: flat(m),
                    moment_2: flat(v),
                    max_moment_2: None,
                };
                moments.insert(*id, AdamWState { momentum });
            }
        }
        Ok(Self {
            net,
            device,
            model: model.clone(),
            mask_loss,
            optim: config.build(),
            template: optim.clone(),
            ids,
            moments,
            time: optim.time,
        })
    }
}

impl Steps for BurnSteps {
    /// Forward, the loss and its gradient, burn's backward pass, AdamW. Batch norm's running
    /// statistics move in the forward pass.
    fn step(&mut self, mut batch: Batch, lr: f64, step: u64) -> Result<LossValue, DetectError> {
        let m = &self.model;
        let dims = [
            batch.size,
            m.in_channels(),
            m.input_height as usize,
            m.input_width as usize,
        ];
        let input = TensorData::new(std::mem::take(&mut batch.input), dims);
        let out = self.net.forward(Tensor::from_data(input, &self.device));
        let outputs = Outputs {
            heat: read_maps(&out.heat)?,
            boxes: read_maps(&out.boxes)?,
            mask: read_maps(&out.mask)?,
        };
        let (value, d) = loss_and_grad(&outputs, &batch.targets(), self.mask_loss);
        if !value.total.is_finite() {
            return Err(DetectError::NonFiniteLoss {
                step,
                value: value.total,
            });
        }
        let constant = |g: Maps| {
            let dims = [g.b, g.c, g.h, g.w];
            Tensor::<4>::from_data(TensorData::new(g.data, dims), &self.device)
        };
        let objective = (out.heat * constant(d.heat)).sum()
            + (out.boxes * constant(d.boxes)).sum()
            + (out.mask * constant(d.mask)).sum();
        let mut grads = GradientsParams::from_grads(objective.backward(), &self.net);
        if grads.len() != self.ids.len() {
            return Err(DetectError::Setup(format!(
                "burn's backward pass gave {} of the network's {} gradients",
                grads.len(),
                self.ids.len()
            )));
        }
        let mut update = Update {
            optim: &self.optim,
            lr,
            grads: &mut grads,
            moments: &mut self.moments,
        };
        self.net = self.net.clone().map(&mut update);
        self.time += 1;
        Ok(value)
    }

    /// The network's weights and running statistics on the engine's buffers, and AdamW's
    /// moments and update count as the engine's optimizer holds them.
    fn checkpoint(&self) -> Result<(Params, AdamW), DetectError> {
        Ok((Params::from_net(&self.net.valid())?, self.optimizer()?))
    }
}

impl BurnSteps {
    /// AdamW's moments and update count, as the engine's optimizer holds (and the checkpoint
    /// stores) them.
    fn optimizer(&self) -> Result<AdamW, DetectError> {
        let mut optim = self.template.clone();
        optim.time = self.time;
        let moments = optim.moment_1.iter_mut().zip(&mut optim.moment_2);
        for (id, (m, v)) in self.ids.iter().zip(moments) {
            let Some(state) = self.moments.get(id) else {
                continue;
            };
            m.data = read(&state.momentum.moment_1)?;
            v.data = read(&state.momentum.moment_2)?;
        }
        Ok(optim)
    }
}

fn read<const D: usize>(t: &Tensor<D>) -> Result<Vec<f32>, DetectError> {
    t.clone()
        .into_data()
        .try_to_vec::<f32>()
        .map_err(|e| DetectError::Setup(format!("cannot read a tensor back: {e:?}")))
}

fn read_maps(t: &Tensor<4>) -> Result<Maps, DetectError> {
    let [b, c, h, w] = t.dims();
    Ok(Maps::new(read(t)?, b, c, h, w))
}

/// The id of every float parameter, by its path (`enc1.conv.weight`).
#[derive(Default)]
struct ParamIds {
    path: Vec<String>,
    ids: BTreeMap<String, ParamId>,
}

impl ModuleVisitor for ParamIds {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.path.push(name.to_owned());
    }

    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.ids.insert(self.path.join("."), param.id);
    }
}

/// Burn's AdamW applied to every parameter with a gradient, as its module optimizer does, on
/// moments this trainer keeps (so they can be written in the engine's checkpoint format).
struct Update<'a> {
    optim: &'a burn::optim::AdamW,
    lr: f64,
    grads: &'a mut GradientsParams,
    moments: &'a mut HashMap<ParamId, AdamWState<1>>,
}

impl ModuleMapper for Update<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, mapper) = param.consume();
        let Some(grad) = self.grads.remove::<D>(id) else {
            return Param::from_mapped_value(id, tensor, mapper);
        };
        let dims = tensor.dims();
        let n = dims.iter().product::<usize>();
        let require_grad = tensor.is_require_grad();
        let (updated, state) = self.optim.step(
            self.lr,
            tensor.inner().reshape([n]),
            grad.reshape([n]),
            self.moments.remove(&id),
        );
        if let Some(state) = state {
            self.moments.insert(id, state);
        }
        let mut updated = Tensor::from_inner(updated.reshape(dims));
        if require_grad {
            updated = updated.require_grad();
        }
        Param::from_mapped_value(id, updated, mapper)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::SampleSource;
    use crate::engine::Engine;
    use crate::store;
    use crate::synthetic::Synthetic;
    use crate::train::{self, Budget, Progress, Start, TrainConfig, learning_rate, make_batch};
    use std::ops::ControlFlow;
    use std::path::Path;

    const W: u32 = 32;
    const H: u32 = 24;

    /// The largest absolute difference between two tensors, and the largest relative to the
    /// reference's largest magnitude (1e-6 at least).
    fn difference(ours: &[f32], reference: &[f32]) -> (f32, f32) {
        assert_eq!(ours.len(), reference.len());
        let scale = reference.iter().fold(1e-6f32, |m, v| m.max(v.abs()));
        let abs = ours
            .iter()
            .zip(reference)
            .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
        (abs, abs / scale)
    }

    /// Three steps of both trainers from the same weights on the same batches, on every
    /// architecture: the losses agree to 1e-4, and every weight, running statistic and AdamW
    /// moment of the burn trainer is within 2e-4 of the engine's absolutely and 2e-3 of the
    /// tensor's largest value, with at most one element and 0.5 % of the others off by more
    /// than 1e-6.
    ///
    /// Why not closer: the two sum in different orders, and AdamW normalises each gradient
    /// element, so an element whose gradient is at rounding level moves by up to the learning
    /// rate (1e-3 here, about 2.9e-3 over the three steps) in either direction. Measured on
    /// this build: typically 1e-7 to 1e-6, isolated elements up to 7.7e-5.
    #[test]
    fn burn_steps_follow_the_engine_on_every_architecture() {
        let steps = 3;
        for config in crate::graph::every_architecture() {
            let source = Synthetic::new(config.labels.len(), W, H, 21).unwrap();
            let model = ModelConfig {
                labels: source.labels().to_vec(),
                ..config
            };
            let cfg = TrainConfig {
                budget: Budget::Steps(steps),
                batch_size: 3,
                learning_rate: 1e-3,
                warmup_steps: 1,
                seed: 4,
                ..TrainConfig::default()
            };
            let net = Net::new(&model, cfg.seed, &crate::device());
            let mut params = Params::from_net(&net).unwrap();
            let mut adam = train::optimizer(&cfg, &params);
            let mut burn = BurnSteps::new(&net, &model, &adam, cfg.mask_loss).unwrap();
            let engine = Engine::new(&model);
            for step in 0..steps {
                let lr = learning_rate(&cfg, step, Some(steps));
                let batch = make_batch(&source, &model, &cfg, step).unwrap();
                let input = Maps::new(
                    batch.input.clone(),
                    batch.size,
                    model.in_channels(),
                    H as usize,
                    W as usize,
                );
                let (out, tape) = engine.forward(&params, input);
                let (l, d) = loss_and_grad(&out, &batch.targets(), cfg.mask_loss);
                let grads = engine.backward(&params, &tape, d);
                engine.update_running_stats(&mut params, &tape);
                adam.step(lr, &mut params, &grads);
                let ours = burn.step(batch, lr, step).unwrap();
                assert!(
                    (ours.total - l.total).abs() <= 1e-4 * l.total.abs().max(1.0),
                    "{} step {step}: loss {} vs the engine's {}",
                    model.architecture,
                    ours.total,
                    l.total
                );
            }
            let (theirs, optim) = burn.checkpoint().unwrap();
            assert_eq!(optim.time, adam.time);
            let pairs = theirs
                .weights
                .iter()
                .zip(&params.weights)
                .chain(theirs.stats.iter().zip(&params.stats))
                .chain(optim.moment_1.iter().zip(&adam.moment_1))
                .chain(optim.moment_2.iter().zip(&adam.moment_2));
            let (mut worst_abs, mut worst_rel, mut worst_far) = (0f32, 0f32, 0f32);
            let mut compared = 0;
            for (b, e) in pairs {
                assert_eq!(b.name, e.name);
                let (abs, rel) = difference(&b.data, &e.data);
                let far = b.data.iter().zip(&e.data);
                let far = far.filter(|(x, y)| (*x - *y).abs() > 1e-6).count();
                assert!(
                    abs <= 2e-4 && rel <= 2e-3 && far <= 1 + e.data.len() / 200,
                    "{} {}: differs by {abs} ({rel} of its largest value), {far} of it by more \
                     than 1e-6",
                    model.architecture,
                    e.name
                );
                (worst_abs, worst_rel) = (worst_abs.max(abs), worst_rel.max(rel));
                worst_far = worst_far.max(far as f32 / e.data.len() as f32);
                compared += 1;
            }
            assert_eq!(
                compared,
                3 * params.weights.len() + params.stats.len(),
                "every tensor compared"
            );
            eprintln!(
                "{} (head stride {}, {} channels): after {steps} steps, {compared} tensors within \
                 {worst_abs:e} absolute, {worst_rel:e} relative; at most {:.3} % of a tensor's \
                 elements off by more than 1e-6",
                model.architecture,
                model.head_stride,
                model.in_channels(),
                100.0 * worst_far
            );
        }
    }

    /// The first 32 images of a synthetic stream, over and over.
    struct Tiny(Synthetic);

    impl SampleSource for Tiny {
        fn labels(&self) -> &[String] {
            self.0.labels()
        }

        fn sample(&self, index: u64) -> Result<crate::TrainSample, DetectError> {
            self.0.sample(index % 32)
        }
    }

    fn tiny(steps: u64) -> TrainConfig {
        TrainConfig {
            budget: Budget::Steps(steps),
            batch_size: 4,
            warmup_steps: 5,
            checkpoint_every: 0,
            seed: 2,
            trainer: Trainer::Burn,
            ..TrainConfig::default()
        }
    }

    /// Trained through `train` with `Trainer::Burn` on a tiny dataset (32 images of two
    /// coloured rectangles, 40 steps), the loss falls to under 60 % of its first tenth's; the
    /// model directory loads as any other, and its `train.json` names the trainer.
    #[test]
    fn the_burn_trainer_learns_a_tiny_dataset() {
        let source = Tiny(Synthetic::new(2, W, H, 8).unwrap());
        let model = ModelConfig::new(source.labels().to_vec(), W, H);
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("model");
        let mut losses = Vec::new();
        let report = crate::train(&source, model, tiny(40), &out, Start::Fresh, &mut |p| {
            losses.push(p.loss);
            ControlFlow::Continue(())
        })
        .unwrap();
        assert_eq!((report.steps, losses.len()), (40, 40));
        eprintln!(
            "burn trainer, 40 steps: loss {} -> {}",
            report.first_loss, report.last_loss
        );
        assert!(
            report.last_loss < 0.6 * report.first_loss,
            "loss {} -> {}",
            report.first_loss,
            report.last_loss
        );
        let detector = crate::Detector::load(&out).unwrap();
        assert_eq!(detector.labels(), source.labels());
        let (_, state) = store::read_train_state(&out).unwrap();
        assert_eq!(state.config.trainer, Trainer::Burn);
        assert_eq!(
            store::completion(&out).unwrap(),
            store::Completion::Trained { steps: 40 }
        );
    }

    /// A burn run stopped after its checkpoint at step 2 and resumed gives the weights of the
    /// uninterrupted 4-step run: the moments go through the checkpoint and come back.
    #[test]
    fn a_resumed_burn_run_continues_exactly() {
        let source = Synthetic::new(2, W, H, 5).unwrap();
        let model = ModelConfig::new(source.labels().to_vec(), W, H);
        let cfg = TrainConfig {
            checkpoint_every: 2,
            ..tiny(4)
        };
        let dir = tempfile::tempdir().unwrap();
        let (whole, parts) = (dir.path().join("whole"), dir.path().join("parts"));
        let go = |_: &Progress| ControlFlow::Continue(());
        crate::train(
            &source,
            model.clone(),
            cfg.clone(),
            &whole,
            Start::Fresh,
            &mut go.clone(),
        )
        .unwrap();
        let stop = |p: &Progress| {
            if p.step >= 3 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        };
        let mut stop = stop;
        crate::train(
            &source,
            model.clone(),
            cfg.clone(),
            &parts,
            Start::Fresh,
            &mut stop,
        )
        .unwrap();
        assert_eq!(
            store::completion(&parts).unwrap(),
            store::Completion::Interrupted {
                step: 2,
                total_steps: Some(4)
            }
        );
        // The arguments' trainer does not matter: a resumed run keeps its checkpoint's.
        let engine_args = TrainConfig {
            trainer: Trainer::Engine,
            ..cfg
        };
        crate::train(
            &source,
            model,
            engine_args,
            &parts,
            Start::Resume,
            &mut go.clone(),
        )
        .unwrap();
        let bytes = |d: &Path| std::fs::read(d.join(store::WEIGHTS_FILE)).unwrap();
        assert_eq!(bytes(&whole), bytes(&parts));
        let moments = |d: &Path| std::fs::read(d.join(store::OPTIMIZER_FILE)).unwrap();
        assert_eq!(moments(&whole), moments(&parts));
    }

    /// Bad settings are refused before anything trains, with the reason; the trainer's name
    /// in `train.json` is checked, and engine runs' `train.json` does not mention it.
    #[test]
    fn bad_burn_configurations_are_refused_clearly() {
        let source = Synthetic::new(2, W, H, 5).unwrap();
        let model = ModelConfig::new(source.labels().to_vec(), W, H);
        let dir = tempfile::tempdir().unwrap();
        let run = |cfg: TrainConfig, model: ModelConfig| {
            let out = dir.path().join("bad");
            crate::train(&source, model, cfg, &out, Start::Fresh, &mut |_| {
                ControlFlow::Continue(())
            })
            .unwrap_err()
            .to_string()
        };
        let zero = TrainConfig {
            batch_size: 0,
            ..tiny(3)
        };
        assert!(run(zero, model.clone()).contains("batch size must be positive"));
        let nan = TrainConfig {
            learning_rate: f64::NAN,
            ..tiny(3)
        };
        assert!(run(nan, model.clone()).contains("learning rate must be positive"));
        let other = ModelConfig::new(vec!["cup".into(), "ring".into()], W, H);
        assert!(run(tiny(3), other).contains("differ from the data's"));
        let odd = ModelConfig {
            input_width: 30,
            ..model
        };
        assert!(run(tiny(3), odd).contains("multiple of 8"));

        let mut json = serde_json::to_value(tiny(3)).unwrap();
        assert_eq!(json["trainer"], "Burn");
        json["trainer"] = "Gpu".into();
        let err = serde_json::from_value::<TrainConfig>(json)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("unknown variant `Gpu`, expected `Engine` or `Burn`"),
            "{err}"
        );
        let engine = serde_json::to_value(TrainConfig::default()).unwrap();
        assert!(engine.get("trainer").is_none(), "{engine}");
        let old: TrainConfig = serde_json::from_value(engine).unwrap();
        assert_eq!(old.trainer, Trainer::Engine);
    }
}
