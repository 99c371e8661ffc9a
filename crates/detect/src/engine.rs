//! The training engine: the network's [`Graph`] evaluated forward and backward over
//! [`kernels`](crate::kernels), and AdamW, on weight buffers that convert to and from the
//! burn [`Net`] used for inference and stored on disk.
//!
//! Why a second implementation of the same network: training is where the time goes (a
//! detector over the three tasks' objects has ten minutes on two cores), and the flex
//! backend's autodiff spent 280–350 ms on a step the engine does in a fraction of that
//! (`dreamitate bench detect` gives both). Both implementations are derived from the one
//! graph: the engine reads each layer's tensors by the handles the graph generated, weights
//! enter and leave it through the burn network's safetensors file under the graph's names,
//! and a test checks, for every architecture, that its outputs and gradients equal burn
//! autodiff's on the same weights.

use crate::error::DetectError;
use crate::graph::{Graph, LayerKind, LayerParams, Op, StatId, TensorSpec, Value, WeightId};
use crate::kernels::{self, BnTape, ConvShape, Maps};
use crate::model::{ModelConfig, Net};
use crate::store;
use burn::tensor::Device;
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use std::collections::BTreeMap;
use std::rc::Rc;

/// Batch norm's running-statistics momentum, as burn's `BatchNorm` default.
const BN_MOMENTUM: f32 = 0.1;

/// One named tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    /// The burn parameter path (`enc1.conv.weight`, …), as files name it.
    pub name: String,
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

impl Tensor {
    fn zeros(spec: &TensorSpec) -> Self {
        Self {
            name: spec.name.clone(),
            shape: spec.shape.clone(),
            data: vec![0.0; spec.shape.iter().product()],
        }
    }
}

/// Every tensor of a network, in its graph's order: the trainable ones by [`WeightId`],
/// batch norm's running statistics by [`StatId`].
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    pub weights: Vec<Tensor>,
    pub stats: Vec<Tensor>,
}

/// Reads every F32 tensor of a safetensors file, by name.
pub fn read_tensors(bytes: &[u8]) -> Result<BTreeMap<String, Tensor>, String> {
    let st = SafeTensors::deserialize(bytes).map_err(|e| e.to_string())?;
    let mut tensors = BTreeMap::new();
    for (name, view) in st.tensors() {
        if view.dtype() != Dtype::F32 {
            return Err(format!("tensor '{name}' is {:?}, not F32", view.dtype()));
        }
        let data = view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        let shape = view.shape().to_vec();
        tensors.insert(name.clone(), Tensor { name, shape, data });
    }
    Ok(tensors)
}

/// Writes tensors as a safetensors file, each under its name.
pub fn write_tensors<'a>(
    tensors: impl IntoIterator<Item = &'a Tensor>,
) -> Result<Vec<u8>, DetectError> {
    let bytes: Vec<(&str, Vec<usize>, Vec<u8>)> = tensors
        .into_iter()
        .map(|t| {
            let b = t.data.iter().flat_map(|v| v.to_le_bytes()).collect();
            (t.name.as_str(), t.shape.clone(), b)
        })
        .collect();
    let views = bytes
        .iter()
        .map(|(n, s, b)| Ok((*n, TensorView::new(Dtype::F32, s.clone(), b)?)))
        .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()
        .map_err(|e| DetectError::Setup(format!("cannot serialise tensors: {e}")))?;
    safetensors::serialize(views, None)
        .map_err(|e| DetectError::Setup(format!("cannot serialise tensors: {e}")))
}

/// Takes from `named` the tensor of every spec, in the specs' order: one that is missing or
/// of another shape is an error naming it.
pub fn take_tensors<'a>(
    named: &mut BTreeMap<String, Tensor>,
    specs: impl IntoIterator<Item = (&'a str, &'a [usize])>,
) -> Result<Vec<Tensor>, String> {
    specs
        .into_iter()
        .map(|(name, shape)| match named.remove(name) {
            Some(t) if t.shape == shape => Ok(t),
            Some(t) => Err(format!(
                "tensor '{name}' has shape {:?}, not {shape:?}",
                t.shape
            )),
            None => Err(format!("no tensor '{name}'")),
        })
        .collect()
}

