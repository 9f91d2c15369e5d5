//! The convolutional trunk of the policy as one candle op, the fast path of training and
//! inference:
//! `[conv → InstanceNorm → ReLU] × 4 → conv5`, forward and backward in the kernels of
//! [`crate::conv`] and [`crate::norm`], on the convolution path of the policy's [`crate::Kernels`].
//!
//! Why one op: candle's autograd adds every gradient into a freshly zeroed tensor and allocates
//! each layer's result anew, which for the trunk's large activations cost as much memory traffic
//! as the kernels themselves (BENCHMARKS.md). As one op, the activations its backward needs are
//! kept by the op, and the gradients pass from layer to layer as plain buffers. The parameters
//! come in as one flat tensor, their concatenation in `Trunk::order`, so candle still hands
//! each its own gradient. The activations live as long as the op's result (also at inference,
//! about what candle would keep for a backward); then their buffers go back to the pool of
//! `cpu.rs`.

use std::sync::{Arc, Mutex};

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};

use crate::conv::{self, ConvSpec, Geometry};
use crate::cpu::contiguous;
use crate::kernels::ConvPath;
use crate::norm;

/// Where a layer's parameters start in the flat parameter tensor.
#[derive(Debug, Clone, Copy)]
struct Offsets {
    weight: usize,
    bias: usize,
    /// The norm after the layer (none after the last).
    norm: Option<(usize, usize)>,
}

/// The trunk op: args `(images [n, c, h, w], parameters)`, result `[n, features]`.
pub(crate) struct Trunk {
    layers: Vec<ConvSpec>,
    eps: f64,
    /// Which kernels compute the convolutions.
    path: ConvPath,
    /// What the forward kept for the backward: per layer but the last, the convolution's output
    /// and the norm's.
    saved: Arc<Mutex<Option<Arc<Saved>>>>,
}

/// What a trunk op's forward keeps, readable after the op was handed to candle: the
/// activations [`crate::Policy::activations`] reports.
pub(crate) struct Kept(Arc<Mutex<Option<Arc<Saved>>>>);

impl Kept {
    /// The output of every layer with a norm (after its InstanceNorm and ReLU), in layer order,
    /// each `[n, c, h, w]` values; an error before the op's forward ran.
    pub(crate) fn norm_outputs(&self) -> Result<Vec<Vec<f32>>> {
        let saved = self
            .0
            .lock()
            .map_err(|_| candle_core::Error::msg("trunk cache poisoned"))?;
        match saved.as_ref() {
            Some(s) => Ok(s.norm.clone()),
            None => candle_core::bail!("trunk activations read before its forward"),
        }
    }
}

/// The activations of one forward.
struct Saved {
    /// The images as floats in [0, 1], when they came in as bytes (the first layer's kernel
    /// gradient reads them).
    images: Option<Vec<f32>>,
    conv: Vec<Vec<f32>>,
    norm: Vec<Vec<f32>>,
    /// Each norm's per-plane mean and `1/σ`.
    stats: Vec<Vec<(f32, f32)>>,
}

impl Drop for Saved {
    fn drop(&mut self) {
        let images = self.images.take();
        for v in self.conv.drain(..).chain(self.norm.drain(..)).chain(images) {
            crate::cpu::recycle(v);
        }
    }
}

impl Trunk {
    /// The trunk of `layers`, each but the last followed by InstanceNorm (epsilon `eps`) + ReLU,
    /// with convolutions on `path`.
    pub(crate) fn new(layers: Vec<ConvSpec>, eps: f64, path: ConvPath) -> Self {
        Trunk {
            layers,
            eps,
            path,
            saved: Arc::new(Mutex::new(None)),
        }
    }

    /// A handle on the activations this op's forward will keep.
    pub(crate) fn kept(&self) -> Kept {
        Kept(Arc::clone(&self.saved))
    }

    /// The order of the parameters in the flat tensor: per layer its kernel, its bias, then the
    /// weight and bias of the norm after it.
    pub(crate) fn order<T>(convs: &[(T, T)], norms: &[(T, T)]) -> Vec<T>
    where
        T: Clone,
    {
        let mut out = Vec::new();
        for (i, (w, b)) in convs.iter().enumerate() {
            out.extend([w.clone(), b.clone()]);
            if let Some((g, beta)) = norms.get(i) {
                out.extend([g.clone(), beta.clone()]);
            }
        }
        out
    }

