//! The detector network declared once, as a small layer graph built from a [`ModelConfig`].
//!
//! Both implementations of the network are derived from it: the burn [`Net`](crate::model::Net)
//! (inference, weights on disk, autodiff) builds one module per [`Layer`] and evaluates the
//! [`Op`]s with burn tensors, and the training [`Engine`](crate::engine::Engine) evaluates the
//! same ops over [`kernels`](crate::kernels) and runs them backwards with a generic tape.
//! Changing the network is one edit in [`Graph::of`]; parameter names, shapes and the
//! handles the engine reads weights by are generated from it, so a renamed or reshaped layer
//! cannot leave the two implementations disagreeing.
//!
//! A graph has two parts because two orders matter:
//! * the **layers**, in the order their initial weights are drawn from the seeded generator
//!   (and burn visits its parameters): changing it would change every network trained so far
//!   for the same seed;
//! * the **ops**, in evaluation order; the engine sums the gradients reaching a value in the
//!   reverse of this order, so it fixes the trained weights to the bit.

use crate::model::{BOX_CHANNELS, FINE_HEAD_STRIDE, ModelConfig};

/// Initial heatmap bias: sigmoid(-2.19) ≈ 0.1, the usual CenterNet prior, so the focal loss
/// does not start by shouting down millions of easy negatives.
pub const HEAT_PRIOR_BIAS: f32 = -2.19;

/// What a parameterised layer computes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LayerKind {
    /// 3×3 convolution without bias (batch norm's shift replaces it), batch norm, ReLU; padded
    /// by the dilation so a stride-1 block keeps its map size. The network's building block.
    ConvBn {
        cin: usize,
        cout: usize,
        stride: usize,
        dilation: usize,
    },
    /// 1×1 convolution with a bias starting at `bias_init`: projections and the heads.
    Conv1x1 {
        cin: usize,
        cout: usize,
        bias_init: f32,
    },
}

/// Handle of a layer of a [`Graph`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LayerId(usize);

impl LayerId {
    /// Position of the layer in [`Graph::layers`].
    pub fn index(self) -> usize {
        self.0
    }
}

/// Handle of a value (an op's output) of a [`Graph`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Value(usize);

impl Value {
    /// Position of the op computing this value in [`Graph::ops`].
    pub fn index(self) -> usize {
        self.0
    }
}

/// Handle of a trainable tensor: its position in [`Graph::weights`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WeightId(usize);

impl WeightId {
    pub fn index(self) -> usize {
        self.0
    }
}

/// Handle of a batch-norm running statistic: its position in [`Graph::stats`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StatId(usize);

impl StatId {
    pub fn index(self) -> usize {
        self.0
    }
}

/// The tensors of one layer, by handle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LayerParams {
    ConvBn {
        weight: WeightId,
        gamma: WeightId,
        beta: WeightId,
        running_mean: StatId,
        running_var: StatId,
    },
    Conv1x1 {
        weight: WeightId,
        bias: WeightId,
    },
}

/// One parameterised layer: its name in the model file (`{name}.conv.weight`, …), what it
/// computes and where its tensors are.
#[derive(Debug, Clone, PartialEq)]
pub struct Layer {
    pub name: &'static str,
    pub kind: LayerKind,
    pub params: LayerParams,
}

/// One step of the evaluation; its output is the [`Value`] of its position.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Op {
    /// The normalised input batch.
    Input,
    /// A layer applied to a value.
    Apply { layer: LayerId, x: Value },
    /// Nearest-neighbour resize of `x` to the size of `like`.
    UpsampleNearest { x: Value, like: Value },
    /// Bilinear resize (`align_corners = false`) of `x` to the size of `like`.
    UpsampleBilinear { x: Value, like: Value },
    /// Element-wise sum.
    Add(Value, Value),
    /// `[B, K·r², h, w]` to `[B, K, r·h, r·w]`: channel `k·r² + dy·r + dx` becomes pixel
    /// `(r·y + dy, r·x + dx)` of map `k` (a sub-pixel convolution's rearrangement).
    PixelShuffle { x: Value, r: usize },
}

/// A named tensor's place in the model file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorSpec {
    /// The burn parameter path, as the safetensors file names it.
    pub name: String,
    pub shape: Vec<usize>,
}