fn specs(specs: &[TensorSpec]) -> impl Iterator<Item = (&str, &[usize])> {
    specs.iter().map(|s| (s.name.as_str(), s.shape.as_slice()))
}

impl Params {
    /// The weights of a burn network.
    pub fn from_net(net: &Net) -> Result<Self, DetectError> {
        Self::from_safetensors(&store::weights_bytes(net)?, net.graph())
            .map_err(|e| DetectError::Setup(format!("cannot read the network's weights: {e}")))
    }

    /// A burn network of `config` holding these weights.
    pub fn to_net(&self, config: &ModelConfig, device: &Device) -> Result<Net, DetectError> {
        store::net_from_bytes(self.to_safetensors()?, config, device)
            .map_err(|e| DetectError::Setup(format!("cannot build the network: {e}")))
    }

    /// The first tensor (by name) holding a NaN or an infinity, if any.
    pub fn first_non_finite(&self) -> Option<&str> {
        self.weights
            .iter()
            .chain(&self.stats)
            .filter(|t| t.data.iter().any(|v| !v.is_finite()))
            .map(|t| t.name.as_str())
            .min()
    }

    /// The tensors of `graph` from a safetensors file: each must be there with its shape,
    /// and nothing else.
    pub fn from_safetensors(bytes: &[u8], graph: &Graph) -> Result<Self, String> {
        let mut named = read_tensors(bytes)?;
        let weights = take_tensors(&mut named, specs(graph.weights()))?;
        let stats = take_tensors(&mut named, specs(graph.stats()))?;
        if let Some(extra) = named.keys().next() {
            return Err(format!("unexpected tensor '{extra}'"));
        }
        Ok(Self { weights, stats })
    }

    /// Writes every tensor as a safetensors file.
    pub fn to_safetensors(&self) -> Result<Vec<u8>, DetectError> {
        write_tensors(self.weights.iter().chain(&self.stats))
    }

    fn weight(&self, id: WeightId) -> &[f32] {
        &self.weights[id.index()].data
    }

    fn stat_mut(&mut self, id: StatId) -> &mut [f32] {
        &mut self.stats[id.index()].data
    }
}

/// The gradient of every trainable tensor, by [`WeightId`].
#[derive(Debug, Clone, PartialEq)]
pub struct Grads(pub Vec<Vec<f32>>);

/// The network's raw outputs, as [`crate::model::NetOutput`] but on the engine's buffers.
pub struct Outputs {
    pub heat: Maps,
    pub boxes: Maps,
    pub mask: Maps,
}

/// What the backward pass keeps of one value.
enum Kept {
    /// The maps, which a layer's backward pass reads (as its input).
    Maps(Maps),
    /// A conv + batch norm + ReLU block's output, inside what its own backward pass needs.
    Block(BnTape),
    /// Only the shape `[b, c, h, w]`: a resize's backward pass needs its input's size.
    Shape([usize; 4]),
}

impl Kept {
    fn maps(&self) -> &Maps {
        match self {
            Kept::Maps(m) => m,
            Kept::Block(bn) => &bn.out,
            Kept::Shape(_) => unreachable!("a value is kept while an op still reads it"),
        }
    }

    fn shape(&self) -> [usize; 4] {
        match self {
            Kept::Maps(m) => m.shape(),
            Kept::Block(bn) => bn.out.shape(),
            Kept::Shape(s) => *s,
        }
    }
}

/// Everything the backward pass reads: what is kept of each value of the graph.
pub struct Tape {
    values: Vec<Kept>,
}

