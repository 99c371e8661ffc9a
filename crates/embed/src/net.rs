//! The time-contrastive network: an RGB stream and a depth stream, each ending in a spatial
//! soft-argmax and a fully connected layer, concatenated into one embedding per crop.
//!
//! The paper fed the RGB crop through a pre-trained Inception-v3 (to Mixed_5d) and two more
//! convolutions; the default here is a small stream trained from scratch, which runs in about a
//! millisecond per crop on one CPU core and needs no weights from elsewhere. A pre-trained
//! backbone would bring features that already separate textures and shapes, so the triplet
//! loss would need far fewer frames and would generalise better to unseen grippers and
//! lighting; it would cost ~100× the compute per crop and tie the model to ImageNet statistics.
//! Swapping it in means replacing `rgb1..rgb3` and keeping the soft-argmax head.
//!
//! The spatial soft-argmax turns each feature channel into the expected image position of its
//! activation, so the embedding encodes *where* parts of the object are (which is what moves
//! when the object turns or a gripper closes); the RGB stream also keeps each channel's mean
//! activation, since pure positions lose colour and shading changes.

use burn::module::{Module, ModuleMapper, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::{relu, softmax};
use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{EmbedError, Result};

/// Architecture of the network; stored beside the weights so a model directory rebuilds itself.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NetConfig {
    /// Side of the square input crop.
    pub input_size: usize,
    /// Output channels of the three RGB convolutions (5×5/2, 3×3/2, 3×3/1).
    pub rgb_channels: [usize; 3],
    /// Output channels of the three depth convolutions (5×5/2, 3×3/1, 3×3/1), then max-pool 3/2.
    pub depth_channels: [usize; 3],
    /// Embedding size of each stream (paper: 16 + 16).
    pub rgb_dim: usize,
    pub depth_dim: usize,
    /// Logit scale of the spatial softmax.
    pub softmax_temperature: f32,
    /// Scale the concatenated embedding to unit length: bounds squared distances to [0, 4], so
    /// the triplet margin of 2.0 is meaningful and cannot be met by inflating the embedding.
    pub normalize: bool,
    /// Early downsampling before the streams' convolutions, for a large input (the
    /// frame-wide baseline's whole frame); `None` (object crops, files of earlier builds):
    /// the streams start at the input.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stem: Option<Stem>,
}

/// A strided stem, as the paper's Inception starts (stride-2 convolutions and pooling before
/// its main layers): each stream first maps non-overlapping `stride × stride` patches to a few
/// channels, then max-pools 3×3 with stride 2. Why: the frame-wide baseline sees the whole
/// frame at a size where the objects span as many pixels as in an object crop (a ~330 px
/// side, 47× a crop's pixels), where the streams' layers alone would cost tens of times an
/// object crop's step; the patch layer touches each input pixel once and the layers after it
/// run at about a crop's side, while small objects still reach them (max-pooling keeps the
/// strongest response of a patch, not an average that washes a small object out).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Stem {
    /// Kernel side and stride of the patch convolution.
    pub stride: usize,
    /// Output channels of the RGB and depth patch convolutions.
    pub rgb_channels: usize,
    pub depth_channels: usize,
}

impl Stem {
    /// Side the streams' layers start at (about the object crops' input).
    pub const TARGET_SIDE: usize = 48;

    /// The stem that brings an `input_size` input to about [`Stem::TARGET_SIDE`] (patch
    /// stride ⌈side / (2·48)⌉, then the pool's 2); `None` where the input is no larger than
    /// twice that, so object crops keep the plain network.
    pub fn for_input(input_size: usize) -> Option<Stem> {
        let stride = input_size.div_ceil(2 * Self::TARGET_SIDE);
        (stride > 1).then_some(Stem {
            stride,
            rgb_channels: 8,
            depth_channels: 4,
        })
    }

    /// Side after the patch convolution and the pool, `None` when nothing is left.
    fn out_side(&self, n: usize) -> Option<usize> {
        let n = (n >= self.stride).then(|| n / self.stride)?;
        (n >= 3).then(|| (n - 3) / 2 + 1)
    }
}

impl Default for NetConfig {
    fn default() -> Self {
        Self {
            input_size: 48,
            rgb_channels: [16, 32, 32],
            depth_channels: [16, 16, 8],
            rgb_dim: 16,
            depth_dim: 16,
            softmax_temperature: 1.0,
            normalize: true,
            stem: None,
        }
    }
}

impl NetConfig {
    pub fn embedding_dim(&self) -> usize {
        self.rgb_dim + self.depth_dim
    }