/// The network of a [`ModelConfig`]: layers, ops, outputs and the tensors they own.
#[derive(Debug, Clone, PartialEq)]
pub struct Graph {
    layers: Vec<Layer>,
    ops: Vec<Op>,
    /// Channels of every value.
    channels: Vec<usize>,
    weights: Vec<TensorSpec>,
    stats: Vec<TensorSpec>,
    heat: Value,
    boxes: Value,
    mask: Value,
}

impl Graph {
    /// The network of `config` (a validated one: the widths and label count are what sizes
    /// the layers).
    pub fn of(config: &ModelConfig) -> Self {
        let [c1, c2, c3] = config.widths;
        let k = config.labels.len();
        let up = config.mask_upscale();
        // Fine heads read the fused stride-2 features (c1 channels), v1 heads the stride-4 ones.
        let fine = config.head_stride == FINE_HEAD_STRIDE;
        let head_in = if fine { c1 } else { c2 };
        let mut g = Builder::default();
        // Layers in the order their initial weights are drawn. v2's head_fuse comes last, so
        // adding it left the initial weights of v1 networks unchanged.
        let enc1 = g.conv_bn("enc1", config.in_channels(), c1, 2, 1);
        let enc2 = g.conv_bn("enc2", c1, c2, 2, 1);
        let enc2b = g.conv_bn("enc2b", c2, c2, 1, 1);
        let enc3 = g.conv_bn("enc3", c2, c3, 2, 1);
        // Dilated: context wide enough to see a whole object and the gripper around it.
        let enc3b = g.conv_bn("enc3b", c3, c3, 1, 2);
        let lateral3 = g.conv1x1("lateral3", c3, c2, 0.0);
        let dec2 = g.conv_bn("dec2", c2, c2, 1, 1);
        let heat = g.conv1x1("heat", head_in, k, HEAT_PRIOR_BIAS);
        let boxes = g.conv1x1("boxes", head_in, BOX_CHANNELS * k, 0.0);
        let mask_reduce = g.conv1x1("mask_reduce", c2, c1, 0.0);
        let mask_fuse = g.conv_bn("mask_fuse", c1, c1, 1, 1);
        let mask = g.conv1x1("mask", c1, k * up * up, 0.0);
        // The fine heads' own stride-2 convolution: sharing the mask's fused features let the
        // centre loss, ~4× larger at stride 2, starve the mask (mask AP fell to 0).
        let head_fuse = fine.then(|| g.conv_bn("head_fuse", c1, c1, 1, 1));

        // The evaluation.
        let x = g.push(Op::Input, config.in_channels());
        let e1 = g.apply(enc1, x);
        let e2 = g.apply(enc2, e1);
        let e2 = g.apply(enc2b, e2);
        let e3 = g.apply(enc3, e2);
        let e3 = g.apply(enc3b, e3);
        // FPN-style top-down path: project, upsample and add rather than concatenate, which
        // keeps the stride-4 convolution at c2 input channels (a third of the cost).
        let lateral = g.apply(lateral3, e3);
        let lateral = g.upsample_nearest(lateral, e2);
        let d2 = g.add(lateral, e2);
        let d2 = g.apply(dec2, d2);
        // Back to stride 2 for the mask, fused with the encoder's stride-2 features so mask
        // edges stay sharp.
        let reduced = g.apply(mask_reduce, d2);
        let reduced = g.upsample_bilinear(reduced, e1);
        let fused = g.add(reduced, e1);
        let head_features = match head_fuse {
            Some(layer) => g.apply(layer, fused),
            None => d2,
        };
        let mask_features = g.apply(mask_fuse, fused);
        let heat = g.apply(heat, head_features);
        let boxes = g.apply(boxes, head_features);
        let mask = g.apply(mask, mask_features);
        let mask = g.pixel_shuffle(mask, up);
        g.finish(heat, boxes, mask)
    }

    /// The layers, in the order their initial weights are drawn.
    pub fn layers(&self) -> &[Layer] {
        &self.layers
    }

    /// The ops, in evaluation order; op `i` computes value `i`.
    pub fn ops(&self) -> &[Op] {
        &self.ops
    }

    /// Channels of a value.
    pub fn channels(&self, v: Value) -> usize {
        self.channels[v.0]
    }

