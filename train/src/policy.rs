//! The paper's policy (DESIGN.md §6): a CNN over the 96×96 camera frame, fully connected
//! layers, and a diagonal Gaussian over `[forward, turn]`. Tensor names follow the PyTorch
//! `state_dict` (`conv1.weight`, `norm1.bias`, …, `fc3.bias`) so checkpoints load in PyTorch.
//!
//! ```text
//! image u8 → /255 → [conv → InstanceNorm → ReLU] × 4 → conv5 (3×3 → 1×1) → LayerNorm → ReLU
//!         → [fc → LayerNorm → ReLU] × 2 → fc3 → mean = out[0:2], log_std = clamp(out[2:4], -5, 2)
//! ```
//! The convolutions with their norms run as one op of our own kernels ([`crate::trunk`]); the
//! reference ([`Kernels::Candle`]) runs them on candle's `conv2d` with the norms written from
//! tensor ops (candle has no InstanceNorm). The LayerNorms are tensor ops in both:
//! `candle_nn::LayerNorm` has no backward on contiguous input (its gradients silently stop).

use candle_core::{D, Module, Result, Tensor};
use candle_nn::{Init, Linear, VarBuilder, VarMap};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use serde::{Deserialize, Serialize};

use crate::conv::ConvSpec;
use crate::kernels::Kernels;
use crate::trunk::Trunk;

/// The architecture; [`PolicyConfig::paper`] is the paper's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyConfig {
    /// Input height and width (square RGB images).
    pub image_size: usize,
    /// The convolutions; the last must reduce the image to 1×1 (it acts as a fully connected layer).
    pub convs: Vec<ConvSpec>,
    /// Widths of the hidden fully connected layers.
    pub hidden: Vec<usize>,
    /// Action dimensions (`[forward, turn]`).
    pub action_dim: usize,
    /// Clamp range of the log standard deviation.
    pub log_std_range: (f64, f64),
    /// Epsilon of every norm.
    pub eps: f64,
    /// Which kernels run the convolutional trunk: how the network is computed, not what it is,
    /// so not saved in `config.json` (a run trained on one set loads on any other).
    #[serde(skip)]
    pub kernels: Kernels,
}

impl PolicyConfig {
    /// The paper's network for 96×96 frames.
    pub fn paper() -> Self {
        let c = |out, kernel, stride, padding| ConvSpec {
            out,
            kernel,
            stride,
            padding,
        };
        PolicyConfig {
            image_size: 96,
            convs: vec![
                c(16, 8, 4, 2),
                c(32, 4, 2, 1),
                c(64, 4, 2, 1),
                c(128, 4, 2, 1),
                c(128, 3, 1, 0),
            ],
            hidden: vec![128, 128],
            action_dim: 2,
            log_std_range: (-5.0, 2.0),
            eps: 1e-5,
            kernels: Kernels::Auto,
        }
    }

    /// The same network on the same kernels as any other: for comparing architectures.
    pub(crate) fn without_kernels(&self) -> Self {
        PolicyConfig {
            kernels: Kernels::Auto,
            ..self.clone()
        }
    }

    /// The weights of its convolutions and fully connected layers, biases and norms left out:
    /// a lower bound of its parameters that a checkpoint must hold. `None` past `u64`.
    pub fn min_parameters(&self) -> Option<u64> {
        let (mut input, mut total) = (3u64, 0u64);
        let kernels = self.convs.iter().map(|c| (c.out as u64, c.kernel as u64));
        let outputs = (self.action_dim as u64).checked_mul(2)?;
        let linears = (self.hidden.iter().map(|h| *h as u64))
            .chain([outputs])
            .map(|h| (h, 1));
        for (out, k) in kernels.chain(linears) {
            let weights = out.checked_mul(input)?.checked_mul(k.checked_mul(k)?)?;
            total = total.checked_add(weights)?;
            input = out;
        }
        Some(total)
    }

    /// Whether `ds` holds frames of the size this network takes: an error naming both, where
    /// the network would fail on its first batch with a shape mismatch of its own.
    pub fn check_dataset(&self, ds: &qbc_schemas::Dataset) -> crate::Result<()> {
        let s = self.image_size;
        match ds.info.image_size() {
            Some((h, w)) if (h as usize, w as usize) == (s, s) => Ok(()),
            size => Err(crate::Error::Options(format!(
                "{} holds frames of {}, the policy takes {s}x{s}",
                ds.root.display(),
                size.map_or("no size".into(), |(h, w)| format!("{w}x{h}"))
            ))),
        }
    }

