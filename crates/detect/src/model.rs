//! The network: a small fully convolutional encoder–decoder with per-label centre, box and mask
//! heads.
//!
//! # Why this design and not Mask R-CNN
//!
//! In dreamitate every label names exactly one object instance, and a frame holds at most one of
//! each. That removes the two problems Mask R-CNN's machinery exists for — an unknown number of
//! instances per class, and assigning proposals to them — so region proposals, anchors, RoI
//! align and non-maximum suppression are all dead weight. What is left is, per label:
//!
//! * a **centre heatmap** at stride 4 whose peak is the object (CenterNet-style, trained with the
//!   penalty-reduced focal loss on a Gaussian target); its value at the peak is the object's
//!   score, and a low peak everywhere says "not in view", which is what the re-dreaming loop
//!   needs;
//! * the **amodal box** read at the peak: sub-cell offset of the box centre and log width /
//!   height in cells. Because the box belongs to the label, not to the visible pixels, the head
//!   learns from dreamed occlusions to extend a half-hidden object to its full size;
//! * a **visible-mask logit map**, from the decoder features upsampled and fused with the
//!   stride-2 encoder features so mask edges stay sharp; v1/v2 read it at stride 2, v3
//!   ([`Architecture::FullMaskV3`]) at full resolution through a sub-pixel convolution.
//!
//! The encoder has three stride-2 stages (16, 32, 64 channels, the last one dilated for context
//! wide enough to see a whole object and the gripper around it) and an FPN-style top-down step
//! back to stride 4. The whole net is about 85 k parameters and 60 M multiply-adds per 160×120
//! frame (Mask R-CNN with a ResNet-50 FPN needs on the order of 100 G at its usual input size):
//! that is what lets it run in a few milliseconds on one CPU core and train in minutes on two.

use crate::graph::{Graph, LayerKind, Op, Value};
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Output stride of the centre and box heads of the original architecture
/// ([`Architecture::CentreMaskV1`]).
pub const HEAD_STRIDE: usize = 4;
/// Output stride of the centre and box heads of [`Architecture::FineHeadsV2`].
pub const FINE_HEAD_STRIDE: usize = 2;
/// Stride of the features the mask head reads, and the mask stride of v1 and v2.
pub const MASK_FEATURE_STRIDE: usize = 2;
/// Mask stride of [`Architecture::FullMaskV3`]: one logit per input pixel.
pub const FULL_MASK_STRIDE: usize = 1;
/// Box channels per label: centre offset x, y (cells) and log width, log height (cells).
pub const BOX_CHANNELS: usize = 4;

/// Largest network input side (pixels). Well above any camera the pipeline uses (640x480), and
/// small enough that one training image's activations fit in memory.
pub const MAX_INPUT_SIDE: u32 = 2048;
/// Largest layer width (channels) a `config.json` may ask for.
pub const MAX_LAYER_WIDTH: usize = 1024;

/// Everything needed to rebuild the network; stored as `config.json` beside the weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Which network the weights belong to; an unknown name in a file is refused when it is
    /// read, so a file from another network is never misread.
    pub architecture: Architecture,
    /// Task labels in order; one heatmap/box/mask channel group per label.
    pub labels: Vec<String>,
    /// Network input width in pixels (frames of other sizes are resized).
    pub input_width: u32,
    /// Network input height in pixels.
    pub input_height: u32,
    /// Whether depth is fed as a fourth input channel.
    pub use_depth: bool,
    /// Per-channel RGB mean subtracted after scaling to `[0, 1]`.
    pub rgb_mean: [f32; 3],
    /// Per-channel RGB standard deviation.
    pub rgb_std: [f32; 3],
    /// Depth (metres) mapped to 0; missing depth (0 m) stays 0 after normalisation.
    pub depth_mean: f32,
    /// Depth scale (metres per unit).
    pub depth_std: f32,
    /// Encoder widths of the three stride-2 stages.
    pub widths: [usize; 3],
    /// Output stride of the centre and box heads: 4 for v1, 2 for v2, either for v3 (so it is
    /// not implied by the architecture). Files written before the field existed are stride 4.
    #[serde(default = "default_head_stride")]
    pub head_stride: usize,
    /// Output stride of the mask head: 2 for v1 and v2, 1 for v3. Implied by the
    /// architecture ([`Architecture::mask_stride`], checked by [`ModelConfig::validate`]) but
    /// kept in the file: every `config.json` written so far holds it, and the networks and the
    /// training engine read the strides, not the name. Files written before the field existed
    /// are stride 2.
    #[serde(default = "default_mask_stride")]
    pub mask_stride: usize,
}