    /// The trainable tensors, in layer order (each layer's in burn's field order).
    pub fn weights(&self) -> &[TensorSpec] {
        &self.weights
    }

    /// Batch norm's running statistics, in layer order.
    pub fn stats(&self) -> &[TensorSpec] {
        &self.stats
    }

    /// The outputs: centre heatmap logits, box regression and mask logits.
    pub fn outputs(&self) -> [Value; 3] {
        [self.heat, self.boxes, self.mask]
    }

    /// The values an op reads, in its argument order.
    pub fn inputs(op: &Op) -> Vec<Value> {
        match *op {
            Op::Input => Vec::new(),
            Op::Apply { x, .. } | Op::PixelShuffle { x, .. } => vec![x],
            Op::UpsampleNearest { x, like } | Op::UpsampleBilinear { x, like } => vec![x, like],
            Op::Add(a, b) => vec![a, b],
        }
    }
}

/// Collects layers and ops, generating each layer's tensor names and handles.
#[derive(Default)]
struct Builder {
    layers: Vec<Layer>,
    ops: Vec<Op>,
    channels: Vec<usize>,
    weights: Vec<TensorSpec>,
    stats: Vec<TensorSpec>,
}

impl Builder {
    fn weight(&mut self, layer: &str, field: &str, shape: Vec<usize>) -> WeightId {
        let name = format!("{layer}.{field}");
        self.weights.push(TensorSpec { name, shape });
        WeightId(self.weights.len() - 1)
    }

    fn stat(&mut self, layer: &str, field: &str, shape: Vec<usize>) -> StatId {
        let name = format!("{layer}.{field}");
        self.stats.push(TensorSpec { name, shape });
        StatId(self.stats.len() - 1)
    }

    fn layer(&mut self, name: &'static str, kind: LayerKind, params: LayerParams) -> LayerId {
        self.layers.push(Layer { name, kind, params });
        LayerId(self.layers.len() - 1)
    }

    /// Tensors under burn's names: `{name}.conv.weight` and `{name}.bn.*` of its `ConvBn`.
    fn conv_bn(
        &mut self,
        name: &'static str,
        cin: usize,
        cout: usize,
        stride: usize,
        dilation: usize,
    ) -> LayerId {
        let params = LayerParams::ConvBn {
            weight: self.weight(name, "conv.weight", vec![cout, cin, 3, 3]),
            gamma: self.weight(name, "bn.gamma", vec![cout]),
            beta: self.weight(name, "bn.beta", vec![cout]),
            running_mean: self.stat(name, "bn.running_mean", vec![cout]),
            running_var: self.stat(name, "bn.running_var", vec![cout]),
        };
        let kind = LayerKind::ConvBn {
            cin,
            cout,
            stride,
            dilation,
        };
        self.layer(name, kind, params)
    }

    /// Tensors under burn's names of a `Conv2d`: `{name}.weight`, `{name}.bias`.
    fn conv1x1(&mut self, name: &'static str, cin: usize, cout: usize, bias_init: f32) -> LayerId {
        let params = LayerParams::Conv1x1 {
            weight: self.weight(name, "weight", vec![cout, cin, 1, 1]),
            bias: self.weight(name, "bias", vec![cout]),
        };
        let kind = LayerKind::Conv1x1 {
            cin,
            cout,
            bias_init,
        };
        self.layer(name, kind, params)
    }

    fn push(&mut self, op: Op, channels: usize) -> Value {
        self.ops.push(op);
        self.channels.push(channels);
        Value(self.ops.len() - 1)
    }

    fn apply(&mut self, layer: LayerId, x: Value) -> Value {
        let (cin, cout) = match self.layers[layer.0].kind {
            LayerKind::ConvBn { cin, cout, .. } | LayerKind::Conv1x1 { cin, cout, .. } => {
                (cin, cout)
            }
        };
        // A wiring mistake in `Graph::of`, not a property of the input: every architecture's
        // graph is built by the tests.
        assert_eq!(
            self.channels[x.0], cin,
            "layer '{}' reads a value of the wrong width",
            self.layers[layer.0].name
        );
        self.push(Op::Apply { layer, x }, cout)
    }

    fn upsample_nearest(&mut self, x: Value, like: Value) -> Value {
        self.push(Op::UpsampleNearest { x, like }, self.channels[x.0])
    }

