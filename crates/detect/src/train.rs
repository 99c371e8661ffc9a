//! Training: AdamW with warm-up and cosine decay, on-line augmentation, a budget in steps or
//! minutes, checkpoints that a run can be resumed from exactly. The steps run on the
//! hand-written [`engine`](crate::engine) (the reason is there), or with [`Trainer::Burn`] on
//! burn's autodiff ([`burn_train`](crate::burn_train)); the model it writes is the burn
//! network's.
//!
//! # Exact resume
//!
//! A run's randomness is a pure function of `(seed, sample index)`: the sample source draws
//! sample `step × batch + j`, and augmentation reseeds per sample. So "the RNG position" is the
//! step counter, and a checkpoint (weights + AdamW moments + step + the fixed total step count)
//! is everything needed for the resumed run to compute bit-for-bit what the uninterrupted run
//! would have. The engine's arithmetic is deterministic too: its reductions over the batch
//! are summed in image order whatever the number of threads.
//!
//! # Checkpoint layout
//!
//! `config.json` (the [`ModelConfig`]), `model.safetensors` (weights, batch-norm statistics
//! included), `optimizer.safetensors` (AdamW's first and second moments, named
//! `moment_1.<weight>` and `moment_2.<weight>`; their update count is the step in
//! `train.json`), `train.json` ([`TrainState`]). The
//! directory is written next to its destination and renamed into place, so a killed run leaves
//! the previous checkpoint or the new one, never a mix.

use crate::burn_train::Trainer;
use crate::data::{Augment, SampleSource, Targets, encode_input, encode_targets};
use crate::engine::{AdamW, Engine, Params};
use crate::error::DetectError;
use crate::kernels::Maps;
use crate::loss::{self, LossValue, loss_and_grad};
use crate::model::{ModelConfig, Net};
use crate::store;
use dreamitate_core::io;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::ops::ControlFlow;
use std::path::Path;
use std::sync::mpsc;
use std::time::Instant;

/// How long to train.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Budget {
    /// A fixed number of optimizer steps.
    Steps(u64),
    /// Wall-clock minutes: a deadline. The step count (which the learning-rate schedule needs)
    /// is estimated from the measured pace and re-estimated as the run goes.
    Minutes(f64),
}

/// How the visible-mask head is taught.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum MaskLoss {
    /// Binary cross-entropy averaged over every cell of every label, plus a soft Dice term over
    /// every (image, label) pair, absent labels included (the loss up to session 2).
    WholeImage,
    /// The whole-image cross-entropy, plus cross-entropy averaged inside each object's box
    /// region and a Dice term over that region, both averaged over the objects only.
    ///
    /// Why: inference reads a label's mask only inside its predicted box, and the score says
    /// whether the object is there at all. The whole-image Dice of an absent label pushes that
    /// label's mask down on every pixel with a weight of about 1/(B·K) per pixel, a hundred
    /// times the cross-entropy's, wherever something looks like it: the white arm in the
    /// painted-out scenes for the bowl. The bowl head of such a run gave p = 0.22 on the
    /// bowl's own mask cells in its training images (the cubes 0.87–0.91).
    PerObject,
}

fn whole_image_mask_loss() -> MaskLoss {
    MaskLoss::WholeImage
}

/// Hyper-parameters of a training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub budget: Budget,
    pub batch_size: usize,
    /// Peak learning rate, reached after `warmup_steps`.
    pub learning_rate: f64,
    /// Decoupled AdamW weight decay.
    pub weight_decay: f32,
    pub warmup_steps: u64,
    /// Write a checkpoint every this many steps (0: only at the end).
    pub checkpoint_every: u64,
    /// Seed of the weights, the sample stream and the augmentation.
    pub seed: u64,
    pub augment: Augment,
    /// Runs stored before the field existed used [`MaskLoss::WholeImage`].
    #[serde(default = "whole_image_mask_loss")]
    pub mask_loss: MaskLoss,
    /// What runs the steps. Not written for the engine, so engine runs' `train.json` stays as
    /// it was; runs stored before the field existed ran on the engine.
    #[serde(default, skip_serializing_if = "Trainer::is_engine")]
    pub trainer: Trainer,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            budget: Budget::Steps(2000),
            batch_size: 12,
            learning_rate: 4e-3,
            weight_decay: 1e-4,
            warmup_steps: 50,
            checkpoint_every: 250,
            seed: 0,
            augment: Augment::default(),
            mask_loss: MaskLoss::PerObject,
            trainer: Trainer::Engine,
        }
    }
}