fn default_head_stride() -> usize {
    HEAD_STRIDE
}

fn default_mask_stride() -> usize {
    MASK_FEATURE_STRIDE
}

/// The detector networks this build can rebuild, written in `config.json` by name.
///
/// The name is what a model directory says it is; an unknown one (a file from another network
/// or a newer build) is refused when the file is read, with the names this build knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Architecture {
    /// `dreamitate-centre-mask-v1`, the original network: centre and box heads at stride 4,
    /// mask at stride 2.
    CentreMaskV1,
    /// `dreamitate-centre-mask-v2`: centre and box heads at stride 2, on their own
    /// convolution over the stride-2 fusion that feeds the mask.
    ///
    /// Why: at the simulator's 160×120 the task objects are 8–20 px across, two to five
    /// stride-4 cells, and the stride-4 boxes of v1 were off by 1–3 px (AP75 ≈ 0.02). The
    /// stride-2 fusion already exists for the mask, so the finer heads cost one 3×3 and two
    /// 1×1 convolutions. A separate name makes a build that predates it refuse such a model
    /// clearly instead of misreading its weights.
    FineHeadsV2,
    /// `dreamitate-centre-mask-v3`: the mask at full resolution; the mask convolution
    /// predicts the 2×2 pixels of every stride-2 cell (a sub-pixel convolution, "pixel
    /// shuffle"), with the centre and box heads at stride 4 or 2.
    ///
    /// Why: the ring's visible tube is 1–2 px wide and the mostly hidden bowl shows a thin
    /// rim, so a stride-2 cell is often only partly covered; with soft stride-2 targets a
    /// calibrated head gives p < ½ there and the thresholded mask loses the object (an ideal
    /// stride-2 mask reaches a median IoU of only 0.64 on the ring's held-out masks).
    /// Predicting the sub-pixels costs one 1×1 convolution with four times the outputs.
    FullMaskV3,
}

impl Architecture {
    /// Every architecture, oldest first.
    pub const ALL: [Architecture; 3] = [
        Architecture::CentreMaskV1,
        Architecture::FineHeadsV2,
        Architecture::FullMaskV3,
    ];

    /// The name written in `config.json`.
    pub fn name(self) -> &'static str {
        match self {
            Architecture::CentreMaskV1 => "dreamitate-centre-mask-v1",
            Architecture::FineHeadsV2 => "dreamitate-centre-mask-v2",
            Architecture::FullMaskV3 => "dreamitate-centre-mask-v3",
        }
    }

    /// The head strides the network may have.
    pub fn head_strides(self) -> &'static [usize] {
        match self {
            Architecture::CentreMaskV1 => &[HEAD_STRIDE],
            Architecture::FineHeadsV2 => &[FINE_HEAD_STRIDE],
            Architecture::FullMaskV3 => &[HEAD_STRIDE, FINE_HEAD_STRIDE],
        }
    }

    /// The mask stride of the network.
    pub fn mask_stride(self) -> usize {
        match self {
            Architecture::CentreMaskV1 | Architecture::FineHeadsV2 => MASK_FEATURE_STRIDE,
            Architecture::FullMaskV3 => FULL_MASK_STRIDE,
        }
    }

    /// The architecture of a head/mask stride pair (unsupported pairs are caught by
    /// [`ModelConfig::validate`]).
    fn of_strides(head_stride: usize, mask_stride: usize) -> Self {
        match (head_stride, mask_stride) {
            (_, FULL_MASK_STRIDE) => Architecture::FullMaskV3,
            (FINE_HEAD_STRIDE, _) => Architecture::FineHeadsV2,
            _ => Architecture::CentreMaskV1,
        }
    }
}