    /// Spatial size after each convolution; an error unless the last one is 1.
    pub fn feature_sizes(&self) -> std::result::Result<Vec<usize>, String> {
        let mut size = self.image_size;
        let mut out = Vec::new();
        for (i, c) in self.convs.iter().enumerate() {
            // A configuration read from a file may hold any number.
            let padded = c.padding.checked_mul(2).and_then(|p| p.checked_add(size));
            let Some(padded) = padded.filter(|p| c.kernel != 0 && c.stride != 0 && *p >= c.kernel)
            else {
                return Err(format!(
                    "conv{} (kernel {}, stride {}) does not fit a {size}x{size} input",
                    i + 1,
                    c.kernel,
                    c.stride
                ));
            };
            size = (padded - c.kernel) / c.stride + 1;
            out.push(size);
        }
        match out.last() {
            Some(1) => Ok(out),
            last => Err(format!(
                "the last convolution must give 1x1, it gives {last:?}"
            )),
        }
    }
}

/// The scale (`weight`, 1 at init) and shift (`bias`, 0) of a norm layer, and its epsilon.
struct NormParams {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

impl NormParams {
    fn new(dim: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get_with_hints(dim, "weight", Init::Const(1.0))?;
        let bias = vb.get_with_hints(dim, "bias", Init::Const(0.0))?;
        Ok(NormParams { weight, bias, eps })
    }

    /// `(x − mean) / √(var + eps)` over the last axis (biased variance, as PyTorch).
    fn standardise(&self, x: &Tensor) -> Result<Tensor> {
        let centred = x.broadcast_sub(&x.mean_keepdim(D::Minus1)?)?;
        let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
        centred.broadcast_div(&(var + self.eps)?.sqrt()?)
    }
}

/// InstanceNorm2d with affine parameters: each channel of each image standardised over its
/// pixels, then scaled and shifted per channel.
struct InstanceNorm(NormParams);

impl InstanceNorm {
    fn new(channels: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        NormParams::new(channels, eps, vb).map(InstanceNorm)
    }
}

impl Module for InstanceNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (n, c, h, w) = x.dims4()?;
        let normed = self.0.standardise(&x.reshape((n, c, h * w))?)?;
        normed
            .broadcast_mul(&self.0.weight.reshape((1, c, 1))?)?
            .broadcast_add(&self.0.bias.reshape((1, c, 1))?)?
            .reshape((n, c, h, w))
    }
}

/// LayerNorm over the last dimension (with a backward, unlike candle_nn's).
struct LayerNorm(NormParams);

impl LayerNorm {
    fn new(dim: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        NormParams::new(dim, eps, vb).map(LayerNorm)
    }
}

impl Module for LayerNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.0
            .standardise(x)?
            .broadcast_mul(&self.0.weight)?
            .broadcast_add(&self.0.bias)
    }
}

/// A convolution with bias, PyTorch's `Conv2d` parameters. The fast path runs all of them at
/// once ([`crate::trunk`]); candle's own `conv2d` is the reference.
struct Conv {
    weight: Tensor,
    bias: Tensor,
    spec: ConvSpec,
}

impl Conv {
    fn new(input: usize, spec: &ConvSpec, vb: VarBuilder) -> Result<Self> {
        let k = spec.kernel;
        let weight = vb.get_with_hints(
            (spec.out, input, k, k),
            "weight",
            candle_nn::init::DEFAULT_KAIMING_NORMAL,
        )?;
        let bound = 1.0 / ((input * k * k) as f64).sqrt();
        let bias = vb.get_with_hints(
            spec.out,
            "bias",
            Init::Uniform {
                lo: -bound,
                up: bound,
            },
        )?;
        Ok(Conv {
            weight,
            bias,
            spec: *spec,
        })
    }
}

impl Module for Conv {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.conv2d(&self.weight, self.spec.padding, self.spec.stride, 1, 1)?
            .broadcast_add(&self.bias.reshape((1, (), 1, 1))?)
    }
}

/// The output of the policy for a batch.
#[derive(Debug)]
pub struct Gaussian {
    /// `[batch, action_dim]` means.
    pub mean: Tensor,
    /// `[batch, action_dim]` clamped log standard deviations.
    pub log_std: Tensor,
}

impl Gaussian {
    /// `log π(a|s)` per sample, `[batch]`: `Σ_i −½((a_i−μ_i)/σ_i)² − log σ_i − ½ log 2π`.
    pub fn log_prob(&self, action: &Tensor) -> Result<Tensor> {
        let z = action.sub(&self.mean)?.div(&self.log_std.exp()?)?;
        let half_log_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
        ((z.sqr()? * -0.5)? - &self.log_std)?
            .affine(1.0, -half_log_2pi)?
            .sum(D::Minus1)
    }
}

