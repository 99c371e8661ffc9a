//! The training engine: the network's forward and backward passes written out by hand over
//! [`kernels`](crate::kernels), and AdamW, on named weight buffers that convert to and from
//! the burn [`Net`] used for inference and stored on disk.
//!
//! Why a second implementation of the same network: training is where the time goes (a
//! detector over the three tasks' objects has ten minutes on two cores), and the flex
//! backend's autodiff spent 280–350 ms on a step the engine does in a fraction of that
//! (`dreamitate bench detect` gives both). The burn network stays the single definition of
//! what a model *is*: weights enter and leave the engine through its safetensors file, under
//! its parameter names, and a test checks that the engine's outputs and gradients equal burn
//! autodiff's on the same weights.

use crate::error::DetectError;
use crate::kernels::{self, BnTape, ConvShape, Maps};
use crate::model::{BOX_CHANNELS, FINE_HEAD_STRIDE, ModelConfig, Net};
use crate::store;
use burn::tensor::Device;
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use std::collections::BTreeMap;

/// Batch norm's running-statistics momentum, as burn's `BatchNorm` default.
const BN_MOMENTUM: f32 = 0.1;

/// One named weight tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// Every tensor of a network or of an optimizer moment, by burn parameter name
/// (`enc1.conv.weight`, `enc1.bn.running_mean`, …).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Params {
    pub tensors: BTreeMap<String, Tensor>,
}

/// Whether a named tensor is learnt (batch norm's running statistics are not).
pub fn is_trainable(name: &str) -> bool {
    !(name.ends_with("running_mean") || name.ends_with("running_var"))
}

impl Params {
    /// The weights of a burn network.
    pub fn from_net(net: &Net) -> Result<Self, DetectError> {
        Self::from_safetensors(&store::weights_bytes(net)?)
            .map_err(|e| DetectError::Setup(format!("cannot read the network's weights: {e}")))
    }

    /// A burn network of `config` holding these weights.
    pub fn to_net(&self, config: &ModelConfig, device: &Device) -> Result<Net, DetectError> {
        store::net_from_bytes(self.to_safetensors()?, config, device)
            .map_err(|e| DetectError::Setup(format!("cannot build the network: {e}")))
    }

    /// The first tensor holding a NaN or an infinity, if any.
    pub fn first_non_finite(&self) -> Option<&str> {
        self.tensors
            .iter()
            .find(|(_, t)| t.data.iter().any(|v| !v.is_finite()))
            .map(|(name, _)| name.as_str())
    }

    /// Reads every F32 tensor of a safetensors file.
    pub fn from_safetensors(bytes: &[u8]) -> Result<Self, String> {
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
            tensors.insert(name, Tensor { shape, data });
        }
        Ok(Self { tensors })
    }

    /// Writes every tensor as a safetensors file.
    pub fn to_safetensors(&self) -> Result<Vec<u8>, DetectError> {
        let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = self
            .tensors
            .iter()
            .map(|(n, t)| {
                let b = t.data.iter().flat_map(|v| v.to_le_bytes()).collect();
                (n.clone(), t.shape.clone(), b)
            })
            .collect();
        let views = bytes
            .iter()
            .map(|(n, s, b)| Ok((n.as_str(), TensorView::new(Dtype::F32, s.clone(), b)?)))
            .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()
            .map_err(|e| DetectError::Setup(format!("cannot serialise tensors: {e}")))?;
        safetensors::serialize(views, None)
            .map_err(|e| DetectError::Setup(format!("cannot serialise tensors: {e}")))
    }

    /// The trainable tensors' names and shapes, every value zero (an optimizer's moments).
    pub fn trainable_zeros(&self) -> Self {
        let tensors = self
            .tensors
            .iter()
            .filter(|(n, _)| is_trainable(n))
            .map(|(n, t)| {
                let zero = Tensor {
                    shape: t.shape.clone(),
                    data: vec![0.0; t.data.len()],
                };
                (n.clone(), zero)
            })
            .collect();
        Self { tensors }
    }

    /// Whether `other` has exactly these names and shapes.
    pub fn same_layout(&self, other: &Params) -> bool {
        self.tensors.len() == other.tensors.len()
            && self
                .tensors
                .iter()
                .zip(&other.tensors)
                .all(|((a, x), (b, y))| a == b && x.shape == y.shape)
    }

    fn get(&self, name: &str) -> &[f32] {
        match self.tensors.get(name) {
            Some(t) => &t.data,
            None => panic!("the network has no tensor '{name}'"),
        }
    }

    fn get_mut(&mut self, name: &str) -> &mut Vec<f32> {
        match self.tensors.get_mut(name) {
            Some(t) => &mut t.data,
            None => panic!("the network has no tensor '{name}'"),
        }
    }
}