impl std::fmt::Display for Architecture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Architecture {
    type Err = String;

    /// An architecture by its name; an unknown name is an error that lists the known ones.
    fn from_str(s: &str) -> Result<Self, String> {
        Architecture::ALL
            .into_iter()
            .find(|a| a.name() == s)
            .ok_or_else(|| {
                let known: Vec<String> =
                    Architecture::ALL.iter().map(|a| format!("'{a}'")).collect();
                format!(
                    "architecture '{s}' is not supported (this build knows {})",
                    known.join(", ")
                )
            })
    }
}

impl TryFrom<String> for Architecture {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        s.parse()
    }
}

impl From<Architecture> for String {
    fn from(a: Architecture) -> Self {
        a.name().to_owned()
    }
}

impl ModelConfig {
    /// The input size the network takes for images of `w × h`: each side rounded down to a
    /// multiple of 8, its total stride (at least 8); frames are resized to it.
    pub fn stride_size(w: u32, h: u32) -> (u32, u32) {
        let round = |v: u32| (v / 8 * 8).max(8);
        (round(w), round(h))
    }

    /// The default small network for `labels` at `width × height`.
    pub fn new(labels: Vec<String>, width: u32, height: u32) -> Self {
        Self {
            architecture: Architecture::CentreMaskV1,
            labels,
            input_width: width,
            input_height: height,
            use_depth: false,
            rgb_mean: [0.45, 0.45, 0.45],
            rgb_std: [0.25, 0.25, 0.25],
            depth_mean: 0.8,
            depth_std: 0.3,
            widths: [16, 32, 64],
            head_stride: HEAD_STRIDE,
            mask_stride: MASK_FEATURE_STRIDE,
        }
    }

    /// The same network with its centre and box heads at `stride` (2 or 4), under the
    /// architecture name that goes with it.
    pub fn with_head_stride(mut self, stride: usize) -> Self {
        self.head_stride = stride;
        self.architecture = Architecture::of_strides(self.head_stride, self.mask_stride);
        self
    }

    /// The same network with its mask at `stride` (1: full resolution, or 2), under the
    /// architecture name that goes with it.
    pub fn with_mask_stride(mut self, stride: usize) -> Self {
        self.mask_stride = stride;
        self.architecture = Architecture::of_strides(self.head_stride, self.mask_stride);
        self
    }

    /// How many mask pixels per side each stride-2 feature cell predicts (1 or 2).
    pub fn mask_upscale(&self) -> usize {
        (MASK_FEATURE_STRIDE / self.mask_stride.max(1)).max(1)
    }

    /// Number of input channels.
    pub fn in_channels(&self) -> usize {
        if self.use_depth { 4 } else { 3 }
    }

    /// Size of the heatmap grid `[h, w]`.
    pub fn head_size(&self) -> [usize; 2] {
        [
            (self.input_height as usize).div_ceil(self.head_stride),
            (self.input_width as usize).div_ceil(self.head_stride),
        ]
    }

    /// Size of the mask grid `[h, w]`.
    pub fn mask_size(&self) -> [usize; 2] {
        [
            (self.input_height as usize).div_ceil(self.mask_stride),
            (self.input_width as usize).div_ceil(self.mask_stride),
        ]
    }