/// The network of a [`ModelConfig`] on the engine.
pub struct Engine {
    graph: Graph,
    /// Values a layer's backward pass reads (layer inputs): kept whole on the tape.
    read_backward: Vec<bool>,
    /// Values whose gradient is needed: those computed from a layer's output (not the
    /// image, nor what only its size is taken of).
    needs_grad: Vec<bool>,
    /// The last op reading each value in the forward pass, after which it can go.
    last_read: Vec<usize>,
}

/// The kernel shape of a layer's convolution.
fn conv_shape(kind: LayerKind) -> ConvShape {
    match kind {
        LayerKind::ConvBn {
            cin,
            cout,
            stride,
            dilation,
        } => ConvShape {
            cin,
            cout,
            k: 3,
            stride,
            dilation,
        },
        LayerKind::Conv1x1 { cin, cout, .. } => ConvShape {
            cin,
            cout,
            k: 1,
            stride: 1,
            dilation: 1,
        },
    }
}

/// Adds a gradient to a value's: gradients reaching a value are summed in the order they
/// arrive, the reverse of the evaluation order (which fixes the trained weights to the bit).
fn accumulate(slot: &mut Option<Rc<Maps>>, g: Rc<Maps>) {
    *slot = Some(match slot.take() {
        None => g,
        // In place when nothing else holds the earlier sum: `prev + g` either way.
        Some(mut prev) => match Rc::get_mut(&mut prev) {
            Some(p) => {
                p.add_assign(&g);
                prev
            }
            None => Rc::new(prev.add(&g)),
        },
    });
}

/// The maps of a gradient, moved out when this is its only holder.
fn owned(g: Rc<Maps>) -> Maps {
    Rc::try_unwrap(g).unwrap_or_else(|shared| (*shared).clone())
}

impl Engine {
    pub fn new(config: &ModelConfig) -> Self {
        kernels::retain_freed_memory();
        let graph = Graph::of(config);
        let n = graph.ops().len();
        let mut read_backward = vec![false; n];
        let mut needs_grad = vec![false; n];
        let mut last_read = vec![0; n];
        for (i, op) in graph.ops().iter().enumerate() {
            for v in Graph::inputs(op) {
                last_read[v.index()] = i;
            }
            needs_grad[i] = match *op {
                Op::Input => false,
                Op::Apply { x, .. } => {
                    read_backward[x.index()] = true;
                    true
                }
                Op::UpsampleNearest { x, .. }
                | Op::UpsampleBilinear { x, .. }
                | Op::PixelShuffle { x, .. } => needs_grad[x.index()],
                Op::Add(a, b) => needs_grad[a.index()] || needs_grad[b.index()],
            };
        }
        Self {
            graph,
            read_backward,
            needs_grad,
            last_read,
        }
    }

    /// The graph the engine runs.
    pub fn graph(&self) -> &Graph {
        &self.graph
    }