/// The network's raw outputs, as [`crate::model::NetOutput`] but on the engine's buffers.
pub struct Outputs {
    pub heat: Maps,
    pub boxes: Maps,
    pub mask: Maps,
}

/// What a convolution + batch norm + ReLU block's backward pass needs besides its input
/// (the previous block's output, kept in that block's tape).
struct BlockTape {
    name: &'static str,
    shape: ConvShape,
    bn: BnTape,
}

/// Everything the backward pass reads.
pub struct Tape {
    input: Maps,
    enc1: BlockTape,
    enc2: BlockTape,
    enc2b: BlockTape,
    enc3: BlockTape,
    enc3b: BlockTape,
    dec2_in: Maps,
    dec2: BlockTape,
    fused: Maps,
    head_fuse: Option<BlockTape>,
    mask_fuse: BlockTape,
}

/// The network of a [`ModelConfig`] on the engine.
pub struct Engine {
    config: ModelConfig,
}

fn conv3(cin: usize, cout: usize, stride: usize, dilation: usize) -> ConvShape {
    ConvShape {
        cin,
        cout,
        k: 3,
        stride,
        dilation,
    }
}

fn conv1(cin: usize, cout: usize) -> ConvShape {
    ConvShape {
        cin,
        cout,
        k: 1,
        stride: 1,
        dilation: 1,
    }
}

fn key(layer: &str, field: &str) -> String {
    format!("{layer}.{field}")
}

impl Engine {
    pub fn new(config: &ModelConfig) -> Self {
        Self {
            config: config.clone(),
        }
    }

    fn block(&self, p: &Params, name: &'static str, x: &Maps, shape: ConvShape) -> BlockTape {
        let z = kernels::conv_forward(x, p.get(&key(name, "conv.weight")), None, &shape);
        let bn = kernels::bn_relu_forward(
            &z,
            p.get(&key(name, "bn.gamma")),
            p.get(&key(name, "bn.beta")),
        );
        BlockTape { name, shape, bn }
    }

    fn pointwise(&self, p: &Params, name: &str, x: &Maps, cout: usize) -> Maps {
        kernels::conv_forward(
            x,
            p.get(&key(name, "weight")),
            Some(p.get(&key(name, "bias"))),
            &conv1(x.c, cout),
        )
    }

    /// The forward pass in training mode (batch statistics), and the tape for [`Self::backward`].
    pub fn forward(&self, p: &Params, input: Maps) -> (Outputs, Tape) {
        let [c1, c2, c3] = self.config.widths;
        let k = self.config.labels.len();
        let up = self.config.mask_upscale();
        let enc1 = self.block(p, "enc1", &input, conv3(input.c, c1, 2, 1));
        let enc2 = self.block(p, "enc2", &enc1.bn.out, conv3(c1, c2, 2, 1));
        let enc2b = self.block(p, "enc2b", &enc2.bn.out, conv3(c2, c2, 1, 1));
        let enc3 = self.block(p, "enc3", &enc2b.bn.out, conv3(c2, c3, 2, 1));
        let enc3b = self.block(p, "enc3b", &enc3.bn.out, conv3(c3, c3, 1, 2));
        let e2 = &enc2b.bn.out;
        let lateral = self.pointwise(p, "lateral3", &enc3b.bn.out, c2);
        let dec2_in = kernels::upsample_nearest(&lateral, e2.h, e2.w).add(e2);
        let dec2 = self.block(p, "dec2", &dec2_in, conv3(c2, c2, 1, 1));
        let e1 = &enc1.bn.out;
        let reduced = self.pointwise(p, "mask_reduce", &dec2.bn.out, c1);
        let fused = kernels::upsample_bilinear(&reduced, e1.h, e1.w).add(e1);
        let head_fuse = (self.config.head_stride == FINE_HEAD_STRIDE)
            .then(|| self.block(p, "head_fuse", &fused, conv3(c1, c1, 1, 1)));
        let mask_fuse = self.block(p, "mask_fuse", &fused, conv3(c1, c1, 1, 1));
        let head_features = head_fuse.as_ref().map_or(&dec2.bn.out, |t| &t.bn.out);
        let heat = self.pointwise(p, "heat", head_features, k);
        let boxes = self.pointwise(p, "boxes", head_features, BOX_CHANNELS * k);
        let mask = kernels::pixel_shuffle(
            &self.pointwise(p, "mask", &mask_fuse.bn.out, k * up * up),
            up,
        );
        let tape = Tape {
            input,
            enc1,
            enc2,
            enc2b,
            enc3,
            enc3b,
            dec2_in,
            dec2,
            fused,
            head_fuse,
            mask_fuse,
        };
        (Outputs { heat, boxes, mask }, tape)
    }