    /// Each layer's geometry for images of `dims`, and its parameters' offsets; an error
    /// unless `params` floats is what they take.
    fn plan(&self, dims: &[usize], params: usize) -> Result<(Vec<Geometry>, Vec<Offsets>)> {
        let &[n, mut c, mut h, mut w] = dims else {
            candle_core::bail!("the trunk takes [n, c, h, w] images, got {dims:?}")
        };
        let (mut geometries, mut offsets, mut at) = (Vec::new(), Vec::new(), 0);
        for (i, l) in self.layers.iter().enumerate() {
            let k = l.kernel;
            let g = Geometry::new(&[n, c, h, w], &[l.out, c, k, k], l.stride, l.padding)?;
            let (weight, bias) = (at, at + l.out * c * k * k);
            at = bias + l.out;
            let norm = (i + 1 < self.layers.len()).then(|| {
                at += 2 * l.out;
                (at - 2 * l.out, at - l.out)
            });
            offsets.push(Offsets { weight, bias, norm });
            [_, c, h, w] = g.output();
            geometries.push(g);
        }
        if at != params {
            candle_core::bail!("the trunk takes {at} parameters, got {params}")
        }
        Ok((geometries, offsets))
    }

    /// The forward, keeping the activations for the backward (and the images, when they came
    /// as bytes, converted).
    fn forward(&self, x: Images, dims: &[usize], params: &[f32]) -> Result<(CpuStorage, Shape)> {
        let converted = x.bytes().map(to_unit_floats);
        let Some(x) = converted.as_deref().or(x.floats()) else {
            candle_core::bail!("the trunk takes f32 or u8 images")
        };
        let (geometries, offsets) = self.plan(dims, params.len())?;
        let (mut conv_out, mut norm_out): (Vec<Vec<f32>>, Vec<Vec<f32>>) = (Vec::new(), Vec::new());
        let (mut last, mut stats) = (Vec::new(), Vec::new());
        for (i, (g, o)) in geometries.iter().zip(&offsets).enumerate() {
            let [_, oc, oh, ow] = g.output();
            let input: &[f32] = if i == 0 { x } else { &norm_out[i - 1] };
            let z = conv::forward(
                self.path,
                g,
                input,
                &params[o.weight..o.bias],
                &params[o.bias..][..oc],
            );
            match o.norm {
                Some((gamma, beta)) => {
                    let (gamma, beta) = (&params[gamma..][..oc], &params[beta..][..oc]);
                    let (y, moments) = norm::forward(&z, (oc, oh * ow), gamma, beta, self.eps);
                    norm_out.push(y);
                    stats.push(moments);
                    conv_out.push(z);
                }
                None => last = z,
            }
        }
        let saved = Saved {
            images: converted,
            conv: conv_out,
            norm: norm_out,
            stats,
        };
        *self
            .saved
            .lock()
            .map_err(|_| candle_core::Error::msg("trunk cache poisoned"))? = Some(Arc::new(saved));
        let n = dims[0];
        let shape = Shape::from((n, last.len() / n.max(1)));
        Ok((CpuStorage::F32(last), shape))
    }
}

/// The images a trunk call takes: floats in [0, 1], or the camera's bytes (0..=255), which the
/// trunk scales itself. Bytes are a quarter of the memory: a batch of 512 frames is 14 MB
/// instead of 57 MB, which the allocator reuses rather than mapping (and page-faulting) anew
/// for every batch, and the scaling runs on both cores inside the step.
enum Images<'a> {
    Floats(&'a [f32]),
    Bytes(&'a [u8]),
}

impl<'a> Images<'a> {
    fn of(s: &'a CpuStorage, l: &Layout) -> Result<Self> {
        let range = l
            .contiguous_offsets()
            .ok_or_else(|| candle_core::Error::msg("the trunk takes contiguous images"))?;
        match s {
            CpuStorage::F32(v) => Ok(Images::Floats(&v[range.0..range.1])),
            CpuStorage::U8(v) => Ok(Images::Bytes(&v[range.0..range.1])),
            _ => candle_core::bail!("the trunk takes f32 or u8 images"),
        }
    }

    fn floats(&self) -> Option<&'a [f32]> {
        match self {
            Images::Floats(v) => Some(v),
            Images::Bytes(_) => None,
        }
    }

    fn bytes(&self) -> Option<&'a [u8]> {
        match self {
            Images::Bytes(v) => Some(v),
            Images::Floats(_) => None,
        }
    }
}