    fn upsample_bilinear(&mut self, x: Value, like: Value) -> Value {
        self.push(Op::UpsampleBilinear { x, like }, self.channels[x.0])
    }

    fn add(&mut self, a: Value, b: Value) -> Value {
        assert_eq!(
            self.channels[a.0], self.channels[b.0],
            "adding values of different widths"
        );
        self.push(Op::Add(a, b), self.channels[a.0])
    }

    /// The identity for `r = 1` (no op).
    fn pixel_shuffle(&mut self, x: Value, r: usize) -> Value {
        if r == 1 {
            return x;
        }
        self.push(Op::PixelShuffle { x, r }, self.channels[x.0] / (r * r))
    }

    fn finish(self, heat: Value, boxes: Value, mask: Value) -> Graph {
        Graph {
            layers: self.layers,
            ops: self.ops,
            channels: self.channels,
            weights: self.weights,
            stats: self.stats,
            heat,
            boxes,
            mask,
        }
    }
}

/// One config of every architecture and head stride it allows (two labels, 32×24; depth on
/// the last, so a four-channel input is covered too): what the tests run the network on.
#[cfg(test)]
pub(crate) fn every_architecture() -> Vec<ModelConfig> {
    use crate::model::Architecture;
    let base = ModelConfig::new(vec!["a".into(), "b".into()], 32, 24);
    let mut configs: Vec<ModelConfig> = Architecture::ALL
        .iter()
        .flat_map(|a| {
            a.head_strides().iter().map(|&s| {
                base.clone()
                    .with_mask_stride(a.mask_stride())
                    .with_head_stride(s)
            })
        })
        .collect();
    if let Some(last) = configs.last_mut() {
        last.use_depth = true;
    }
    configs
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Architecture;

    fn configs() -> Vec<ModelConfig> {
        let configs = every_architecture();
        let archs: Vec<Architecture> = configs.iter().map(|c| c.architecture).collect();
        assert_eq!(
            archs,
            [
                Architecture::CentreMaskV1,
                Architecture::FineHeadsV2,
                Architecture::FullMaskV3,
                Architecture::FullMaskV3
            ]
        );
        configs
    }

    /// The names a model file holds are the ones every model so far was written with.
    #[test]
    fn tensor_names_are_the_model_files_names() {
        let v1 = Graph::of(&configs()[0]);
        let names: Vec<&str> = v1.weights().iter().map(|t| t.name.as_str()).collect();
        assert_eq!(
            &names[..4],
            &[
                "enc1.conv.weight",
                "enc1.bn.gamma",
                "enc1.bn.beta",
                "enc2.conv.weight"
            ]
        );
        assert!(names.contains(&"lateral3.weight") && names.contains(&"heat.bias"));
        assert!(!names.iter().any(|n| n.starts_with("head_fuse")));
        assert_eq!(v1.weights().len(), 7 * 3 + 5 * 2);
        assert_eq!(v1.stats()[0].name, "enc1.bn.running_mean");
        assert_eq!(v1.stats().len(), 7 * 2);
        let v2 = Graph::of(&configs()[1]);
        assert_eq!(v2.layers().last().map(|l| l.name), Some("head_fuse"));
        assert_eq!(
            v2.weights()[v2.weights().len() - 1].name,
            "head_fuse.bn.beta"
        );
    }

    /// Ops only read values computed before them, the outputs have the widths the heads
    /// promise, and every layer is applied exactly once (each weight gets one gradient).
    #[test]
    fn every_architecture_is_a_well_formed_graph() {
        for config in configs() {
            let g = Graph::of(&config);
            let k = config.labels.len();
            for (i, op) in g.ops().iter().enumerate() {
                assert!(Graph::inputs(op).iter().all(|v| v.index() < i), "{op:?}");
            }
            let [heat, boxes, mask] = g.outputs();
            assert_eq!(
                [g.channels(heat), g.channels(boxes), g.channels(mask)],
                [k, BOX_CHANNELS * k, k]
            );
            let mut uses = vec![0; g.layers().len()];
            for op in g.ops() {
                if let Op::Apply { layer, .. } = op {
                    uses[layer.0] += 1;
                }
            }
            assert!(
                uses.iter().all(|&u| u == 1),
                "{:?}: {uses:?}",
                config.architecture
            );
        }
    }
}