/// The post-ReLU activations of a batch (see [`Policy::activations`]).
#[derive(Debug)]
pub struct Activations {
    /// Each convolution but the last, after its InstanceNorm and ReLU: `[batch, c, h, w]`.
    pub maps: Vec<Tensor>,
    /// The last convolution (1×1 output) after its LayerNorm and ReLU, `[batch, 128]`: the
    /// paper's 128 neurons.
    pub neurons: Tensor,
    /// Each hidden fully connected layer after its LayerNorm and ReLU, `[batch, width]`.
    pub hidden: Vec<Tensor>,
}

/// The policy network.
pub struct Policy {
    convs: Vec<Conv>,
    conv_norms: Vec<InstanceNorm>,
    flat_norm: LayerNorm,
    fcs: Vec<Linear>,
    fc_norms: Vec<LayerNorm>,
    config: PolicyConfig,
}

impl Policy {
    /// Builds the network; each layer's `VarBuilder` path is its PyTorch name. An error for a
    /// kernel set this CPU does not run.
    pub fn new(config: &PolicyConfig, vb: VarBuilder) -> Result<Self> {
        config.feature_sizes().map_err(candle_core::Error::msg)?;
        // Datasets, predictions, the viewer and the driver all carry `[forward, turn]`.
        if config.action_dim != 2 {
            return Err(candle_core::Error::msg(format!(
                "action_dim is {}; qbc's policies act on [forward, turn], 2",
                config.action_dim
            )));
        }
        config.kernels.conv_path()?;
        let mut convs = Vec::new();
        let mut conv_norms = Vec::new();
        let mut channels = 3;
        let last = config.convs.len();
        for (i, c) in config.convs.iter().enumerate() {
            convs.push(Conv::new(channels, c, vb.pp(format!("conv{}", i + 1)))?);
            if i + 1 < last {
                conv_norms.push(InstanceNorm::new(
                    c.out,
                    config.eps,
                    vb.pp(format!("norm{}", i + 1)),
                )?);
            }
            channels = c.out;
        }
        let flat_norm = LayerNorm::new(channels, config.eps, vb.pp(format!("norm{last}")))?;
        let mut fcs = Vec::new();
        let mut fc_norms = Vec::new();
        let mut width = channels;
        for (i, h) in config.hidden.iter().enumerate() {
            fcs.push(candle_nn::linear(width, *h, vb.pp(format!("fc{}", i + 1)))?);
            fc_norms.push(LayerNorm::new(
                *h,
                config.eps,
                vb.pp(format!("fcnorm{}", i + 1)),
            )?);
            width = *h;
        }
        let out = config.hidden.len() + 1;
        fcs.push(candle_nn::linear(
            width,
            2 * config.action_dim,
            vb.pp(format!("fc{out}")),
        )?);
        Ok(Policy {
            convs,
            conv_norms,
            flat_norm,
            fcs,
            fc_norms,
            config: config.clone(),
        })
    }

    /// The architecture.
    pub fn config(&self) -> &PolicyConfig {
        &self.config
    }

    /// The policy for a batch of images, `[batch, 3, h, w]`: the camera's bytes (`u8`, scaled
    /// by 1/255 inside, as the paper's input), or floats in [0, 1].
    pub fn forward(&self, images: &Tensor) -> Result<Gaussian> {
        let features = self.trunk(images, None)?;
        let layers = self.fully_connected(&features)?;
        let x = layers
            .last()
            .ok_or_else(|| candle_core::Error::msg("no fully connected layer"))?;
        let head = self
            .fcs
            .last()
            .ok_or_else(|| candle_core::Error::msg("no output layer"))?;
        let out = head.forward(x)?;
        let a = self.config.action_dim;
        let (lo, hi) = self.config.log_std_range;
        Ok(Gaussian {
            mean: out.narrow(1, 0, a)?,
            log_std: out.narrow(1, a, a)?.clamp(lo, hi)?,
        })
    }

    /// The post-ReLU activations of a batch, computed by the same kernels as
    /// [`Policy::forward`]: what VisualBackProp reads.
    pub fn activations(&self, images: &Tensor) -> Result<Activations> {
        let mut maps = Vec::new();
        let features = self.trunk(images, Some(&mut maps))?;
        let mut layers = self.fully_connected(&features)?.into_iter();
        let neurons = layers
            .next()
            .ok_or_else(|| candle_core::Error::msg("no fully connected layer"))?;
        Ok(Activations {
            maps,
            neurons,
            hidden: layers.collect(),
        })
    }

    /// The kernels of the convolutions, `[out, in, k, k]`, first layer first.
    pub fn conv_weights(&self) -> Vec<&Tensor> {
        self.convs.iter().map(|c| &c.weight).collect()
    }