    /// The forward pass in training mode (batch statistics), and the tape for [`Self::backward`].
    pub fn forward(&self, p: &Params, input: Maps) -> (Outputs, Tape) {
        let ops = self.graph.ops();
        let outputs = self.graph.outputs();
        let mut input = Some(input);
        let mut values: Vec<Kept> = Vec::with_capacity(ops.len());
        for (i, op) in ops.iter().enumerate() {
            let maps = |v: Value| values[v.index()].maps();
            let out = match *op {
                Op::Input => match input.take() {
                    Some(x) => Kept::Maps(x),
                    None => unreachable!("a graph has one input"),
                },
                Op::Apply { layer, x } => {
                    let layer = &self.graph.layers()[layer.index()];
                    let shape = conv_shape(layer.kind);
                    match layer.params {
                        LayerParams::ConvBn {
                            weight,
                            gamma,
                            beta,
                            ..
                        } => {
                            let z = kernels::conv_forward(maps(x), p.weight(weight), None, &shape);
                            Kept::Block(kernels::bn_relu_forward(
                                &z,
                                p.weight(gamma),
                                p.weight(beta),
                            ))
                        }
                        LayerParams::Conv1x1 { weight, bias } => Kept::Maps(kernels::conv_forward(
                            maps(x),
                            p.weight(weight),
                            Some(p.weight(bias)),
                            &shape,
                        )),
                    }
                }
                Op::UpsampleNearest { x, like } => {
                    let [_, _, h, w] = values[like.index()].shape();
                    Kept::Maps(kernels::upsample_nearest(maps(x), h, w))
                }
                Op::UpsampleBilinear { x, like } => {
                    let [_, _, h, w] = values[like.index()].shape();
                    Kept::Maps(kernels::upsample_bilinear(maps(x), h, w))
                }
                Op::Add(a, b) => Kept::Maps(maps(a).add(maps(b))),
                Op::PixelShuffle { x, r } => Kept::Maps(kernels::pixel_shuffle(maps(x), r)),
            };
            values.push(out);
            // Maps nothing reads any more go now rather than at the end of the step.
            for v in Graph::inputs(op) {
                let j = v.index();
                if self.last_read[j] == i
                    && !self.read_backward[j]
                    && !outputs.contains(&v)
                    && let Kept::Maps(m) = &values[j]
                {
                    values[j] = Kept::Shape(m.shape());
                }
            }
        }
        let mut output = |v: Value| -> Maps {
            let kept = &mut values[v.index()];
            match kept {
                Kept::Maps(m) if !self.read_backward[v.index()] => {
                    let shape = m.shape();
                    match std::mem::replace(kept, Kept::Shape(shape)) {
                        Kept::Maps(m) => m,
                        _ => unreachable!("matched as maps above"),
                    }
                }
                other => other.maps().clone(),
            }
        };
        let [heat, boxes, mask] = outputs;
        let out = Outputs {
            heat: output(heat),
            boxes: output(boxes),
            mask: output(mask),
        };
        (out, Tape { values })
    }

    /// Moves batch norm's running statistics towards the batch's, as burn's training-mode
    /// forward pass does.
    pub fn update_running_stats(&self, p: &mut Params, tape: &Tape) {
        for (op, kept) in self.graph.ops().iter().zip(&tape.values) {
            let (Op::Apply { layer, .. }, Kept::Block(bn)) = (op, kept) else {
                continue;
            };
            let LayerParams::ConvBn {
                running_mean,
                running_var,
                ..
            } = self.graph.layers()[layer.index()].params
            else {
                continue;
            };
            for (id, batch) in [(running_mean, &bn.mean), (running_var, &bn.var)] {
                for (r, v) in p.stat_mut(id).iter_mut().zip(batch) {
                    *r = *r * (1.0 - BN_MOMENTUM) + v * BN_MOMENTUM;
                }
            }
        }
    }