/// Where a run starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Start<'a> {
    /// New weights from the seed; an existing output directory is replaced at the first
    /// checkpoint.
    Fresh,
    /// Continue the checkpoint in the output directory exactly where it stopped.
    Resume,
    /// Start from another model's weights with a fresh optimizer (fine-tuning, re-dreaming).
    FineTune(&'a Path),
}

/// Progress of the run as stored in `train.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Optimizer steps done.
    pub step: u64,
    /// Steps the run will take in all (fixed once known, so the schedule survives a resume).
    pub total_steps: Option<u64>,
    pub config: TrainConfig,
    /// Mean loss of each block of steps between checkpoints, for a quick look at convergence.
    pub loss_history: Vec<f32>,
    /// Wall-clock seconds spent training so far, over all sessions of the run.
    pub elapsed_s: f64,
}

impl TrainState {
    /// Whether the run reached its last step. This is what marks a checkpoint folder complete:
    /// a run stopped early, or a time budget whose length was never fixed, is not.
    pub fn is_complete(&self) -> bool {
        self.total_steps.is_some_and(|t| self.step >= t)
    }
}

/// One step's report to the progress callback.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    pub step: u64,
    /// Total steps, once known.
    pub total_steps: Option<u64>,
    pub loss: f32,
    pub heat_loss: f32,
    pub box_loss: f32,
    pub mask_loss: f32,
    pub learning_rate: f64,
    pub elapsed_s: f64,
}

/// What a finished run did.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainReport {
    pub steps: u64,
    /// Mean loss over the first and the last tenth of this session's steps.
    pub first_loss: f32,
    pub last_loss: f32,
    pub elapsed_s: f64,
}

/// One batch ready for the network: inputs and dense targets, flattened.
pub(crate) struct Batch {
    pub(crate) size: usize,
    pub(crate) input: Vec<f32>,
    heat: Vec<f32>,
    peak: Vec<f32>,
    boxes: Vec<f32>,
    box_weight: Vec<f32>,
    mask: Vec<f32>,
    mask_region: Vec<f32>,
    mask_objects: Vec<f32>,
}

impl Batch {
    pub(crate) fn targets(&self) -> loss::Targets<'_> {
        loss::Targets {
            heat: &self.heat,
            peak: &self.peak,
            boxes: &self.boxes,
            box_weight: &self.box_weight,
            mask: &self.mask,
            mask_region: &self.mask_region,
            mask_objects: &self.mask_objects,
        }
    }
}

pub(crate) fn make_batch(
    source: &dyn SampleSource,
    config: &ModelConfig,
    train: &TrainConfig,
    step: u64,
) -> Result<Batch, DetectError> {
    let b = train.batch_size as u64;
    let items: Vec<(Vec<f32>, Targets)> = (0..b)
        .into_par_iter()
        .map(|j| {
            let index = step * b + j;
            let sample = source.sample(index)?;
            let sample = train.augment.apply(&sample, train.seed, index);
            Ok((
                encode_input(config, &sample.frame),
                encode_targets(config, &sample),
            ))
        })
        .collect::<Result<_, DetectError>>()?;
    let mut batch = Batch {
        size: items.len(),
        input: Vec::new(),
        heat: Vec::new(),
        peak: Vec::new(),
        boxes: Vec::new(),
        box_weight: Vec::new(),
        mask: Vec::new(),
        mask_region: Vec::new(),
        mask_objects: Vec::new(),
    };
    for (input, t) in items {
        batch.input.extend(input);
        batch.heat.extend(t.heat);
        batch.peak.extend(t.peak);
        batch.boxes.extend(t.boxes);
        batch.box_weight.extend(t.box_weight);
        batch.mask.extend(t.mask);
        batch.mask_region.extend(t.mask_region);
        batch.mask_objects.extend(t.mask_objects);
    }
    Ok(batch)
}