    /// The weights of the fully connected layers, `[out, in]`, the output layer last.
    pub fn fc_weights(&self) -> Vec<&Tensor> {
        self.fcs.iter().map(|l| l.weight()).collect()
    }

    /// `relu(LayerNorm(features))`, then each hidden layer's `relu(LayerNorm(fc(·)))`: every
    /// fully connected activation below the output layer, in order.
    fn fully_connected(&self, features: &Tensor) -> Result<Vec<Tensor>> {
        let mut x = self.flat_norm.forward(features)?.relu()?;
        let mut layers = vec![x.clone()];
        for (fc, norm) in self.fcs.iter().zip(&self.fc_norms) {
            x = norm.forward(&fc.forward(&x)?)?.relu()?;
            layers.push(x.clone());
        }
        Ok(layers)
    }

    /// The convolutions with their norms, `[batch, features]`; with `maps`, also each normed
    /// layer's output. Our kernels run the trunk as one op; `Kernels::Candle` layer by layer.
    fn trunk(&self, images: &Tensor, maps: Option<&mut Vec<Tensor>>) -> Result<Tensor> {
        if self.config.kernels == Kernels::Candle {
            return self.trunk_reference(images, maps);
        }
        let convs = self
            .convs
            .iter()
            .map(|c| Ok((c.weight.flatten_all()?, c.bias.clone())))
            .collect::<Result<Vec<_>>>()?;
        let norms: Vec<_> = self
            .conv_norms
            .iter()
            .map(|n| (n.0.weight.clone(), n.0.bias.clone()))
            .collect();
        let params = Tensor::cat(&Trunk::order(&convs, &norms), 0)?;
        let path = self.config.kernels.conv_path()?;
        let op = Trunk::new(self.config.convs.clone(), self.config.eps, path);
        let kept = op.kept();
        let features = images.contiguous()?.apply_op2(&params, op)?;
        if let Some(maps) = maps {
            let n = images.dim(0)?;
            let sizes = self
                .config
                .feature_sizes()
                .map_err(candle_core::Error::msg)?;
            for ((values, c), s) in kept
                .norm_outputs()?
                .into_iter()
                .zip(&self.config.convs)
                .zip(sizes)
            {
                maps.push(Tensor::from_vec(values, (n, c.out, s, s), images.device())?);
            }
        }
        Ok(features)
    }

    /// [`Policy::trunk`] layer by layer on candle's kernels and tensor ops.
    fn trunk_reference(
        &self,
        images: &Tensor,
        mut maps: Option<&mut Vec<Tensor>>,
    ) -> Result<Tensor> {
        let mut x = match images.dtype() {
            candle_core::DType::U8 => (images.to_dtype(candle_core::DType::F32)? / 255.0)?,
            _ => images.clone(),
        };
        for (conv, norm) in self.convs.iter().zip(&self.conv_norms) {
            x = norm.forward(&conv.forward(&x)?)?.relu()?;
            if let Some(maps) = maps.as_mut() {
                maps.push(x.clone());
            }
        }
        let last = self
            .convs
            .last()
            .ok_or_else(|| candle_core::Error::msg("no convolution"))?;
        last.forward(&x)?.flatten_from(1)
    }
}

/// PyTorch's default initialisation from `seed`: conv and linear weights and biases uniform in
/// ±1/√fan_in, norm scales 1 and shifts 0. (candle's CPU initialisers cannot be seeded.)
pub(crate) fn init_weights(vm: &VarMap, seed: u64) -> crate::Result<()> {
    let data = vm
        .data()
        .lock()
        .map_err(|_| crate::Error::Options("variable map poisoned".into()))?;
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let mut rng = StdRng::seed_from_u64(seed ^ 0x5eed_1417);
    for name in names {
        let var = &data[name];
        let layer = name.rsplit_once('.').map_or(name.as_str(), |(l, _)| l);
        let is_norm = layer.contains("norm");
        let values: Vec<f32> = if is_norm {
            vec![if name.ends_with(".weight") { 1.0 } else { 0.0 }; var.elem_count()]
        } else {
            let weight = data
                .get(&format!("{layer}.weight"))
                .ok_or_else(|| crate::Error::Options(format!("{name} without weight")))?;
            let fan_in: usize = weight.dims().iter().skip(1).product();
            let bound = 1.0 / (fan_in.max(1) as f32).sqrt();
            (0..var.elem_count())
                .map(|_| rng.random_range(-bound..bound))
                .collect()
        };
        var.set(&Tensor::from_vec(values, var.shape(), var.device())?)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests;