    /// Gradients of every trainable tensor given the gradients of the three outputs: the
    /// ops run backwards, each handing its inputs their share.
    pub fn backward(&self, p: &Params, tape: &Tape, d: Outputs) -> Grads {
        let ops = self.graph.ops();
        let mut grads: Vec<Option<Rc<Maps>>> = vec![None; ops.len()];
        let [heat, boxes, mask] = self.graph.outputs();
        for (v, g) in [(heat, d.heat), (boxes, d.boxes), (mask, d.mask)] {
            accumulate(&mut grads[v.index()], Rc::new(g));
        }
        let mut weight_grads: Vec<Vec<f32>> = vec![Vec::new(); self.graph.weights().len()];
        for (i, op) in ops.iter().enumerate().rev() {
            let Some(g) = grads[i].take() else { continue };
            let pass = |grads: &mut Vec<Option<Rc<Maps>>>, v: Value, dv: Rc<Maps>| {
                if self.needs_grad[v.index()] {
                    accumulate(&mut grads[v.index()], dv);
                }
            };
            match *op {
                Op::Input => {}
                Op::Apply { layer, x } => {
                    let layer = &self.graph.layers()[layer.index()];
                    let shape = conv_shape(layer.kind);
                    let input = tape.values[x.index()].maps();
                    let need_input = self.needs_grad[x.index()];
                    let dx = match (layer.params, &tape.values[i]) {
                        (
                            LayerParams::ConvBn {
                                weight,
                                gamma,
                                beta,
                                ..
                            },
                            Kept::Block(bn),
                        ) => {
                            let (dz, dgamma, dbeta) =
                                kernels::bn_relu_backward(bn, p.weight(gamma), owned(g));
                            let c = kernels::conv_backward(
                                input,
                                p.weight(weight),
                                &dz,
                                &shape,
                                need_input,
                                false,
                            );
                            weight_grads[weight.index()] = c.weight;
                            weight_grads[gamma.index()] = dgamma;
                            weight_grads[beta.index()] = dbeta;
                            c.input
                        }
                        (LayerParams::Conv1x1 { weight, bias }, _) => {
                            let c = kernels::conv_backward(
                                input,
                                p.weight(weight),
                                &g,
                                &shape,
                                need_input,
                                true,
                            );
                            weight_grads[weight.index()] = c.weight;
                            weight_grads[bias.index()] = c.bias;
                            c.input
                        }
                        (LayerParams::ConvBn { .. }, _) => {
                            unreachable!("a conv + batch norm block keeps its batch norm's tape")
                        }
                    };
                    if let Some(dx) = dx {
                        pass(&mut grads, x, Rc::new(dx));
                    }
                }
                Op::UpsampleNearest { x, .. } => {
                    let [_, _, h, w] = tape.values[x.index()].shape();
                    let dx = kernels::upsample_nearest_backward(&g, h, w);
                    pass(&mut grads, x, Rc::new(dx));
                }
                Op::UpsampleBilinear { x, .. } => {
                    let [_, _, h, w] = tape.values[x.index()].shape();
                    let dx = kernels::upsample_bilinear_backward(&g, h, w);
                    pass(&mut grads, x, Rc::new(dx));
                }
                Op::Add(a, b) => {
                    pass(&mut grads, a, Rc::clone(&g));
                    pass(&mut grads, b, g);
                }
                Op::PixelShuffle { x, r } => {
                    pass(&mut grads, x, Rc::new(kernels::pixel_unshuffle(&g, r)));
                }
            }
        }
        // A weight no output depends on (none in a well-formed graph) has a zero gradient.
        for (g, spec) in weight_grads.iter_mut().zip(self.graph.weights()) {
            if g.is_empty() {
                *g = vec![0.0; spec.shape.iter().product()];
            }
        }
        Grads(weight_grads)
    }
}

/// AdamW with burn's update rule: moments with bias correction, then
/// `w ← w·(1 − lr·λ) − lr·m̂ / (√v̂ + ε)`, on every trainable tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct AdamW {
    pub beta_1: f32,
    pub beta_2: f32,
    pub epsilon: f32,
    pub weight_decay: f32,
    /// First and second moments, named and ordered as the trainable weights.
    pub moment_1: Vec<Tensor>,
    pub moment_2: Vec<Tensor>,
    /// Updates done (the bias correction's exponent).
    pub time: u64,
}

impl AdamW {
    /// A fresh optimizer for the trainable tensors of `params`.
    pub fn new(params: &Params, weight_decay: f32, epsilon: f32) -> Self {
        let zeros = || {
            params
                .weights
                .iter()
                .map(|t| {
                    Tensor::zeros(&TensorSpec {
                        name: t.name.clone(),
                        shape: t.shape.clone(),
                    })
                })
                .collect()
        };
        Self {
            beta_1: 0.9,
            beta_2: 0.999,
            epsilon,
            weight_decay,
            moment_1: zeros(),
            moment_2: zeros(),
            time: 0,
        }
    }

