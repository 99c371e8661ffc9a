//! Model directories: reading and writing configs, weights, optimizer state and run state.
//!
//! A model directory explains itself: `config.json` holds everything needed to rebuild the
//! network (architecture, labels, input size, normalisation), `model.safetensors` its weights.
//! Training adds `optimizer.safetensors` (AdamW's moments) and `train.json` so the run can be resumed.

use crate::engine::{self, AdamW, Tensor};
use crate::error::DetectError;
use crate::model::{ModelConfig, Net};
use crate::train::TrainState;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::Device;
use dreamitate_core::io;
use std::fs;
use std::path::Path;

pub const CONFIG_FILE: &str = "config.json";
pub const WEIGHTS_FILE: &str = "model.safetensors";
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";
pub const STATE_FILE: &str = "train.json";

fn read_bytes(path: &Path) -> Result<Vec<u8>, DetectError> {
    fs::read(path).map_err(|e| DetectError::Io {
        path: path.to_owned(),
        message: e.to_string(),
    })
}

/// Reads and validates `config.json` of a model directory; also returns the file's path.
pub fn read_config(dir: &Path) -> Result<(ModelConfig, std::path::PathBuf), DetectError> {
    let path = dir.join(CONFIG_FILE);
    if !path.exists() {
        return Err(DetectError::NotAModel {
            path: dir.to_owned(),
            message: format!("no {CONFIG_FILE}"),
        });
    }
    let config: ModelConfig = io::read_json(&path).map_err(|e| DetectError::BadConfig {
        path: path.clone(),
        message: e.to_string(),
    })?;
    config
        .validate()
        .map_err(|message| DetectError::BadConfig {
            path: path.clone(),
            message,
        })?;
    Ok((config, path))
}

/// Builds the network of `config` and loads its weights from `dir/model.safetensors`.
///
/// A file whose tensors are missing, extra or of the wrong shape is refused with a message
/// naming them, rather than silently giving a half-initialised network.
pub fn load_weights(
    dir: &Path,
    config: &ModelConfig,
    seed: u64,
    device: &Device,
) -> Result<Net, DetectError> {
    let path = dir.join(WEIGHTS_FILE);
    let bytes = read_bytes(&path)?;
    let mut net = Net::new(config, seed, device);
    load_into(&mut net, bytes).map_err(|message| DetectError::BadWeights { path, message })?;
    Ok(net)
}

/// The network of `config` with the weights of a safetensors file's bytes.
pub fn net_from_bytes(
    bytes: Vec<u8>,
    config: &ModelConfig,
    device: &Device,
) -> Result<Net, String> {
    let mut net = Net::new(config, 0, device);
    load_into(&mut net, bytes)?;
    Ok(net)
}

/// The first tensor of a safetensors file holding a NaN or an infinity: such a network gives no
/// detections (every score NaN) without saying why, so it is refused on load.
fn first_non_finite(bytes: &[u8]) -> Result<Option<String>, String> {
    let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| e.to_string())?;
    for (name, view) in st.tensors() {
        let non_finite = match view.dtype() {
            safetensors::Dtype::F32 => view
                .data()
                .chunks_exact(4)
                .any(|b| !f32::from_le_bytes([b[0], b[1], b[2], b[3]]).is_finite()),
            _ => false,
        };
        if non_finite {
            return Ok(Some(name));
        }
    }
    Ok(None)
}

fn load_into(net: &mut Net, bytes: Vec<u8>) -> Result<(), String> {
    if let Some(name) = first_non_finite(&bytes)? {
        return Err(format!("tensor '{name}' holds NaN or infinite values"));
    }
    let mut store = SafetensorsStore::from_bytes(Some(bytes));
    let result = net.load_from(&mut store).map_err(|e| e.to_string())?;
    if !result.unused.is_empty() {
        return Err(format!("unexpected tensors {:?}", result.unused));
    }
    if !result.errors.is_empty() || !result.missing.is_empty() {
        return Err(format!(
            "missing {:?}, errors {:?}",
            result.missing, result.errors
        ));
    }
    Ok(())
}