/// Learning rate at `step`: linear warm-up, then cosine decay to 5 % of the peak at `total`.
pub fn learning_rate(config: &TrainConfig, step: u64, total: Option<u64>) -> f64 {
    let peak = config.learning_rate;
    if step < config.warmup_steps {
        return peak * (step + 1) as f64 / config.warmup_steps as f64;
    }
    match total {
        Some(total) if total > config.warmup_steps => {
            let t = ((step - config.warmup_steps) as f64 / (total - config.warmup_steps) as f64)
                .clamp(0.0, 1.0);
            peak * (0.05 + 0.95 * 0.5 * (1.0 + (std::f64::consts::PI * t).cos()))
        }
        _ => peak,
    }
}

/// Most images a training step takes: each holds its activations for the backward pass, so a
/// batch of thousands exhausts memory instead of training.
pub const MAX_BATCH: usize = 256;

/// AdamW's epsilon.
const ADAM_EPSILON: f32 = 1e-8;

pub(crate) fn optimizer(config: &TrainConfig, params: &Params) -> AdamW {
    AdamW::new(params, config.weight_decay, ADAM_EPSILON)
}

pub(crate) fn check(config: &TrainConfig) -> Result<(), DetectError> {
    if config.batch_size == 0 {
        return Err(DetectError::Setup("batch size must be positive".into()));
    }
    if config.batch_size > MAX_BATCH {
        return Err(DetectError::Setup(format!(
            "batch size {} exceeds the limit of {MAX_BATCH} images a step",
            config.batch_size
        )));
    }
    match config.budget {
        Budget::Steps(0) => return Err(DetectError::Setup("a run needs at least one step".into())),
        Budget::Minutes(m) if !(m.is_finite() && m > 0.0) => {
            return Err(DetectError::Setup(format!(
                "minutes must be positive, not {m}"
            )));
        }
        _ => {}
    }
    if !(config.learning_rate.is_finite() && config.learning_rate > 0.0) {
        return Err(DetectError::Setup("learning rate must be positive".into()));
    }
    Ok(())
}

/// What runs one training step: the engine on its own buffers, or burn's autodiff
/// ([`Trainer`]). Everything else of a run (setup, resume, budgets, progress, checkpoints)
/// is [`train`]'s, the same for both.
pub(crate) trait Steps {
    /// One step on `batch` at learning rate `lr` (`step` counts the steps before it): the
    /// forward pass, the loss and its gradient, the backward pass, batch norm's running
    /// statistics and AdamW. A non-finite loss is an error.
    fn step(&mut self, batch: Batch, lr: f64, step: u64) -> Result<LossValue, DetectError>;
    /// The weights, running statistics and optimizer as a checkpoint stores them.
    fn checkpoint(&self) -> Result<(Params, AdamW), DetectError>;
}

/// The engine's steps: its forward and backward passes on [`Params`], its AdamW.
struct EngineSteps {
    engine: Engine,
    model: ModelConfig,
    mask_loss: MaskLoss,
    params: Params,
    optim: AdamW,
}

impl Steps for EngineSteps {
    fn step(&mut self, mut batch: Batch, lr: f64, step: u64) -> Result<LossValue, DetectError> {
        let m = &self.model;
        let input = Maps::new(
            std::mem::take(&mut batch.input),
            batch.size,
            m.in_channels(),
            m.input_height as usize,
            m.input_width as usize,
        );
        let (output, tape) = self.engine.forward(&self.params, input);
        let (l, d_output) = loss_and_grad(&output, &batch.targets(), self.mask_loss);
        if !l.total.is_finite() {
            return Err(DetectError::NonFiniteLoss {
                step,
                value: l.total,
            });
        }
        let grads = self.engine.backward(&self.params, &tape, d_output);
        self.engine.update_running_stats(&mut self.params, &tape);
        self.optim.step(lr, &mut self.params, &grads);
        Ok(l)
    }