    /// Feature-map sides after each stream's convolutions, checked to be non-empty.
    fn map_sides(&self) -> Result<(usize, usize)> {
        let conv = |n: usize, k: usize, s: usize| (n >= k).then(|| (n - k) / s + 1);
        let start = match self.stem {
            Some(stem) => stem.out_side(self.input_size),
            None => Some(self.input_size),
        };
        let rgb = start
            .and_then(|n| conv(n, 5, 2))
            .and_then(|n| conv(n, 3, 2))
            .and_then(|n| conv(n, 3, 1));
        let depth = start
            .and_then(|n| conv(n, 5, 2))
            .and_then(|n| conv(n, 3, 1))
            .and_then(|n| conv(n, 3, 1))
            .and_then(|n| conv(n, 3, 2));
        match (rgb, depth) {
            (Some(r), Some(d)) => Ok((r, d)),
            _ => Err(EmbedError::Config(format!(
                "input size {} is too small for the network",
                self.input_size
            ))),
        }
    }

    pub fn validate(&self) -> Result<()> {
        self.map_sides()?;
        let chans = self.rgb_channels.iter().chain(&self.depth_channels);
        let stem_ok = self
            .stem
            .is_none_or(|s| s.stride > 0 && s.rgb_channels > 0 && s.depth_channels > 0);
        if chans.copied().any(|c| c == 0)
            || !stem_ok
            || self.rgb_dim == 0
            || self.depth_dim == 0
            || !crate::positive(self.softmax_temperature as f64)
        {
            return Err(EmbedError::Config(format!(
                "invalid network config {self:?}"
            )));
        }
        Ok(())
    }

    /// A network with He-uniform weights drawn from `seed` (zero biases). Burn's own
    /// initialisers draw from a backend-global generator that concurrent trainings share, so
    /// they would not give the same network for the same seed.
    pub fn init(&self, device: &Device, seed: u64) -> Result<TcnNet> {
        self.validate()?;
        let conv = |i, o, k, s| {
            Conv2dConfig::new([i, o], [k, k])
                .with_stride([s, s])
                .init(device)
        };
        let [r0, r1, r2] = self.rgb_channels;
        let [d0, d1, d2] = self.depth_channels;
        let (rgb_in, depth_in) = self
            .stem
            .map_or((3, 1), |s| (s.rgb_channels, s.depth_channels));
        let net = TcnNet {
            rgb_stem: self
                .stem
                .map(|s| conv(3, s.rgb_channels, s.stride, s.stride)),
            depth_stem: self
                .stem
                .map(|s| conv(1, s.depth_channels, s.stride, s.stride)),
            stem_pool: MaxPool2dConfig::new([3, 3]).with_strides([2, 2]).init(),
            rgb1: conv(rgb_in, r0, 5, 2),
            rgb2: conv(r0, r1, 3, 2),
            rgb3: conv(r1, r2, 3, 1),
            rgb_fc: LinearConfig::new(3 * r2, self.rgb_dim).init(device),
            depth1: conv(depth_in, d0, 5, 2),
            depth2: conv(d0, d1, 3, 1),
            depth3: conv(d1, d2, 3, 1),
            depth_pool: MaxPool2dConfig::new([3, 3]).with_strides([2, 2]).init(),
            depth_fc: LinearConfig::new(2 * d2, self.depth_dim).init(device),
            temperature: self.softmax_temperature,
            normalize: self.normalize,
        };
        let mut init = SeededInit {
            rng: ChaCha8Rng::seed_from_u64(seed),
        };
        Ok(net.map(&mut init))
    }
}

/// Replaces every parameter with seeded He-uniform values (weights) or zeros (biases).
struct SeededInit {
    rng: ChaCha8Rng,
}

impl ModuleMapper for SeededInit {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let rng = &mut self.rng;
        param.map(|t| {
            let dims = t.dims();
            let n: usize = dims.iter().product();
            // Conv weights are [out, in, kh, kw]; linear weights are [in, out]; biases 1-D.
            let fan_in = match D {
                4 => dims[1..].iter().product::<usize>(),
                2 => dims[0],
                _ => 0,
            };
            let values: Vec<f32> = if fan_in == 0 {
                vec![0.0; n]
            } else {
                let bound = (6.0 / fan_in as f32).sqrt();
                (0..n).map(|_| rng.random_range(-bound..bound)).collect()
            };
            let grad = t.is_require_grad();
            let fresh = Tensor::<D>::from_data(TensorData::new(values, dims), &t.device());
            if grad { fresh.require_grad() } else { fresh }
        })
    }
}