/// `v / 255` for every byte, in parallel, into a pooled buffer: the network's input scaling
/// (the same division as `x / 255.` in PyTorch).
fn to_unit_floats(bytes: &[u8]) -> Vec<f32> {
    use rayon::prelude::*;
    let mut out = crate::cpu::reused(bytes.len());
    out.par_chunks_mut(1 << 16)
        .zip(bytes.par_chunks(1 << 16))
        .for_each(|(d, s)| {
            for (d, s) in d.iter_mut().zip(s) {
                *d = *s as f32 / 255.0;
            }
        });
    out
}

impl CustomOp2 for Trunk {
    fn name(&self) -> &'static str {
        "qbc-trunk"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, params) = (Images::of(s1, l1)?, contiguous(s2, l2, "parameters")?);
        // On a rayon worker: the layers' parallel loops then start inside the pool instead of
        // each handing over from the calling thread (two context switches each, most of the
        // latency of one frame).
        rayon::scope(|_| self.forward(x, l1.dims(), params))
    }

    fn bwd(
        &self,
        x: &Tensor,
        params: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let saved = self
            .saved
            .lock()
            .map_err(|_| candle_core::Error::msg("trunk cache poisoned"))?
            .clone()
            .ok_or_else(|| candle_core::Error::msg("trunk backward before its forward"))?;
        let op = Backward {
            trunk: Trunk::new(self.layers.clone(), self.eps, self.path),
            saved,
        };
        // The images are not parameters: no gradient for them.
        let g = x.apply_op3_no_bwd(params, &grad.contiguous()?, &op)?;
        Ok((None, Some(g)))
    }
}

/// The trunk's backward: args `(images, parameters, ∂L/∂features)`, result the gradient of the
/// flat parameters.
struct Backward {
    trunk: Trunk,
    saved: Arc<Saved>,
}

impl CustomOp3 for Backward {
    fn name(&self) -> &'static str {
        "qbc-trunk-backward"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        // The images as the forward read them: its converted floats when they came as bytes.
        let x = match &self.saved.images {
            Some(floats) => floats.as_slice(),
            None => contiguous(s1, l1, "images")?,
        };
        let params = contiguous(s2, l2, "parameters")?;
        let grad = contiguous(s3, l3, "gradient")?;
        // On a rayon worker, as the forward.
        rayon::scope(|_| self.backward(x, l1.dims(), params, grad))
    }
}

impl Backward {
    /// The gradient of the flat parameters from the gradient of the features.
    fn backward(
        &self,
        x: &[f32],
        dims: &[usize],
        params: &[f32],
        grad: &[f32],
    ) -> Result<(CpuStorage, Shape)> {
        let (geometries, offsets) = self.trunk.plan(dims, params.len())?;
        let mut grad = grad.to_vec();
        let mut out = vec![0f32; params.len()];
        for (i, (g, o)) in geometries.iter().zip(&offsets).enumerate().rev() {
            if grad.len() != g.output().iter().product::<usize>() {
                candle_core::bail!("trunk gradient of {} for layer {}", grad.len(), i + 1)
            }
            let input: &[f32] = if i == 0 { x } else { &self.saved.norm[i - 1] };
            let both = conv::kernel_grad(self.trunk.path, g, input, &grad);
            out[o.weight..o.weight + both.len()].copy_from_slice(&both);
            if i == 0 {
                break;
            }
            let into_norm = conv::input_grad(self.trunk.path, g, &grad, &params[o.weight..o.bias]);
            let before = &offsets[i - 1];
            let Some((gamma, beta)) = before.norm else {
                candle_core::bail!("layer {} has no norm", i)
            };
            let [_, c, h, w] = geometries[i - 1].output();
            let all = norm::backward(
                &self.saved.conv[i - 1],
                &self.saved.norm[i - 1],
                &into_norm,
                (c, h * w),
                &params[gamma..][..c],
                (self.trunk.eps, Some(&self.saved.stats[i - 1])),
            );
            let len = into_norm.len();
            out[gamma..][..c].copy_from_slice(&all[len..len + c]);
            out[beta..][..c].copy_from_slice(&all[len + c..]);
            crate::cpu::recycle(into_norm);
            crate::cpu::recycle(std::mem::replace(&mut grad, all));
            grad.truncate(len);
        }
        crate::cpu::recycle(grad);
        Ok((CpuStorage::F32(out), Shape::from(params.len())))
    }
}
