//! One convolution layer as a candle custom op with its own backward (autograd still
//! composes): the ops `bench_ops` measures layer by layer; the policy runs its whole trunk as
//! one op instead (`trunk.rs`).

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};

use super::dispatch as conv;
use super::geometry::Geometry;
use crate::cpu::{apply3, contiguous};
use crate::kernels::Kernels;

/// `conv2d(x, w) + bias` (square kernel, equal stride and padding on both axes).
#[derive(Debug, Clone, Copy)]
pub struct Conv2d {
    /// Stride.
    pub stride: usize,
    /// Zero padding.
    pub padding: usize,
    /// Whether the backward returns a gradient for the input (false for the first layer).
    pub input_grad: bool,
    /// Which of our kernels compute it (`Candle`, which names no kernels of ours, runs GEMM).
    pub kernels: Kernels,
}

impl Conv2d {
    /// The convolution of `x` `[n, c, h, w]` with `w` `[oc, c, k, k]`, plus `bias` `[oc]`.
    pub fn apply(self, x: &Tensor, w: &Tensor, bias: &Tensor) -> Result<Tensor> {
        apply3(self, x, w, bias)
    }
}

impl CustomOp3 for Conv2d {
    fn name(&self) -> &'static str {
        "qbc-conv2d"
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
        let g = Geometry::new(l1.dims(), l2.dims(), self.stride, self.padding)?;
        let (x, w) = (contiguous(s1, l1, "input")?, contiguous(s2, l2, "kernel")?);
        let bias = contiguous(s3, l3, "bias")?;
        if bias.len() != g.oc {
            candle_core::bail!("conv2d bias {:?} for {} channels", l3.dims(), g.oc)
        }
        let shape = Shape::from((g.n, g.oc, g.oh, g.ow));
        let out = conv::forward(self.kernels.conv_path()?, &g, x, w, bias);
        Ok((CpuStorage::F32(out), shape))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let (oc, c, k, _) = w.dims4()?;
        // One op gives both parameter gradients, end to end: [gW | g_bias].
        let both = x.apply_op2_no_bwd(&grad, &KernelGrad(*self, k))?;
        let gw = both.narrow(0, 0, oc * c * k * k)?.reshape((oc, c, k, k))?;
        let gb = both.narrow(0, oc * c * k * k, oc)?;
        let gx = if self.input_grad {
            Some(grad.apply_op2_no_bwd(w, &InputGrad(*self, x.dims4()?))?)
        } else {
            None
        };
        Ok((gx, Some(gw), Some(gb)))
    }
}

/// `[gW | g_bias]` with `gW = Σ_b g[b] · cols(x[b])ᵀ`; args `(x, grad)`, with the kernel size.
struct KernelGrad(Conv2d, usize);

impl CustomOp2 for KernelGrad {
    fn name(&self) -> &'static str {
        "qbc-conv2d-kernel-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, grad) = (
            contiguous(s1, l1, "input")?,
            contiguous(s2, l2, "gradient")?,
        );
        let (&[n, c, _, _], &[gn, oc, oh, ow]) = (l1.dims(), l2.dims()) else {
            candle_core::bail!("kernel gradient shapes {:?} {:?}", l1.dims(), l2.dims())
        };
        let k = self.1;
        let g = Geometry::new(l1.dims(), &[oc, c, k, k], self.0.stride, self.0.padding)?;
        if gn != n || g.oh != oh || g.ow != ow {
            candle_core::bail!("kernel gradient shapes {:?} {:?}", l1.dims(), l2.dims())
        }
        Ok((
            CpuStorage::F32(conv::kernel_grad(self.0.kernels.conv_path()?, &g, x, grad)),
            Shape::from(oc * g.ckk() + oc),
        ))
    }
}

/// `gx[b] = col2im(Wᵀ · g[b])`; args `(grad, w)`, with the input's dims.
struct InputGrad(Conv2d, (usize, usize, usize, usize));

impl CustomOp2 for InputGrad {
    fn name(&self) -> &'static str {
        "qbc-conv2d-input-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (grad, w) = (
            contiguous(s1, l1, "gradient")?,
            contiguous(s2, l2, "kernel")?,
        );
        let (n, c, h, wd) = self.1;
        let g = Geometry::new(&[n, c, h, wd], l2.dims(), self.0.stride, self.0.padding)?;
        if l1.dims() != [n, g.oc, g.oh, g.ow] {
            candle_core::bail!("input gradient shape {:?}", l1.dims())
        }
        let shape = Shape::from((n, c, h, wd));
        let gx = conv::input_grad(self.0.kernels.conv_path()?, &g, grad, w);
        Ok((CpuStorage::F32(gx), shape))
    }
}
