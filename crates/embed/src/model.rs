//! A trained embedding on disk: `embedding.json` (everything needed to rebuild the network and
//! cut its crops) beside `model.safetensors` (the weights), so a model directory explains itself.

use crate::error::{EmbedError, Result};
use crate::frame::FrameFit;
use crate::net::{NetConfig, TcnNet};
use crate::state::AppearanceEncoder;
use crate::triplet::TripletConfig;
use crate::tube::{Crop, CropConfig};
use burn::module::Module;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::{Device, Tensor, TensorData};
use dreamitate_core::io;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Version of `embedding.json` this build writes and reads.
pub const EMBEDDING_FORMAT_VERSION: u32 = 1;
const CONFIG_FILE: &str = "embedding.json";
const WEIGHTS_FILE: &str = "model.safetensors";

/// What the network was trained on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EmbeddingKind {
    /// Object tubes (the paper's object-centric features).
    ObjectTubes,
    /// Whole frames (the frame-wide TCN baseline).
    FrameWide,
}

/// Whether a count is 0 (a field left out of files where it is).
fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// How training went, kept with the model for the record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct TrainingSummary {
    pub steps: usize,
    pub batch: usize,
    pub seed: u64,
    pub tubes: usize,
    /// Views of the tubes trained on (0: the tubes as they are, and left out of the file as
    /// before views existed; see [`crate::frame`]).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub views: usize,
    pub crops: usize,
    pub seconds: f64,
    /// Mean loss over the first and the last tenth of the steps.
    pub first_loss: f64,
    pub final_loss: f64,
    /// Time-ordering accuracy on the training tubes and on held-out tubes (0.5 = chance).
    pub train_order_accuracy: f64,
    pub heldout_order_accuracy: Option<f64>,
    /// Where the tubes' boxes came from (`gt`, `blob`, a detector model).
    pub perception: String,
}

/// Contents of `embedding.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EmbeddingConfig {
    pub format_version: u32,
    pub kind: EmbeddingKind,
    pub net: NetConfig,
    pub crop: CropConfig,
    /// How a frame-wide model fits a whole frame into its input (files of earlier builds:
    /// stretched; an object model's file leaves it out, as before the field existed).
    #[serde(default, skip_serializing_if = "FrameFit::is_stretch")]
    pub frame_fit: FrameFit,
    /// Task objects in task order (the first is the anchor); empty for frame-wide models.
    pub labels: Vec<String>,
    pub triplet: TripletConfig,
    pub training: TrainingSummary,
}

/// A trained network ready to embed crops (inference on the CPU backend).
#[derive(Debug, Clone)]
pub struct Embedding {
    pub config: EmbeddingConfig,
    net: TcnNet,
    device: Device,
}

impl Embedding {
    pub fn new(config: EmbeddingConfig, net: TcnNet) -> Self {
        let device = Device::flex();
        Self {
            config,
            net: net.valid().to_device(&device),
            device,
        }
    }

    pub fn net(&self) -> &TcnNet {
        &self.net
    }

    /// Writes the model directory `dir`, replacing an existing one only once the new one is
    /// complete ([`Embedding::save_with`] with [`io::Existing::Replace`]).
    pub fn save(&self, dir: &Path) -> Result<()> {
        self.save_with(dir, io::Existing::Replace)
    }

    /// Writes the model directory `dir` under the output policy of [`io::StagedDir`]: claimed
    /// against a second writer, built beside it and renamed into place; an existing one is
    /// refused unless `existing` is `Replace`.
    pub fn save_with(&self, dir: &Path, existing: io::Existing) -> Result<()> {
        let staged = io::StagedDir::create(dir, existing)?;
        self.write_files(staged.path())?;
        staged.commit()?;
        Ok(())
    }

    /// Writes `dir/embedding.json` and `dir/model.safetensors` into an existing folder (a
    /// staging folder: see [`Embedding::save_with`]).
    pub fn write_files(&self, dir: &Path) -> Result<()> {
        let weights = dir.join(WEIGHTS_FILE);
        let mut store = SafetensorsStore::from_bytes(None);
        self.net
            .save_into(&mut store)
            .map_err(|e| model_err(&weights, e))?;
        let bytes = store.get_bytes().map_err(|e| model_err(&weights, e))?;
        // The same weights give the same file (burn's header order varies between saves).
        let bytes = io::sort_safetensors_header(bytes).map_err(|e| model_err(&weights, e))?;
        io::write_atomic(&weights, &bytes)?;
        io::write_json(&dir.join(CONFIG_FILE), &self.config)?;
        Ok(())
    }