    /// Moves batch norm's running statistics towards the batch's, as burn's training-mode
    /// forward pass does.
    pub fn update_running_stats(&self, p: &mut Params, tape: &Tape) {
        let blocks = [
            Some(&tape.enc1),
            Some(&tape.enc2),
            Some(&tape.enc2b),
            Some(&tape.enc3),
            Some(&tape.enc3b),
            Some(&tape.dec2),
            tape.head_fuse.as_ref(),
            Some(&tape.mask_fuse),
        ];
        for b in blocks.into_iter().flatten() {
            for (field, batch) in [
                ("bn.running_mean", &b.bn.mean),
                ("bn.running_var", &b.bn.var),
            ] {
                let running = p.get_mut(&key(b.name, field));
                for (r, v) in running.iter_mut().zip(batch) {
                    *r = *r * (1.0 - BN_MOMENTUM) + v * BN_MOMENTUM;
                }
            }
        }
    }

    /// Adds a block's weight gradients to `grads`; with `need_input`, also returns the
    /// gradient of its input (the first block's input is the image, which needs none).
    fn block_grads(
        &self,
        p: &Params,
        b: &BlockTape,
        input: &Maps,
        dout: &Maps,
        need_input: bool,
        grads: &mut Params,
    ) -> Option<Maps> {
        let gamma = p.get(&key(b.name, "bn.gamma"));
        let (dz, dgamma, dbeta) = kernels::bn_relu_backward(&b.bn, gamma, dout);
        let weight = p.get(&key(b.name, "conv.weight"));
        let g = kernels::conv_backward(input, weight, &dz, &b.shape, need_input);
        set_grad(grads, p, key(b.name, "conv.weight"), g.weight);
        set_grad(grads, p, key(b.name, "bn.gamma"), dgamma);
        set_grad(grads, p, key(b.name, "bn.beta"), dbeta);
        g.input
    }

    /// [`Self::block_grads`] of an inner block: the gradient of its input.
    fn inner_block_grads(
        &self,
        p: &Params,
        b: &BlockTape,
        input: &Maps,
        dout: &Maps,
        grads: &mut Params,
    ) -> Maps {
        match self.block_grads(p, b, input, dout, true, grads) {
            Some(d) => d,
            None => unreachable!("conv_backward returns the input gradient it is asked for"),
        }
    }

    fn pointwise_grads(
        &self,
        p: &Params,
        name: &str,
        x: &Maps,
        dy: &Maps,
        grads: &mut Params,
    ) -> Maps {
        let g = kernels::conv_backward(x, p.get(&key(name, "weight")), dy, &conv1(x.c, dy.c), true);
        set_grad(grads, p, key(name, "weight"), g.weight);
        set_grad(grads, p, key(name, "bias"), g.bias);
        match g.input {
            Some(d) => d,
            None => unreachable!("conv_backward returns the input gradient it is asked for"),
        }
    }