    /// Checks what the network needs: a known architecture, labels, an input size the strides
    /// divide and within the limits, and finite normalisation. It runs before anything is
    /// allocated from the config: a `config.json` or a command line asking for a 100,000-pixel
    /// input would otherwise abort on allocation.
    pub fn validate(&self) -> Result<(), String> {
        let head_strides = self.architecture.head_strides();
        let mask_stride = self.architecture.mask_stride();
        if !head_strides.contains(&self.head_stride) {
            let allowed: Vec<String> = head_strides.iter().map(usize::to_string).collect();
            return Err(format!(
                "architecture '{}' has its heads at stride {}, not {}",
                self.architecture,
                allowed.join(" or "),
                self.head_stride
            ));
        }
        if self.mask_stride != mask_stride {
            return Err(format!(
                "architecture '{}' has its mask at stride {mask_stride}, not {}",
                self.architecture, self.mask_stride
            ));
        }
        if self.labels.is_empty() {
            return Err("a detector needs at least one label".into());
        }
        let mut seen = std::collections::BTreeSet::new();
        if let Some(dup) = self.labels.iter().find(|l| !seen.insert(l.as_str())) {
            return Err(format!("label '{dup}' appears twice"));
        }
        let stride = 8;
        if self.input_width == 0
            || self.input_height == 0
            || !(self.input_width as usize).is_multiple_of(stride)
            || !(self.input_height as usize).is_multiple_of(stride)
        {
            return Err(format!(
                "input size {}x{} must be a positive multiple of {stride}",
                self.input_width, self.input_height
            ));
        }
        if self.input_width > MAX_INPUT_SIDE || self.input_height > MAX_INPUT_SIDE {
            return Err(format!(
                "input_width x input_height {}x{} exceeds the limit of {MAX_INPUT_SIDE} pixels a \
                 side",
                self.input_width, self.input_height
            ));
        }
        if self.widths.contains(&0) {
            return Err("layer widths must be positive".into());
        }
        if let Some(w) = self.widths.iter().find(|w| **w > MAX_LAYER_WIDTH) {
            return Err(format!(
                "layer width {w} exceeds the limit of {MAX_LAYER_WIDTH} channels"
            ));
        }
        let norm = self
            .rgb_mean
            .iter()
            .chain(&self.rgb_std)
            .chain([&self.depth_mean, &self.depth_std]);
        if norm.clone().any(|v| !v.is_finite()) || self.rgb_std.iter().any(|s| *s <= 0.0) {
            return Err("normalisation constants must be finite with positive deviations".into());
        }
        if self.depth_std <= 0.0 {
            return Err("depth_std must be positive".into());
        }
        Ok(())
    }
}

/// Convolution + batch norm + ReLU ([`LayerKind::ConvBn`]).
#[derive(Module, Debug)]
pub struct ConvBn {
    conv: Conv2d,
    bn: BatchNorm,
}