/// The two-stream embedding network; weights are shared across objects (one network embeds
/// every object's crops).
#[derive(Module, Debug)]
pub struct TcnNet {
    /// The strided stem ([`Stem`]; `None` for object crops, which then draw and store the
    /// same weights as before the stem existed).
    rgb_stem: Option<Conv2d>,
    depth_stem: Option<Conv2d>,
    stem_pool: MaxPool2d,
    rgb1: Conv2d,
    rgb2: Conv2d,
    rgb3: Conv2d,
    rgb_fc: Linear,
    depth1: Conv2d,
    depth2: Conv2d,
    depth3: Conv2d,
    depth_pool: MaxPool2d,
    depth_fc: Linear,
    temperature: f32,
    normalize: bool,
}

impl TcnNet {
    /// `rgb`: [B, 3, S, S], `depth`: [B, 1, S, S] → embeddings [B, rgb_dim + depth_dim].
    pub fn forward(&self, rgb: Tensor<4>, depth: Tensor<4>) -> Tensor<2> {
        let stem = |conv: &Option<Conv2d>, x: Tensor<4>| match conv {
            Some(c) => self.stem_pool.forward(relu(c.forward(x))),
            None => x,
        };
        let (rgb, depth) = (stem(&self.rgb_stem, rgb), stem(&self.depth_stem, depth));
        let x = relu(self.rgb1.forward(rgb));
        let x = relu(self.rgb2.forward(x));
        let x = relu(self.rgb3.forward(x));
        let [b, c, _, _] = x.dims();
        let pooled = x.clone().mean_dims(&[2, 3]).reshape([b, c]);
        let keypoints = spatial_soft_argmax(x, self.temperature);
        let rgb = self.rgb_fc.forward(Tensor::cat(vec![keypoints, pooled], 1));

        let d = relu(self.depth1.forward(depth));
        let d = relu(self.depth2.forward(d));
        let d = relu(self.depth3.forward(d));
        let d = self.depth_pool.forward(d);
        let depth = self
            .depth_fc
            .forward(spatial_soft_argmax(d, self.temperature));

        let e = Tensor::cat(vec![rgb, depth], 1);
        if self.normalize {
            let norm = e.clone().powi_scalar(2).sum_dim(1).add_scalar(1e-12).sqrt();
            e / norm
        } else {
            e
        }
    }
}

/// Spatial soft-argmax: per channel, a softmax over all positions and the expected (x, y)
/// position under it, in normalised coordinates where pixel centres span (−1, 1).
///
/// `features` [B, C, H, W] → [B, 2C], laid out `x_0, y_0, x_1, y_1, …`.
pub fn spatial_soft_argmax(features: Tensor<4>, temperature: f32) -> Tensor<2> {
    let [b, c, h, w] = features.dims();
    let device = features.device();
    let p = softmax(features.reshape([b, c, h * w]).mul_scalar(temperature), 2);
    let xs: Vec<f32> = (0..h * w)
        .map(|k| (2 * (k % w) + 1) as f32 / w as f32 - 1.0)
        .collect();
    let ys: Vec<f32> = (0..h * w)
        .map(|k| (2 * (k / w) + 1) as f32 / h as f32 - 1.0)
        .collect();
    let xs = Tensor::<3>::from_data(TensorData::new(xs, [1, 1, h * w]), &device);
    let ys = Tensor::<3>::from_data(TensorData::new(ys, [1, 1, h * w]), &device);
    let ex = (p.clone() * xs).sum_dim(2);
    let ey = (p * ys).sum_dim(2);
    Tensor::cat(vec![ex, ey], 2).reshape([b, 2 * c])
}