/// Serialises the network's weights as safetensors bytes, the same bytes for the same
/// weights (see [`io::sort_safetensors_header`]).
pub fn weights_bytes(net: &Net) -> Result<Vec<u8>, DetectError> {
    let bad = |e: String| DetectError::Setup(format!("cannot serialise weights: {e}"));
    let mut store = SafetensorsStore::from_bytes(None);
    net.save_into(&mut store).map_err(|e| bad(e.to_string()))?;
    let bytes = store.get_bytes().map_err(|e| bad(e.to_string()))?;
    io::sort_safetensors_header(bytes).map_err(bad)
}

/// Reads `config.json` and `train.json` of a checkpoint.
pub fn read_train_state(dir: &Path) -> Result<(ModelConfig, TrainState), DetectError> {
    let (config, _) = read_config(dir).map_err(|e| DetectError::Resume {
        path: dir.to_owned(),
        message: e.to_string(),
    })?;
    let path = dir.join(STATE_FILE);
    if !path.exists() {
        return Err(DetectError::Resume {
            path: dir.to_owned(),
            message: format!("no {STATE_FILE} (a finished model without its training state?)"),
        });
    }
    let state: TrainState = io::read_json(&path).map_err(|e| DetectError::Resume {
        path: path.clone(),
        message: e.to_string(),
    })?;
    Ok((config, state))
}

/// Name prefixes of AdamW's first and second moments in the optimizer file.
const MOMENT_PREFIXES: [&str; 2] = ["moment_1.", "moment_2."];

/// Reads AdamW's first and second moments of a checkpoint, in the order of `like` (a fresh
/// optimizer's moments for the network being resumed): a tensor that is missing, of another
/// shape or left over is refused.
pub fn read_optimizer(
    dir: &Path,
    like: &[Tensor],
) -> Result<(Vec<Tensor>, Vec<Tensor>), DetectError> {
    let path = dir.join(OPTIMIZER_FILE);
    if !path.exists() {
        let message = if dir.join("optimizer.bpk").exists() {
            format!(
                "no {OPTIMIZER_FILE}: the checkpoint was written by burn's optimizer, before the \
                 training engine; it loads as a model and can be fine-tuned, not resumed"
            )
        } else {
            format!("no {OPTIMIZER_FILE}")
        };
        return Err(DetectError::Resume {
            path: dir.to_owned(),
            message,
        });
    }
    let bytes = read_bytes(&path)?;
    let bad = |message: String| DetectError::Resume {
        path: path.clone(),
        message: format!("unreadable optimizer state ({message})"),
    };
    let mut all = engine::read_tensors(&bytes).map_err(bad)?;
    if let Some(name) = all
        .keys()
        .find(|n| !MOMENT_PREFIXES.iter().any(|p| n.starts_with(p)))
    {
        return Err(bad(format!("unexpected tensor '{name}'")));
    }
    let misfit = |e: String| DetectError::Resume {
        path: path.clone(),
        message: format!("the optimizer state does not fit the network's tensors ({e})"),
    };
    let mut moment = |prefix: &str| -> Result<Vec<Tensor>, DetectError> {
        let names: Vec<String> = like.iter().map(|t| format!("{prefix}{}", t.name)).collect();
        let specs = names
            .iter()
            .zip(like)
            .map(|(n, t)| (n.as_str(), t.shape.as_slice()));
        let mut tensors = engine::take_tensors(&mut all, specs).map_err(misfit)?;
        for (t, l) in tensors.iter_mut().zip(like) {
            t.name.clone_from(&l.name);
        }
        Ok(tensors)
    };
    let [first, second] = MOMENT_PREFIXES;
    let (m, v) = (moment(first)?, moment(second)?);
    if let Some(extra) = all.keys().next() {
        return Err(misfit(format!("unexpected tensor '{extra}'")));
    }
    Ok((m, v))
}