impl ConvBn {
    fn new(cin: usize, cout: usize, stride: usize, dilation: usize, device: &Device) -> Self {
        Self {
            conv: Conv2dConfig::new([cin, cout], [3, 3])
                .with_stride([stride, stride])
                .with_dilation([dilation, dilation])
                .with_padding(PaddingConfig2d::Explicit(
                    dilation, dilation, dilation, dilation,
                ))
                .with_bias(false)
                .init(device),
            bn: BatchNormConfig::new(cout).init(device),
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        relu(self.bn.forward(self.conv.forward(x)))
    }
}

/// The burn module of one [`Layer`](crate::graph::Layer).
// A network holds a dozen of these, built once: boxing the larger variant would save nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
enum LayerModule {
    ConvBn(ConvBn),
    Conv1x1(Conv2d),
}

impl LayerModule {
    fn new(kind: LayerKind, device: &Device) -> Self {
        match kind {
            LayerKind::ConvBn {
                cin,
                cout,
                stride,
                dilation,
            } => LayerModule::ConvBn(ConvBn::new(cin, cout, stride, dilation, device)),
            LayerKind::Conv1x1 { cin, cout, .. } => {
                LayerModule::Conv1x1(Conv2dConfig::new([cin, cout], [1, 1]).init(device))
            }
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        match self {
            LayerModule::ConvBn(m) => m.forward(x),
            LayerModule::Conv1x1(m) => m.forward(x),
        }
    }

    // The two below skip the enum's own level, which burn's derive would name after the
    // variant (`enc1.ConvBn.conv.weight`): parameters keep the paths of the model files.
    fn visit_params<V: ModuleVisitor>(&self, visitor: &mut V) {
        match self {
            LayerModule::ConvBn(m) => m.visit(visitor),
            LayerModule::Conv1x1(m) => m.visit(visitor),
        }
    }

    fn map_params<M: ModuleMapper>(self, mapper: &mut M) -> Self {
        match self {
            LayerModule::ConvBn(m) => LayerModule::ConvBn(m.map(mapper)),
            LayerModule::Conv1x1(m) => LayerModule::Conv1x1(m.map(mapper)),
        }
    }
}

/// Raw network outputs for a batch.
#[derive(Debug, Clone)]
pub struct NetOutput {
    /// Centre heatmap logits `[B, K, H/s, W/s]`, s the head stride.
    pub heat: Tensor<4>,
    /// Box regression `[B, 4K, H/s, W/s]`: per label offset x, offset y, log w, log h.
    pub boxes: Tensor<4>,
    /// Visible-mask logits `[B, K, H/m, W/m]`, m the mask stride.
    pub mask: Tensor<4>,
}

/// The detector network: one burn module per layer of its [`Graph`], each under the layer's
/// name (so `enc1.conv.weight` is the parameter path, as in every model file), evaluated
/// op by op.
#[derive(Debug, Clone)]
pub struct Net {
    graph: Arc<Graph>,
    /// One per [`Graph::layers`], in that order.
    layers: Vec<LayerModule>,
}

/// Container type the parameter paths report for the network's own level.
const NET_CONTAINER: &str = "Struct:Net";

impl Net {
    /// A freshly initialised network. Weights come from `seed` alone (not from the backend's
    /// global generator), so the same seed gives the same network in any thread or process.
    pub fn new(config: &ModelConfig, seed: u64, device: &Device) -> Self {
        let graph = Arc::new(Graph::of(config));
        let mut init = SeededInit {
            rng: ChaCha8Rng::seed_from_u64(seed),
            next_id: 1,
            layer: None,
            path: Vec::new(),
            device: device.clone(),
        };
        // Initial values are drawn layer by layer in the graph's layer order.
        let layers = graph
            .layers()
            .iter()
            .map(|layer| {
                init.layer = Some(layer.kind);
                LayerModule::new(layer.kind, device).map_params(&mut init)
            })
            .collect();
        Self { graph, layers }
    }

    /// The graph the network was built from.
    pub fn graph(&self) -> &Graph {
        &self.graph
    }