/// Triplet loss on squared L2 distances: mean of max(0, ‖a−p‖² − ‖a−n‖² + margin).
pub fn triplet_loss(
    anchor: Tensor<2>,
    positive: Tensor<2>,
    negative: Tensor<2>,
    margin: f32,
) -> Tensor<1> {
    let d_ap = (anchor.clone() - positive).powi_scalar(2).sum_dim(1);
    let d_an = (anchor - negative).powi_scalar(2).sum_dim(1);
    relu(d_ap - d_an + margin).mean()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn soft_argmax_of_one_hot_is_that_pixel() {
        let device = Device::flex();
        let (h, w) = (6, 10);
        for &(px, py) in &[(0usize, 0usize), (7, 2), (9, 5)] {
            let mut v = vec![0.0f32; 2 * h * w];
            v[py * w + px] = 1.0; // channel 0
            v[h * w + (h - 1 - py) * w + (w - 1 - px)] = 1.0; // channel 1, mirrored
            let t = Tensor::<4>::from_data(TensorData::new(v, [1, 2, h, w]), &device);
            // A large temperature makes the softmax of a one-hot map a one-hot distribution.
            let out = spatial_soft_argmax(t, 100.0)
                .into_data()
                .try_to_vec::<f32>()
                .unwrap();
            let nx = |x: usize| (2 * x + 1) as f32 / w as f32 - 1.0;
            let ny = |y: usize| (2 * y + 1) as f32 / h as f32 - 1.0;
            let expected = [nx(px), ny(py), nx(w - 1 - px), ny(h - 1 - py)];
            for (o, e) in out.iter().zip(expected) {
                assert!((o - e).abs() < 1e-4, "{out:?} vs {expected:?}");
            }
        }
    }

    #[test]
    fn same_seed_same_network_and_unit_embeddings() {
        let device = Device::flex();
        let cfg = NetConfig::default();
        let s = cfg.input_size;
        let rgb = Tensor::<4>::from_data(
            TensorData::new(
                (0..3 * s * s).map(|i| (i % 7) as f32 / 7.0).collect(),
                [1, 3, s, s],
            ),
            &device,
        );
        let depth = Tensor::<4>::zeros([1, 1, s, s], &device);
        let run = |seed| {
            cfg.init(&device, seed)
                .unwrap()
                .forward(rgb.clone(), depth.clone())
                .into_data()
                .try_to_vec::<f32>()
                .unwrap()
        };
        let a = run(3);
        assert_eq!(a, run(3));
        assert_ne!(a, run(4));
        assert_eq!(a.len(), 32);
        let n: f32 = a.iter().map(|v| v * v).sum();
        assert!((n - 1.0).abs() < 1e-4, "{n}");
        assert!(
            NetConfig {
                input_size: 10,
                ..cfg
            }
            .validate()
            .is_err()
        );
    }

    /// The stem brings a frame-sized input to about an object crop's side, and object crops
    /// keep the plain network.
    #[test]
    fn the_stem_brings_a_frame_to_a_crops_side() {
        assert_eq!(Stem::for_input(48), None);
        assert_eq!(Stem::for_input(96), None);
        let stem = Stem::for_input(329).unwrap();
        assert_eq!(stem.stride, 4);
        // 329 / 4 = 82 patches, pooled 3/2 → 40; the RGB stream then 18, 8, 6.
        assert_eq!(stem.out_side(329), Some(40));
        let cfg = NetConfig {
            input_size: 329,
            stem: Some(stem),
            ..NetConfig::default()
        };
        assert_eq!(cfg.map_sides().unwrap(), (6, 6));
        let device = Device::flex();
        let s = cfg.input_size;
        let rgb = Tensor::<4>::from_data(
            TensorData::new(
                (0..2 * 3 * s * s).map(|i| (i % 5) as f32 / 5.0).collect(),
                [2, 3, s, s],
            ),
            &device,
        );
        let depth = Tensor::<4>::zeros([2, 1, s, s], &device);
        let e = cfg.init(&device, 1).unwrap().forward(rgb, depth);
        assert_eq!(e.dims(), [2, 32]);
        // Too small for the stem, or a stem with no channels: refused.
        assert!(
            NetConfig {
                input_size: 40,
                ..cfg
            }
            .validate()
            .is_err()
        );
        let empty = Stem {
            rgb_channels: 0,
            ..stem
        };
        assert!(
            NetConfig {
                stem: Some(empty),
                ..cfg
            }
            .validate()
            .is_err()
        );
    }

    #[test]
    fn triplet_loss_by_hand() {
        let device = Device::flex();
        let t = |v: Vec<f32>| Tensor::<2>::from_data(TensorData::new(v, [2, 2]), &device);
        let a = t(vec![0.0, 0.0, 0.0, 0.0]);
        let p = t(vec![1.0, 0.0, 0.0, 0.0]);
        let n = t(vec![0.0, 2.0, 3.0, 0.0]);
        // Row 0: 1 − 4 + 2 = −1 → 0; row 1: 0 − 9 + 2 < 0 → 0; with margin 4: 1 and 0.
        let l = triplet_loss(a.clone(), p.clone(), n.clone(), 2.0).into_scalar::<f32>();
        assert_eq!(l, 0.0);
        let l = triplet_loss(a, p, n, 4.0).into_scalar::<f32>();
        assert!((l - 0.5).abs() < 1e-6, "{l}");
    }
}