    fn checkpoint(&self) -> Result<(Params, AdamW), DetectError> {
        Ok((self.params.clone(), self.optim.clone()))
    }
}

/// Trains a detector on `source` and writes it to `out`.
///
/// With [`Start::Resume`], `model` and `train` are taken from the checkpoint in `out` (the
/// arguments only have to agree on the labels), and the run continues at its saved step.
/// `progress` is called after every step; returning `Break` stops the run at once without
/// writing anything, as a kill would (the last checkpoint stays, and `Resume` continues it).
pub fn train(
    source: &dyn SampleSource,
    model: ModelConfig,
    train: TrainConfig,
    out: &Path,
    start: Start<'_>,
    progress: &mut dyn FnMut(&Progress) -> ControlFlow<()>,
) -> Result<TrainReport, DetectError> {
    // A resumed run keeps the trainer of its checkpoint (a missing or bad one is reported
    // where the checkpoint is read).
    let trainer = match start {
        Start::Resume => {
            store::read_train_state(out).map_or(train.trainer, |(_, s)| s.config.trainer)
        }
        _ => train.trainer,
    };
    // The output is claimed for the whole run, so a second training to it fails at once
    // instead of interleaving its checkpoints with this one's.
    let mut claim = Some(io::OutputLock::acquire(out, io::Existing::Replace)?);
    let device = crate::device();
    let (model, mut state, net, params, optim) = match start {
        Start::Resume => {
            let (saved_model, saved_state) = store::read_train_state(out)?;
            if saved_model.labels != source.labels() {
                return Err(DetectError::Resume {
                    path: out.to_owned(),
                    message: format!(
                        "the checkpoint's labels {:?} differ from the data's {:?}",
                        saved_model.labels,
                        source.labels()
                    ),
                });
            }
            let net = store::load_weights(out, &saved_model, saved_state.config.seed, &device)?;
            let params = Params::from_net(&net)?;
            let mut optim = optimizer(&saved_state.config, &params);
            let (m, v) = store::read_optimizer(out, &optim.moment_1)?;
            (optim.moment_1, optim.moment_2, optim.time) = (m, v, saved_state.step);
            (saved_model, saved_state, net, params, optim)
        }
        Start::Fresh | Start::FineTune(_) => {
            check(&train)?;
            model.validate().map_err(DetectError::Setup)?;
            if model.labels != source.labels() {
                return Err(DetectError::Setup(format!(
                    "model labels {:?} differ from the data's {:?}",
                    model.labels,
                    source.labels()
                )));
            }
            let net = match start {
                Start::FineTune(from) => {
                    let (from_model, _) = store::read_config(from)?;
                    if from_model != model {
                        return Err(DetectError::BadConfig {
                            path: from.to_owned(),
                            message: "fine-tuning needs the same architecture, labels and input \
                                      size as the model it starts from"
                                .into(),
                        });
                    }
                    store::load_weights(from, &model, train.seed, &device)?
                }
                _ => Net::new(&model, train.seed, &device),
            };
            let state = TrainState {
                step: 0,
                total_steps: match train.budget {
                    Budget::Steps(s) => Some(s),
                    Budget::Minutes(_) => None,
                },
                config: train.clone(),
                loss_history: Vec::new(),
                elapsed_s: 0.0,
            };
            let params = Params::from_net(&net)?;
            let optim = optimizer(&train, &params);
            (model, state, net, params, optim)
        }
    };
    let train = state.config.clone();
    let first_step = state.step;
    if state.is_complete() {
        return Ok(TrainReport {
            steps: first_step,
            first_loss: f32::NAN,
            last_loss: f32::NAN,
            elapsed_s: state.elapsed_s,
        });
    }
    let mut steps: Box<dyn Steps> = match trainer {
        Trainer::Engine => Box::new(EngineSteps {
            engine: Engine::new(&model),
            model: model.clone(),
            mask_loss: train.mask_loss,
            params,
            optim,
        }),
        Trainer::Burn => Box::new(crate::burn_train::BurnSteps::new(
            &net,
            &model,
            &optim,
            train.mask_loss,
        )?),
    };
    drop(net);
    let session_start = Instant::now();
    let elapsed_before = state.elapsed_s;
    let mut losses: Vec<f32> = Vec::new();
    let mut block: Vec<f32> = Vec::new();

    std::thread::scope(|scope| -> Result<TrainReport, DetectError> {
        // Batches are prepared on another thread while the network trains on this one, so
        // dreaming and augmentation overlap the step (both use the rayon pool).
        let (tx, rx) = mpsc::sync_channel::<Result<Batch, DetectError>>(2);
        let producer_model = model.clone();
        let producer_train = train.clone();
        scope.spawn(move || {
            let mut step = first_step;
            loop {
                let batch = make_batch(source, &producer_model, &producer_train, step);
                let failed = batch.is_err();
                if tx.send(batch).is_err() || failed {
                    break;
                }
                step += 1;
            }
        });
        let mut step = first_step;
        loop {
            if let Some(total) = state.total_steps
                && step >= total
            {
                break;
            }
            let batch = rx
                .recv()
                .map_err(|_| DetectError::Source("the data thread stopped".into()))??;
            let lr = learning_rate(&train, step, state.total_steps);
            let l = steps.step(batch, lr, step)?;
            let value = l.total;
            step += 1;
            losses.push(value);
            block.push(value);
            let elapsed = elapsed_before + session_start.elapsed().as_secs_f64();
            if let Budget::Minutes(m) = train.budget {
                // The run length follows the measured pace: first after a few steps, then
                // every 25 steps, since the pace on a shared machine drifts.
                let done = step - first_step;
                if done >= 5 && (state.total_steps.is_none() || done.is_multiple_of(25)) {
                    let per_step = session_start.elapsed().as_secs_f64() / done as f64;
                    let remaining = (m * 60.0 - elapsed).max(0.0);
                    state.total_steps = Some(step + (remaining / per_step) as u64);
                }
            }
            let flow = progress(&Progress {
                step,
                total_steps: state.total_steps,
                loss: value,
                heat_loss: l.heat,
                box_loss: l.boxes,
                mask_loss: l.mask,
                learning_rate: lr,
                elapsed_s: elapsed,
            });
            if flow.is_break() {
                break;
            }
            // A time budget is a deadline: if the machine got slower than the first steps
            // promised, the run ends at the deadline rather than at the planned step.
            if let Budget::Minutes(m) = train.budget
                && elapsed >= m * 60.0
            {
                state.total_steps = Some(step);
            }
            let last = state.total_steps.is_some_and(|t| step >= t);
            if last || (train.checkpoint_every > 0 && step % train.checkpoint_every == 0) {
                state.step = step;
                state.elapsed_s = elapsed;
                state
                    .loss_history
                    .push(block.iter().sum::<f32>() / block.len() as f32);
                block.clear();
                let (params, optim) = steps.checkpoint()?;
                if let Some(tensor) = params.first_non_finite() {
                    return Err(DetectError::NonFiniteWeights {
                        step,
                        tensor: tensor.to_owned(),
                    });
                }
                let net = params.to_net(&model, &device)?;
                let lock = claim.take().ok_or_else(|| {
                    DetectError::Setup("the output's claim was lost by a failed save".into())
                })?;
                claim = Some(store::save_checkpoint(
                    lock,
                    &model,
                    &net,
                    Some((&optim, &state)),
                )?);
            }
        }
        drop(rx);
        let tenth = (losses.len() / 10).max(1);
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len().max(1) as f32;
        Ok(TrainReport {
            steps: step,
            first_loss: mean(&losses[..tenth.min(losses.len())]),
            last_loss: mean(&losses[losses.len().saturating_sub(tenth)..]),
            elapsed_s: elapsed_before + session_start.elapsed().as_secs_f64(),
        })
    })
}