    pub fn step(&mut self, lr: f64, params: &mut Params, grads: &Grads) {
        self.time += 1;
        let t = self.time as i32;
        let c1 = 1.0 - self.beta_1.powi(t);
        let c2 = 1.0 - self.beta_2.powi(t);
        let decay = (1.0 - lr * f64::from(self.weight_decay)) as f32;
        let lr = lr as f32;
        let tensors = params
            .weights
            .iter_mut()
            .zip(&grads.0)
            .zip(self.moment_1.iter_mut().zip(&mut self.moment_2));
        for ((w, g), (m, v)) in tensors {
            for (m, g) in m.data.iter_mut().zip(g) {
                *m = *m * self.beta_1 + g * (1.0 - self.beta_1);
            }
            for (v, g) in v.data.iter_mut().zip(g) {
                *v = *v * self.beta_2 + g * g * (1.0 - self.beta_2);
            }
            for ((w, m), v) in w.data.iter_mut().zip(&m.data).zip(&v.data) {
                let delta = (m / c1) / ((v / c2).sqrt() + self.epsilon);
                *w = *w * decay - lr * delta;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::{Module, ModuleVisitor, Param};
    use burn::tensor::{Gradients, Tensor as BurnTensor, TensorData};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Every float parameter's gradient in a burn backward pass, by parameter name.
    struct GradsByName<'a> {
        grads: &'a Gradients,
        path: Vec<String>,
        found: BTreeMap<String, Vec<f32>>,
    }

    impl ModuleVisitor for GradsByName<'_> {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name.to_owned());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<BurnTensor<D>>) {
            if let Some(g) = param.val().grad(self.grads) {
                let v: Vec<f32> = g.into_data().try_to_vec::<f32>().unwrap();
                self.found.insert(self.path.join("."), v);
            }
        }
    }