    /// Reads a model directory written by [`Embedding::save`].
    pub fn load(dir: &Path) -> Result<Self> {
        let cfg_path = dir.join(CONFIG_FILE);
        if !cfg_path.exists() {
            return Err(EmbedError::Model {
                path: dir.to_owned(),
                message: format!("not an embedding directory (no {CONFIG_FILE})"),
            });
        }
        let config: EmbeddingConfig = io::read_json(&cfg_path)?;
        if config.format_version != EMBEDDING_FORMAT_VERSION {
            return Err(EmbedError::Model {
                path: cfg_path,
                message: format!(
                    "format version {} is not supported (this build reads {})",
                    config.format_version, EMBEDDING_FORMAT_VERSION
                ),
            });
        }
        config.crop.validate()?;
        if config.crop.size != config.net.input_size {
            return Err(EmbedError::Model {
                path: cfg_path,
                message: "crop size and network input size differ".into(),
            });
        }
        let weights = dir.join(WEIGHTS_FILE);
        let bytes = std::fs::read(&weights).map_err(|e| model_err(&weights, e))?;
        let device = Device::flex();
        let mut net = config.net.init(&device, 0)?;
        let mut store = SafetensorsStore::from_bytes(Some(bytes));
        let applied = net
            .load_from(&mut store)
            .map_err(|e| model_err(&weights, e))?;
        if !applied.missing.is_empty() || !applied.errors.is_empty() {
            return Err(EmbedError::Model {
                path: weights,
                message: format!(
                    "weights do not fit the network ({} missing, {} errors)",
                    applied.missing.len(),
                    applied.errors.len()
                ),
            });
        }
        Ok(Self {
            config,
            net,
            device,
        })
    }
}

fn model_err(path: &Path, e: impl std::fmt::Display) -> EmbedError {
    EmbedError::Model {
        path: path.to_owned(),
        message: e.to_string(),
    }
}

/// Stacks crops into the network's two input tensors.
pub(crate) fn batch_tensors(
    crops: &[&Crop],
    size: usize,
    device: &Device,
) -> Result<(Tensor<4>, Tensor<4>)> {
    let n = crops.len();
    let mut rgb = Vec::with_capacity(n * 3 * size * size);
    let mut depth = Vec::with_capacity(n * size * size);
    for c in crops {
        if c.rgb.len() != 3 * size * size || c.depth.len() != size * size {
            return Err(EmbedError::Size(format!(
                "crop has {} RGB and {} depth values; the network takes {size}x{size}",
                c.rgb.len(),
                c.depth.len()
            )));
        }
        rgb.extend_from_slice(&c.rgb);
        depth.extend_from_slice(&c.depth);
    }
    Ok((
        Tensor::from_data(TensorData::new(rgb, [n, 3, size, size]), device),
        Tensor::from_data(TensorData::new(depth, [n, 1, size, size]), device),
    ))
}

/// Embeds crops with any network on any device, in batches of 64.
pub(crate) fn embed_with(
    net: &TcnNet,
    crops: &[Crop],
    size: usize,
    device: &Device,
) -> Result<Vec<Vec<f32>>> {
    let mut out = Vec::with_capacity(crops.len());
    for chunk in crops.chunks(64) {
        let refs: Vec<&Crop> = chunk.iter().collect();
        let (rgb, depth) = batch_tensors(&refs, size, device)?;
        let e = net.forward(rgb, depth);
        let [_, d] = e.dims();
        let flat = e
            .into_data()
            .try_to_vec::<f32>()
            .map_err(|e| EmbedError::Size(format!("{e:?}")))?;
        out.extend(flat.chunks(d).map(|c| c.to_vec()));
    }
    Ok(out)
}

impl AppearanceEncoder for Embedding {
    fn crop_config(&self) -> &CropConfig {
        &self.config.crop
    }

    fn frame_fit(&self) -> FrameFit {
        self.config.frame_fit
    }

    fn embed(&self, crops: &[Crop]) -> Result<Vec<Vec<f32>>> {
        embed_with(&self.net, crops, self.config.crop.size, &self.device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Saves of the same weights write the same bytes (burn's header order varied between
    /// saves before it was sorted), and the saved model loads back to them.
    #[test]
    fn saves_of_the_same_embedding_are_byte_identical() {
        let net = NetConfig::default();
        let embedding = Embedding::new(
            EmbeddingConfig {
                format_version: EMBEDDING_FORMAT_VERSION,
                kind: EmbeddingKind::ObjectTubes,
                net,
                crop: CropConfig::default(),
                frame_fit: FrameFit::Stretch,
                labels: vec!["red".into(), "blue".into()],
                triplet: TripletConfig::default(),
                training: Default::default(),
            },
            net.init(&Device::flex(), 0).unwrap(),
        );
        let dir = tempfile::tempdir().unwrap();
        let weights = |k: usize| {
            let d = dir.path().join(format!("m{k}"));
            embedding.save(&d).unwrap();
            std::fs::read(d.join(WEIGHTS_FILE)).unwrap()
        };
        let first = weights(0);
        for k in 1..6 {
            assert!(weights(k) == first, "save {k} differs");
        }
        let back = Embedding::load(&dir.path().join("m0")).unwrap();
        let again = dir.path().join("again");
        back.save(&again).unwrap();
        assert!(std::fs::read(again.join(WEIGHTS_FILE)).unwrap() == first);
    }
}