    /// Runs the network on a normalised batch `[B, C, H, W]`.
    pub fn forward(&self, x: Tensor<4>) -> NetOutput {
        let ops = self.graph.ops();
        // How many ops still read each value: the last reader takes it, the others a clone.
        let mut readers = vec![0usize; ops.len()];
        for op in ops {
            for v in Graph::inputs(op) {
                readers[v.index()] += 1;
            }
        }
        for v in self.graph.outputs() {
            readers[v.index()] += 1;
        }
        let mut values: Vec<Option<Tensor<4>>> = vec![None; ops.len()];
        let mut input = Some(x);
        let mut take = |values: &mut Vec<Option<Tensor<4>>>, v: Value| -> Tensor<4> {
            let i = v.index();
            readers[i] -= 1;
            let value = if readers[i] == 0 {
                values[i].take()
            } else {
                values[i].clone()
            };
            match value {
                Some(t) => t,
                None => unreachable!("the graph's ops read only values computed before them"),
            }
        };
        for (i, op) in ops.iter().enumerate() {
            let out = match *op {
                Op::Input => match input.take() {
                    Some(x) => x,
                    None => unreachable!("a graph has one input"),
                },
                Op::Apply { layer, x } => {
                    let x = take(&mut values, x);
                    self.layers[layer.index()].forward(x)
                }
                Op::UpsampleNearest { x, like } | Op::UpsampleBilinear { x, like } => {
                    let x = take(&mut values, x);
                    let [_, _, h, w] = take(&mut values, like).dims();
                    let mode = if matches!(op, Op::UpsampleNearest { .. }) {
                        InterpolateMode::Nearest
                    } else {
                        InterpolateMode::Bilinear
                    };
                    upsample(x, [h, w], mode)
                }
                Op::Add(a, b) => {
                    let a = take(&mut values, a);
                    a + take(&mut values, b)
                }
                Op::PixelShuffle { x, r } => pixel_shuffle(take(&mut values, x), r),
            };
            values[i] = Some(out);
        }
        let [heat, boxes, mask] = self.graph.outputs().map(|v| take(&mut values, v));
        NetOutput { heat, boxes, mask }
    }
}

/// `Module` by hand rather than derived, because the children are a list named after the
/// graph's layers (a derived `Vec` field would name them `layers.0`, `layers.1`, …); every
/// method but `visit` and `map` hands each layer to its module as the derive would.
impl Module for Net {
    fn collect_devices(&self, devices: burn::module::Devices) -> burn::module::Devices {
        self.layers
            .iter()
            .fold(devices, |d, l| l.collect_devices(d))
    }

    fn fork(self, device: &Device) -> Self {
        self.each(|l| l.fork(device))
    }

    fn to_device(self, device: &Device) -> Self {
        self.each(|l| l.to_device(device))
    }

    fn train(self) -> Self {
        self.each(Module::train)
    }

    fn valid(&self) -> Self {
        self.clone().each(|l| l.valid())
    }

    fn materialize(self) -> Self {
        self.each(Module::materialize)
    }

    fn visit<V: ModuleVisitor>(&self, visitor: &mut V) {
        for (layer, module) in self.graph.layers().iter().zip(&self.layers) {
            visitor.enter_module(layer.name, NET_CONTAINER);
            module.visit_params(visitor);
            visitor.exit_module(layer.name, NET_CONTAINER);
        }
    }