    /// Gradients of every trainable tensor given the gradients of the three outputs.
    pub fn backward(&self, p: &Params, tape: &Tape, d: &Outputs) -> Params {
        // Each trainable tensor is used once in the network, so each gets exactly one gradient.
        let mut grads = Params::default();
        let g = &mut grads;
        let d_mask_raw = kernels::pixel_unshuffle(&d.mask, self.config.mask_upscale());
        let d_mask_fuse = self.pointwise_grads(p, "mask", &tape.mask_fuse.bn.out, &d_mask_raw, g);
        let dec2_out = &tape.dec2.bn.out;
        let head_features = tape.head_fuse.as_ref().map_or(dec2_out, |t| &t.bn.out);
        let d_head = self
            .pointwise_grads(p, "heat", head_features, &d.heat, g)
            .add(&self.pointwise_grads(p, "boxes", head_features, &d.boxes, g));
        let mut d_fused = self.inner_block_grads(p, &tape.mask_fuse, &tape.fused, &d_mask_fuse, g);
        // The heads read either their own block over the fused maps or the decoder's output.
        let d_head_on_dec2 = match &tape.head_fuse {
            Some(hf) => {
                d_fused = d_fused.add(&self.inner_block_grads(p, hf, &tape.fused, &d_head, g));
                None
            }
            None => Some(d_head),
        };
        let d_reduced = kernels::upsample_bilinear_backward(&d_fused, dec2_out.h, dec2_out.w);
        let mut d_dec2 = self.pointwise_grads(p, "mask_reduce", dec2_out, &d_reduced, g);
        if let Some(h) = d_head_on_dec2 {
            d_dec2 = d_dec2.add(&h);
        }
        let d_sum = self.inner_block_grads(p, &tape.dec2, &tape.dec2_in, &d_dec2, g);
        let e3 = &tape.enc3b.bn.out;
        let d_lateral = kernels::upsample_nearest_backward(&d_sum, e3.h, e3.w);
        let d_e3 = self.pointwise_grads(p, "lateral3", e3, &d_lateral, g);
        let d_t3 = self.inner_block_grads(p, &tape.enc3b, &tape.enc3.bn.out, &d_e3, g);
        let d_e2 = self
            .inner_block_grads(p, &tape.enc3, &tape.enc2b.bn.out, &d_t3, g)
            .add(&d_sum);
        let d_t2 = self.inner_block_grads(p, &tape.enc2b, &tape.enc2.bn.out, &d_e2, g);
        let d_e1 = self
            .inner_block_grads(p, &tape.enc2, &tape.enc1.bn.out, &d_t2, g)
            .add(&d_fused);
        self.block_grads(p, &tape.enc1, &tape.input, &d_e1, false, g);
        grads
    }
}

/// Records the gradient of weight `name`, shaped as the weight.
fn set_grad(grads: &mut Params, p: &Params, name: String, data: Vec<f32>) {
    let shape = match p.tensors.get(&name) {
        Some(t) => t.shape.clone(),
        None => panic!("the network has no tensor '{name}'"),
    };
    grads.tensors.insert(name, Tensor { shape, data });
}

/// AdamW with burn's update rule: moments with bias correction, then
/// `w ← w·(1 − lr·λ) − lr·m̂ / (√v̂ + ε)`, on every trainable tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct AdamW {
    pub beta_1: f32,
    pub beta_2: f32,
    pub epsilon: f32,
    pub weight_decay: f32,
    /// First and second moments, named as the weights.
    pub moment_1: Params,
    pub moment_2: Params,
    /// Updates done (the bias correction's exponent).
    pub time: u64,
}

impl AdamW {
    /// A fresh optimizer for the trainable tensors of `params`.
    pub fn new(params: &Params, weight_decay: f32, epsilon: f32) -> Self {
        Self {
            beta_1: 0.9,
            beta_2: 0.999,
            epsilon,
            weight_decay,
            moment_1: params.trainable_zeros(),
            moment_2: params.trainable_zeros(),
            time: 0,
        }
    }

