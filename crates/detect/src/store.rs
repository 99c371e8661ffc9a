//! Model directories: reading and writing configs, weights, optimizer state and run state.
//!
//! A model directory explains itself: `config.json` holds everything needed to rebuild the
//! network (architecture, labels, input size, normalisation), `model.safetensors` its weights.
//! Training adds `optimizer.bpk` and `train.json` so the run can be resumed.

use crate::error::DetectError;
use crate::model::{ModelConfig, Net};
use crate::train::TrainState;
use burn::optim::{ModuleOptimizer, OptimizerRecord};
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::{Bytes, Device};
use dreamitate_core::io;
use std::fs;
use std::path::Path;

pub const CONFIG_FILE: &str = "config.json";
pub const WEIGHTS_FILE: &str = "model.safetensors";
pub const OPTIMIZER_FILE: &str = "optimizer.bpk";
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
    let mut store = SafetensorsStore::from_bytes(Some(bytes));
    let bad = |message: String| DetectError::BadWeights {
        path: path.clone(),
        message,
    };
    let result = net.load_from(&mut store).map_err(|e| bad(e.to_string()))?;
    if !result.unused.is_empty() {
        return Err(bad(format!("unexpected tensors {:?}", result.unused)));
    }
    if !result.errors.is_empty() || !result.missing.is_empty() {
        return Err(bad(format!(
            "missing {:?}, errors {:?}",
            result.missing, result.errors
        )));
    }
    Ok(net)
}

/// Serialises the network's weights as safetensors bytes.
pub fn weights_bytes(net: &Net) -> Result<Vec<u8>, DetectError> {
    let mut store = SafetensorsStore::from_bytes(None);
    net.save_into(&mut store)
        .map_err(|e| DetectError::Setup(format!("cannot serialise weights: {e}")))?;
    store
        .get_bytes()
        .map_err(|e| DetectError::Setup(format!("cannot serialise weights: {e}")))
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

/// Reads the optimizer state of a checkpoint.
pub fn read_optimizer(dir: &Path) -> Result<OptimizerRecord, DetectError> {
    let path = dir.join(OPTIMIZER_FILE);
    let bytes = read_bytes(&path)?;
    OptimizerRecord::from_bytes(Bytes::from_bytes_vec(bytes)).map_err(|e| DetectError::Resume {
        path,
        message: format!("unreadable optimizer state ({e})"),
    })
}

/// Writes a model directory (and, while training, the optimizer and run state) next to `dir`
/// and renames it into place.
pub fn save_checkpoint(
    dir: &Path,
    config: &ModelConfig,
    net: &Net,
    training: Option<(&ModuleOptimizer, &TrainState)>,
) -> Result<(), DetectError> {
    let staging = io::staging_dir(dir);
    if staging.exists() {
        fs::remove_dir_all(&staging).map_err(|e| DetectError::Io {
            path: staging.clone(),
            message: e.to_string(),
        })?;
    }
    io::write_json(&staging.join(CONFIG_FILE), config)?;
    io::write_atomic(&staging.join(WEIGHTS_FILE), &weights_bytes(net)?)?;
    if let Some((optim, state)) = training {
        let bytes = optim
            .into_bytes()
            .map_err(|e| DetectError::Setup(format!("cannot serialise optimizer state: {e}")))?;
        io::write_atomic(&staging.join(OPTIMIZER_FILE), &bytes)?;
        io::write_json(&staging.join(STATE_FILE), state)?;
    }
    io::replace_dir(&staging, dir)?;
    Ok(())
}