    fn map<M: ModuleMapper>(self, mapper: &mut M) -> Self {
        let Self { graph, layers } = self;
        let layers = graph
            .layers()
            .iter()
            .zip(layers)
            .map(|(layer, module)| {
                mapper.enter_module(layer.name, NET_CONTAINER);
                let module = module.map_params(mapper);
                mapper.exit_module(layer.name, NET_CONTAINER);
                module
            })
            .collect();
        Self { graph, layers }
    }
}

impl Net {
    fn each(self, f: impl FnMut(LayerModule) -> LayerModule) -> Self {
        Self {
            graph: self.graph,
            layers: self.layers.into_iter().map(f).collect(),
        }
    }
}

fn upsample(x: Tensor<4>, size: [usize; 2], mode: InterpolateMode) -> Tensor<4> {
    interpolate(
        x,
        InterpolateOptions::new(mode)
            .with_output_size(size)
            .with_align_corners(false),
    )
}

/// Rearranges `[B, K·r², h, w]` into `[B, K, r·h, r·w]`: channel `k·r² + dy·r + dx` becomes
/// pixel `(r·y + dy, r·x + dx)` of map `k`.
fn pixel_shuffle(x: Tensor<4>, r: usize) -> Tensor<4> {
    if r == 1 {
        return x;
    }
    let [b, c, h, w] = x.dims();
    let k = c / (r * r);
    x.reshape([b, k, r, r, h, w])
        .permute([0, 1, 4, 2, 5, 3])
        .reshape([b, k, h * r, w * r])
}

/// Re-initialises a layer's convolution weight (Kaiming-uniform over the fan-in) and bias
/// (zero, or the layer's `bias_init`) from a seeded generator, leaving batch norm as burn
/// makes it, and gives every parameter an id from its position in the network.
///
/// Position-based ids matter for burn's optimizer (the benchmark's reference step): its state
/// is keyed by parameter id, and safetensors files carry no ids, so a network rebuilt from a
/// file must get the same ids as the one that was saved.
struct SeededInit {
    rng: ChaCha8Rng,
    next_id: u64,
    /// The layer being initialised.
    layer: Option<LayerKind>,
    path: Vec<String>,
    device: Device,
}

impl ModuleMapper for SeededInit {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_owned());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let mut param = param;
        param.id = ParamId::from(self.next_id);
        self.next_id += 1;
        // Inside a ConvBn the convolution is the `conv` child; a 1×1 layer is the convolution.
        let (in_conv, bias_value) = match self.layer {
            Some(LayerKind::ConvBn { .. }) => (self.path.first().is_some_and(|p| p == "conv"), 0.0),
            Some(LayerKind::Conv1x1 { bias_init, .. }) => (true, bias_init),
            None => (false, 0.0),
        };
        if !in_conv {
            return param;
        }
        let is_weight = self.path.last().is_some_and(|f| f == "weight") && D == 4;
        let device = self.device.clone();
        let rng = &mut self.rng;
        param.map(|old| {
            let dims = old.dims();
            let n: usize = dims.iter().product();
            let values: Vec<f32> = if is_weight {
                let fan_in = (dims[1] * dims[2] * dims[3]).max(1) as f32;
                let bound = (6.0 / fan_in).sqrt();
                (0..n).map(|_| rng.random_range(-bound..bound)).collect()
            } else {
                vec![bias_value; n]
            };
            let require_grad = old.is_require_grad();
            Tensor::from_data(TensorData::new(values, dims), &device).set_require_grad(require_grad)
        })
    }
}