    pub fn step(&mut self, lr: f64, params: &mut Params, grads: &Params) {
        self.time += 1;
        let t = self.time as i32;
        let c1 = 1.0 - self.beta_1.powi(t);
        let c2 = 1.0 - self.beta_2.powi(t);
        let decay = (1.0 - lr * f64::from(self.weight_decay)) as f32;
        let lr = lr as f32;
        for (name, g) in &grads.tensors {
            let m = self.moment_1.get_mut(name);
            for (m, g) in m.iter_mut().zip(&g.data) {
                *m = *m * self.beta_1 + g * (1.0 - self.beta_1);
            }
            let v = self.moment_2.get_mut(name);
            for (v, g) in v.iter_mut().zip(&g.data) {
                *v = *v * self.beta_2 + g * g * (1.0 - self.beta_2);
            }
            let (m, v) = (self.moment_1.get(name), self.moment_2.get(name));
            let w = params.get_mut(name);
            for ((w, m), v) in w.iter_mut().zip(m).zip(v) {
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
    /// the updated running statistics; for the original heads and for stride-2 heads with the
    /// full-resolution mask.
    #[test]
    fn outputs_and_gradients_equal_burn_autodiff() {
        for config in [
            ModelConfig::new(vec!["a".into(), "b".into()], 32, 24),
            ModelConfig::new(vec!["a".into()], 32, 24)
                .with_head_stride(2)
                .with_mask_stride(1),
        ] {
            let device = crate::device().autodiff();
            let net = Net::new(&config, 3, &device);
            let mut params = Params::from_net(&net.valid()).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            let (b, h, w) = (2, 24, 32);
            let x = random(b * 3 * h * w, &mut rng);
            let burn_x =
                BurnTensor::<4>::from_data(TensorData::new(x.clone(), [b, 3, h, w]), &device);
            let out = net.forward(burn_x);
            let engine = Engine::new(&config);
            let (mine, tape) = engine.forward(&params, Maps::new(x, b, 3, h, w));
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
            let ours = engine.backward(&params, &tape, &r);
            let trainable: Vec<&String> =
                params.tensors.keys().filter(|n| is_trainable(n)).collect();
            assert_eq!(ours.tensors.keys().collect::<Vec<_>>(), trainable);
            assert_eq!(
                reference.keys().collect::<Vec<_>>(),
                trainable,
                "burn's gradient names"
            );
            for (name, g) in &ours.tensors {
                close(&g.data, &reference[name], name);
            }
            // Burn updated its running statistics in the forward pass; the engine does on request.
            engine.update_running_stats(&mut params, &tape);
            let after = Params::from_net(&net.valid()).unwrap();
            for (name, t) in &after.tensors {
                close(&params.tensors[name].data, &t.data, name);
            }
        }
    }

    #[test]
    fn weights_round_trip_through_the_burn_network() {
        let config = ModelConfig::new(vec!["a".into()], 32, 24);
        let device = crate::device();
        let params = Params::from_net(&Net::new(&config, 5, &device)).unwrap();
        let again = Params::from_net(&params.to_net(&config, &device).unwrap()).unwrap();
        assert_eq!(params, again);
        let bytes = params.to_safetensors().unwrap();
        assert_eq!(Params::from_safetensors(&bytes).unwrap(), params);
        assert!(Params::from_safetensors(&bytes[..bytes.len() / 2]).is_err());
    }

    /// One AdamW step by hand: the first step moves every weight by −lr·sign(g) (bias
    /// correction makes m̂ = g, v̂ = g²) after the decay.
    #[test]
    fn adamw_first_step_is_signed_gradient_descent_after_decay() {
        let named = |entries: &[(&str, &[f32])]| Params {
            tensors: entries
                .iter()
                .map(|(n, d)| {
                    let t = Tensor {
                        shape: vec![d.len()],
                        data: d.to_vec(),
                    };
                    (n.to_string(), t)
                })
                .collect(),
        };
        let mut params = named(&[("w", &[1.0, -2.0, 0.5]), ("bn.running_mean", &[7.0])]);
        let grads = named(&[("w", &[0.3, -4.0, 0.0])]);
        let mut adam = AdamW::new(&params, 0.1, 1e-8);
        assert_eq!(
            adam.moment_1.tensors.len(),
            1,
            "running statistics are not optimised"
        );
        adam.step(0.01, &mut params, &grads);
        let w = &params.tensors["w"].data;
        let decay = 1.0 - 0.01 * 0.1;
        assert!((w[0] - (1.0 * decay - 0.01)).abs() < 1e-6, "{}", w[0]);
        assert!((w[1] - (-2.0 * decay + 0.01)).abs() < 1e-6, "{}", w[1]);
        assert!((w[2] - 0.5 * decay).abs() < 1e-6, "{}", w[2]);
        assert_eq!(params.tensors["bn.running_mean"].data, vec![7.0]);
    }
}