fn optimizer_bytes(optim: &AdamW) -> Result<Vec<u8>, DetectError> {
    let mut all = Vec::new();
    for (prefix, moment) in MOMENT_PREFIXES
        .iter()
        .zip([&optim.moment_1, &optim.moment_2])
    {
        for t in moment {
            all.push(Tensor {
                name: format!("{prefix}{}", t.name),
                ..t.clone()
            });
        }
    }
    engine::write_tensors(&all)
}

/// Writes a model directory (and, while training, the optimizer and run state) under the
/// claim `lock` on it: built in a staging folder beside it and renamed into place, so a
/// killed run keeps the previous checkpoint. The claim is handed back, still held, for the
/// next checkpoint.
pub fn save_checkpoint(
    lock: io::OutputLock,
    config: &ModelConfig,
    net: &Net,
    training: Option<(&AdamW, &TrainState)>,
) -> Result<io::OutputLock, DetectError> {
    let staged = lock.stage_dir()?;
    let staging = staged.path();
    io::write_json(&staging.join(CONFIG_FILE), config)?;
    io::write_atomic(&staging.join(WEIGHTS_FILE), &weights_bytes(net)?)?;
    if let Some((optim, state)) = training {
        io::write_atomic(&staging.join(OPTIMIZER_FILE), &optimizer_bytes(optim)?)?;
        io::write_json(&staging.join(STATE_FILE), state)?;
    }
    Ok(staged.commit()?)
}

/// How far the training that wrote a model directory got.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Completion {
    /// No training state: a model saved as finished (after training or refining).
    Saved,
    /// The checkpoint of a training that reached its last step.
    Trained { steps: u64 },
    /// The checkpoint of a training stopped before its last step (killed, interrupted, or
    /// cut short by a cap): usable, but not the model the run was meant to give.
    Interrupted { step: u64, total_steps: Option<u64> },
}

/// Reads from `train.json` whether the model in `dir` is finished.
pub fn completion(dir: &Path) -> Result<Completion, DetectError> {
    let path = dir.join(STATE_FILE);
    if !path.exists() {
        return Ok(Completion::Saved);
    }
    let state: TrainState = io::read_json(&path)?;
    Ok(if state.is_complete() {
        Completion::Trained { steps: state.step }
    } else {
        Completion::Interrupted {
            step: state.step,
            total_steps: state.total_steps,
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Saves of the same weights are byte for byte the same (before the header was sorted,
    /// the metadata's order changed between saves), with the header's keys sorted, and load
    /// back to the same weights.
    #[test]
    fn saves_of_the_same_weights_are_byte_identical_and_load_back_equal() {
        let device = crate::device();
        let config = ModelConfig::new(vec!["a".into(), "b".into()], 32, 24);
        let net = Net::new(&config, 7, &device);
        let first = weights_bytes(&net).unwrap();
        for _ in 0..8 {
            assert!(weights_bytes(&net).unwrap() == first, "a save differs");
        }
        let n = u64::from_le_bytes(first[..8].try_into().unwrap()) as usize;
        assert_eq!(n % 8, 0);
        let header: serde_json::Value = serde_json::from_slice(&first[8..8 + n]).unwrap();
        let keys = |v: &serde_json::Value| -> Vec<String> {
            v.as_object().unwrap().keys().cloned().collect()
        };
        assert_eq!(
            keys(&header["__metadata__"]),
            ["format", "producer", "version"]
        );
        // In the file itself (a parsed map may sort its keys), the metadata's keys in order.
        let text = std::str::from_utf8(&first[8..8 + n]).unwrap();
        let at: Vec<usize> = ["\"format\"", "\"producer\"", "\"version\""]
            .iter()
            .map(|k| text.find(k).unwrap())
            .collect();
        assert!(at.windows(2).all(|w| w[0] < w[1]), "{text}");
        let back = net_from_bytes(first.clone(), &config, &device).unwrap();
        assert!(weights_bytes(&back).unwrap() == first);
        let tensors = engine::read_tensors(&first).unwrap();
        assert!(tensors.len() > 4, "{} tensors", tensors.len());
    }
}