/// Number of scalar weights in a network (reported in logs and the model card).
pub fn num_params(net: &Net) -> usize {
    net.num_params()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_config_written_before_head_stride_existed_is_the_stride_4_network() {
        let mut v = serde_json::to_value(ModelConfig::new(vec!["a".into()], 32, 24)).unwrap();
        v.as_object_mut().unwrap().remove("head_stride");
        let old: ModelConfig = serde_json::from_value(v).unwrap();
        assert_eq!(old.head_stride, HEAD_STRIDE);
        assert_eq!(old.architecture, Architecture::CentreMaskV1);
        assert!(old.validate().is_ok());
        assert_eq!(old.head_size(), [6, 8]);
    }

    #[test]
    fn architecture_and_head_stride_must_agree() {
        let fine = ModelConfig::new(vec!["a".into()], 32, 24).with_head_stride(2);
        assert_eq!(fine.architecture, Architecture::FineHeadsV2);
        assert!(fine.validate().is_ok());
        assert_eq!(fine.head_size(), [12, 16]);
        let mixed = ModelConfig {
            head_stride: 4,
            ..fine.clone()
        };
        assert!(mixed.validate().unwrap_err().contains("stride 2"));
        let odd = ModelConfig::new(vec!["a".into()], 32, 24).with_head_stride(3);
        assert!(odd.validate().is_err());
        // An unknown name is refused when the file is read, naming what this build knows.
        let mut v = serde_json::to_value(&fine).unwrap();
        v["architecture"] = "mask-rcnn".into();
        let err = serde_json::from_value::<ModelConfig>(v)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("'mask-rcnn' is not supported")
                && err.contains("'dreamitate-centre-mask-v1', 'dreamitate-centre-mask-v2'"),
            "{err}"
        );
    }

    #[test]
    fn architecture_names_in_files_are_the_strings_they_always_were() {
        for (a, name) in Architecture::ALL.into_iter().zip([
            "dreamitate-centre-mask-v1",
            "dreamitate-centre-mask-v2",
            "dreamitate-centre-mask-v3",
        ]) {
            assert_eq!(serde_json::to_string(&a).unwrap(), format!("\"{name}\""));
            assert_eq!(name.parse::<Architecture>().unwrap(), a);
        }
        // A whole config round-trips to the same bytes.
        let c = ModelConfig::new(vec!["a".into()], 32, 24).with_mask_stride(1);
        let text = serde_json::to_string(&c).unwrap();
        assert!(
            text.contains(r#""architecture":"dreamitate-centre-mask-v3""#),
            "{text}"
        );
        let back: ModelConfig = serde_json::from_str(&text).unwrap();
        assert_eq!(back, c);
        assert_eq!(serde_json::to_string(&back).unwrap(), text);
    }

    #[test]
    fn pixel_shuffle_puts_each_channel_on_its_sub_pixel() {
        let device = crate::device();
        // One map, r = 2: channels 0..4 are the (dy, dx) = (0,0), (0,1), (1,0), (1,1) pixels.
        let values: Vec<f32> = (0..4 * 2 * 3).map(|v| v as f32).collect();
        let x = Tensor::<4>::from_data(TensorData::new(values, [1, 4, 2, 3]), &device);
        let y: Vec<f32> = pixel_shuffle(x, 2).into_data().try_into_vec().unwrap();
        let at = |c: usize, yy: usize, xx: usize| (c * 6 + yy * 3 + xx) as f32;
        // Output pixel (row 2·1 + 1, column 2·2 + 0) comes from channel 2 at cell (1, 2).
        assert_eq!(y[3 * 6 + 4], at(2, 1, 2));
        assert_eq!(y[0], at(0, 0, 0));
        assert_eq!(y[1], at(1, 0, 0));
        assert_eq!(y[6], at(2, 0, 0));
        assert_eq!(y[7], at(3, 0, 0));
        assert_eq!(y.len(), 24);
    }

    #[test]
    fn the_full_resolution_mask_has_its_own_name_and_old_files_keep_stride_2() {
        let full = ModelConfig::new(vec!["a".into()], 32, 24).with_mask_stride(1);
        assert_eq!(full.architecture, Architecture::FullMaskV3);
        assert!(full.validate().is_ok());
        assert_eq!(full.mask_size(), [24, 32]);
        assert!(full.clone().with_head_stride(2).validate().is_ok());
        let mislabelled = ModelConfig {
            mask_stride: 2,
            ..full.clone()
        };
        assert!(
            mislabelled
                .validate()
                .unwrap_err()
                .contains("mask at stride 1")
        );
        let v1_at_1 = ModelConfig {
            architecture: Architecture::CentreMaskV1,
            ..full
        };
        assert!(v1_at_1.validate().unwrap_err().contains("mask at stride 2"));
        let mut v = serde_json::to_value(ModelConfig::new(vec!["a".into()], 32, 24)).unwrap();
        v.as_object_mut().unwrap().remove("mask_stride");
        let old: ModelConfig = serde_json::from_value(v).unwrap();
        assert_eq!(old.mask_stride, MASK_FEATURE_STRIDE);
        assert!(old.validate().is_ok());
    }

    #[test]
    fn fine_heads_come_out_at_stride_2() {
        let device = crate::device();
        for stride in [4, 2] {
            let config =
                ModelConfig::new(vec!["a".into(), "b".into()], 32, 24).with_head_stride(stride);
            let net = Net::new(&config, 0, &device);
            let out = net.forward(Tensor::<4>::zeros([1, 3, 24, 32], &device));
            let [hh, wh] = config.head_size();
            assert_eq!(out.heat.dims(), [1, 2, hh, wh]);
            assert_eq!(out.boxes.dims(), [1, 8, hh, wh]);
            assert_eq!(out.mask.dims(), [1, 2, 12, 16]);
            let full = config.with_mask_stride(1);
            let out =
                Net::new(&full, 0, &device).forward(Tensor::<4>::zeros([1, 3, 24, 32], &device));
            assert_eq!(out.mask.dims(), [1, 2, 24, 32]);
        }
    }
}