    fn random(n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
        (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
    }

    fn close(a: &[f32], b: &[f32], what: &str) {
        assert_eq!(a.len(), b.len(), "{what}: lengths");
        let scale = b.iter().fold(1e-3f32, |m, v| m.max(v.abs()));
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= 2e-3 * scale,
                "{what}[{i}]: engine {x}, burn {y} (scale {scale})"
            );
        }
    }

    /// The engine computes what burn's autodiff computes for the same network: outputs in
    /// training mode, every weight's gradient of a random linear function of the outputs, and
    /// the updated running statistics; on every architecture and head stride.
    #[test]
    fn outputs_and_gradients_equal_burn_autodiff() {
        for config in crate::graph::every_architecture() {
            let device = crate::device().autodiff();
            let net = Net::new(&config, 3, &device);
            let mut params = Params::from_net(&net.valid()).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            let (b, c, h, w) = (2, config.in_channels(), 24, 32);
            let x = random(b * c * h * w, &mut rng);
            let burn_x =
                BurnTensor::<4>::from_data(TensorData::new(x.clone(), [b, c, h, w]), &device);
            let out = net.forward(burn_x);
            let engine = Engine::new(&config);
            let (mine, tape) = engine.forward(&params, Maps::new(x, b, c, h, w));
            let get = |t: &BurnTensor<4>| -> Vec<f32> {
                t.clone().into_data().try_to_vec::<f32>().unwrap()
            };
            close(&mine.heat.data, &get(&out.heat), "heat");
            close(&mine.boxes.data, &get(&out.boxes), "boxes");
            close(&mine.mask.data, &get(&out.mask), "mask");
            let r = Outputs {
                heat: Maps {
                    data: random(mine.heat.data.len(), &mut rng),
                    ..mine.heat.clone()
                },
                boxes: Maps {
                    data: random(mine.boxes.data.len(), &mut rng),
                    ..mine.boxes.clone()
                },
                mask: Maps {
                    data: random(mine.mask.data.len(), &mut rng),
                    ..mine.mask.clone()
                },
            };
            let dims = |m: &Maps| [m.b, m.c, m.h, m.w];
            let lin = |o: BurnTensor<4>, m: &Maps| {
                (o * BurnTensor::<4>::from_data(TensorData::new(m.data.clone(), dims(m)), &device))
                    .sum()
            };
            let objective =
                lin(out.heat, &r.heat) + lin(out.boxes, &r.boxes) + lin(out.mask, &r.mask);
            let grads = objective.backward();
            let mut visitor = GradsByName {
                grads: &grads,
                path: Vec::new(),
                found: BTreeMap::new(),
            };
            net.visit(&mut visitor);
            let reference = visitor.found;
            let ours = engine.backward(&params, &tape, r);
            let names: Vec<&String> = params.weights.iter().map(|t| &t.name).collect();
            let mut sorted = names.clone();
            sorted.sort();
            assert_eq!(
                reference.keys().collect::<Vec<_>>(),
                sorted,
                "burn's gradient names, {}",
                config.architecture
            );
            assert_eq!(ours.0.len(), names.len());
            for (name, g) in names.iter().zip(&ours.0) {
                close(g, &reference[*name], name);
            }
            // Burn updated its running statistics in the forward pass; the engine does on request.
            engine.update_running_stats(&mut params, &tape);
            let after = Params::from_net(&net.valid()).unwrap();
            for (ours, theirs) in params.stats.iter().zip(&after.stats) {
                close(&ours.data, &theirs.data, &ours.name);
            }
        }
    }

    /// Weights leave the engine and come back through the burn network and its file
    /// unchanged, on every architecture; a cut file is refused, and so is one missing a tensor.
    #[test]
    fn weights_round_trip_through_the_burn_network() {
        for config in crate::graph::every_architecture() {
            let device = crate::device();
            let params = Params::from_net(&Net::new(&config, 5, &device)).unwrap();
            let again = Params::from_net(&params.to_net(&config, &device).unwrap()).unwrap();
            assert_eq!(params, again);
            let graph = Graph::of(&config);
            let bytes = params.to_safetensors().unwrap();
            assert_eq!(Params::from_safetensors(&bytes, &graph).unwrap(), params);
            assert!(Params::from_safetensors(&bytes[..bytes.len() / 2], &graph).is_err());
            let mut short = params.clone();
            short.stats.pop();
            let err =
                Params::from_safetensors(&short.to_safetensors().unwrap(), &graph).unwrap_err();
            assert!(err.contains("no tensor"), "{err}");
        }
    }

    /// One AdamW step by hand: the first step moves every weight by −lr·sign(g) (bias
    /// correction makes m̂ = g, v̂ = g²) after the decay; running statistics are not optimised.
    #[test]
    fn adamw_first_step_is_signed_gradient_descent_after_decay() {
        let tensor = |name: &str, data: &[f32]| Tensor {
            name: name.into(),
            shape: vec![data.len()],
            data: data.to_vec(),
        };
        let mut params = Params {
            weights: vec![tensor("w", &[1.0, -2.0, 0.5])],
            stats: vec![tensor("bn.running_mean", &[7.0])],
        };
        let grads = Grads(vec![vec![0.3, -4.0, 0.0]]);
        let mut adam = AdamW::new(&params, 0.1, 1e-8);
        assert_eq!(adam.moment_1.len(), 1);
        adam.step(0.01, &mut params, &grads);
        let w = &params.weights[0].data;
        let decay = 1.0 - 0.01 * 0.1;
        assert!((w[0] - (1.0 * decay - 0.01)).abs() < 1e-6, "{}", w[0]);
        assert!((w[1] - (-2.0 * decay + 0.01)).abs() < 1e-6, "{}", w[1]);
        assert!((w[2] - 0.5 * decay).abs() < 1e-6, "{}", w[2]);
        assert_eq!(params.stats[0].data, vec![7.0]);
    }
}
