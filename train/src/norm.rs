//! The fast path of `relu(InstanceNorm(x))`: one pass forward, one pass backward, over each
//! image's channel planes in parallel.
//!
//! Why fused: written from tensor ops (the reference in `policy.rs`) the norm is ten
//! elementwise and reduction ops forward and more backward, each a full pass over the largest
//! activations of the network, and candle runs its unary ops on one thread. Here, per plane
//! `x` of one image and channel (`m` pixels), with `x̂ = (x − μ)/σ`, `σ = √(var + eps)`:
//! - forward `y = max(0, γ·x̂ + β)`;
//! - backward with `g = ∂L/∂y · [y > 0]`: `∂β = Σ g`, `∂γ = Σ g·x̂`, and
//!   `∂x = γ/σ · (g − mean(g) − x̂·mean(g·x̂))`.
//!
//! The trunk passes the forward's per-plane `μ` and `1/σ` to the backward; the single-layer op
//! recomputes them there (one cheap pass over a plane that is in cache anyway).

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use crate::cpu::{apply3, contiguous};

/// `relu(InstanceNorm2d(x))` with affine `weight` and `bias` (PyTorch's biased variance).
#[derive(Debug, Clone, Copy)]
pub struct InstanceNormRelu {
    /// Added to the variance.
    pub eps: f64,
}

/// `(n, c, m)` of `x` `[n, c, h, w]`, checked against `[c]` parameters.
fn planes(x: &Layout, weight: &Layout, bias: &Layout) -> Result<(usize, usize, usize)> {
    let &[n, c, h, w] = x.dims() else {
        candle_core::bail!("instance norm expects [n, c, h, w], got {:?}", x.dims())
    };
    if weight.dims() != [c] || bias.dims() != [c] || h * w == 0 {
        candle_core::bail!(
            "instance norm parameters {:?} {:?} do not fit {:?}",
            weight.dims(),
            bias.dims(),
            x.dims()
        )
    }
    Ok((n, c, h * w))
}

/// `Σ f(a_k, b_k)` in eight independent lanes, so the loop vectorises (a single running sum
/// is one long dependency chain, and floats may not be reassociated by the compiler).
fn sum_pairs(a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> f32) -> f32 {
    let mut lanes = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(&x, &y)| f(x, y))
        .sum();
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            lanes[i] += f(x[i], y[i]);
        }
    }
    lanes.iter().sum::<f32>() + tail
}

/// Mean and `1/σ` of one plane (two passes, as the reference's mean of squares).
fn moments(x: &[f32], eps: f64) -> (f32, f32) {
    let m = x.len() as f32;
    let mean = sum_pairs(x, x, |v, _| v) / m;
    let var = sum_pairs(x, x, |v, _| (v - mean) * (v - mean)) / m;
    (mean, (1.0 / (var as f64 + eps).sqrt()) as f32)
}

/// `relu(γ·x̂ + β)` of `x`, planes of `m` pixels of `c` channels in turn, and each plane's
/// mean and `1/σ` (which the backward can take instead of recomputing them).
pub(crate) fn forward(
    x: &[f32],
    (c, m): (usize, usize),
    gamma: &[f32],
    beta: &[f32],
    eps: f64,
) -> (Vec<f32>, Vec<(f32, f32)>) {
    let mut y = crate::cpu::reused(x.len());
    let stats = y
        .par_chunks_mut(m)
        .zip(x.par_chunks(m))
        .enumerate()
        .map(|(p, (y, x))| {
            let (mean, inv) = moments(x, eps);
            let (scale, shift) = (gamma[p % c] * inv, beta[p % c] - gamma[p % c] * inv * mean);
            for (y, &x) in y.iter_mut().zip(x) {
                *y = (scale * x + shift).max(0.0);
            }
            (mean, inv)
        })
        .collect();
    (y, stats)
}

/// `[∂x | ∂γ | ∂β]` from the input `x`, the output `y` and its gradient `gy`, with the
/// forward's plane statistics if kept (else they are recomputed).
pub(crate) fn backward(
    x: &[f32],
    y: &[f32],
    gy: &[f32],
    (c, m): (usize, usize),
    gamma: &[f32],
    (eps, stats): (f64, Option<&[(f32, f32)]>),
) -> Vec<f32> {
    let len = x.len();
    let mut out = crate::cpu::zeroed(len + 2 * c);
    let (gx, _) = out.split_at_mut(len);
    // Per plane: (Σ g, Σ g·x̂), summed per channel afterwards in plane order (deterministic).
    let sums: Vec<(f32, f32)> = gx
        .par_chunks_mut(m)
        .enumerate()
        .map(|(p, gx)| {
            let range = p * m..(p + 1) * m;
            let (x, y, gy) = (&x[range.clone()], &y[range.clone()], &gy[range]);
            let (mean, inv) = stats.map_or_else(|| moments(x, eps), |s| s[p]);
            // g, the gradient through the ReLU, first into gx.
            for ((g, &y), &gy) in gx.iter_mut().zip(y).zip(gy) {
                *g = if y > 0.0 { gy } else { 0.0 };
            }
            let sg = sum_pairs(gx, gx, |g, _| g);
            let sgx = sum_pairs(gx, x, |g, x| g * (x - mean) * inv);
            let gamma = gamma[p % c];
            let (mg, mgx) = (sg / m as f32, sgx / m as f32);
            for (g, &x) in gx.iter_mut().zip(x) {
                let xhat = (x - mean) * inv;
                *g = gamma * inv * (*g - mg - xhat * mgx);
            }
            (sg, sgx)
        })
        .collect();
    for (p, (sg, sgx)) in sums.iter().enumerate() {
        out[len + p % c] += sgx;
        out[len + c + p % c] += sg;
    }
    out
}

impl InstanceNormRelu {
    /// The op on `x` `[n, c, h, w]` with per-channel `weight` and `bias`.
    pub fn apply(self, x: &Tensor, weight: &Tensor, bias: &Tensor) -> Result<Tensor> {
        apply3(self, x, weight, bias)
    }
}

impl CustomOp3 for InstanceNormRelu {
    fn name(&self) -> &'static str {
        "qbc-instance-norm-relu"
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
        let (_, c, m) = planes(l1, l2, l3)?;
        let x = contiguous(s1, l1, "input")?;
        let (gamma, beta) = (contiguous(s2, l2, "weight")?, contiguous(s3, l3, "bias")?);
        let (y, _) = forward(x, (c, m), gamma, beta, self.eps);
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        weight: &Tensor,
        _bias: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (n, c, h, w) = x.dims4()?;
        // One op computes all three gradients, laid end to end: [∂x | ∂γ | ∂β].
        let op = Backward {
            eps: self.eps,
            gamma: weight.to_vec1()?,
        };
        let all = x.apply_op3_no_bwd(res, &grad.contiguous()?, &op)?;
        let len = n * c * h * w;
        Ok((
            Some(all.narrow(0, 0, len)?.reshape((n, c, h, w))?),
            Some(all.narrow(0, len, c)?),
            Some(all.narrow(0, len + c, c)?),
        ))
    }
}

/// The backward of [`InstanceNormRelu`]: args `(x, y, ∂L/∂y)`, output `[∂x | ∂γ | ∂β]`.
struct Backward {
    eps: f64,
    gamma: Vec<f32>,
}

impl CustomOp3 for Backward {
    fn name(&self) -> &'static str {
        "qbc-instance-norm-relu-backward"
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
        let &[_, c, h, w] = l1.dims() else {
            candle_core::bail!(
                "instance norm backward expects [n, c, h, w], got {:?}",
                l1.dims()
            )
        };
        if l2.dims() != l1.dims() || l3.dims() != l1.dims() || self.gamma.len() != c {
            candle_core::bail!(
                "instance norm backward shapes {:?} {:?}",
                l2.dims(),
                l3.dims()
            )
        }
        let x = contiguous(s1, l1, "input")?;
        let (y, gy) = (
            contiguous(s2, l2, "output")?,
            contiguous(s3, l3, "gradient")?,
        );
        let out = backward(x, y, gy, (c, h * w), &self.gamma, (self.eps, None));
        Ok((CpuStorage::F32(out), Shape::from(x.len() + 2 * c)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{D, Device, Var};
    use rand::{Rng, SeedableRng};

    /// The reference: InstanceNorm from tensor ops (as `policy.rs` writes it), then ReLU.
    fn reference(x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f64) -> Result<Tensor> {
        let (n, c, h, w) = x.dims4()?;
        let flat = x.reshape((n, c, h * w))?;
        let centred = flat.broadcast_sub(&flat.mean_keepdim(D::Minus1)?)?;
        let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
        centred
            .broadcast_div(&(var + eps)?.sqrt()?)?
            .broadcast_mul(&gamma.reshape((1, c, 1))?)?
            .broadcast_add(&beta.reshape((1, c, 1))?)?
            .reshape((n, c, h, w))?
            .relu()
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> Result<(f32, f32)> {
        let d = (a - b)?.abs()?.max_all()?.to_scalar::<f32>()?;
        Ok((d, b.abs()?.max_all()?.to_scalar::<f32>()?))
    }

    #[test]
    fn matches_the_tensor_op_reference_forward_and_gradients() -> Result<()> {
        let dev = Device::Cpu;
        for (n, c, h) in [(4, 16, 24), (3, 32, 12), (5, 128, 3), (2, 3, 1)] {
            // Seeded: with fresh draws an input at a ReLU's kink now and then falls on
            // different sides of it in the two versions (see the policy test).
            let mut rng = rand::rngs::StdRng::seed_from_u64((n * c * h) as u64);
            let mut draw = |shape: &[usize], lo: f32, hi: f32| {
                let v: Vec<f32> = (0..shape.iter().product())
                    .map(|_| rng.random_range(lo..hi))
                    .collect();
                Var::from_tensor(&Tensor::from_vec(v, shape, &dev)?)
            };
            let x = draw(&[n, c, h, h], -2.0, 2.0)?;
            let gamma = draw(&[c], 0.5, 1.5)?;
            let beta = draw(&[c], -0.5, 0.5)?;
            let ours = InstanceNormRelu { eps: 1e-5 }.apply(&x, &gamma, &beta)?;
            let theirs = reference(&x, &gamma, &beta, 1e-5)?;
            let (d, s) = max_diff(&ours, &theirs)?;
            assert!(d <= 1e-4 * s.max(1.0), "forward {n} {c} {h}: {d}");
            let r = draw(ours.dims(), -1.0, 1.0)?.as_tensor().clone();
            let g_ours = (ours * &r)?.sum_all()?.backward()?;
            let g_ref = (theirs * &r)?.sum_all()?.backward()?;
            for (v, what) in [(&x, "input"), (&gamma, "weight"), (&beta, "bias")] {
                let (Some(a), Some(b)) = (g_ours.get(v), g_ref.get(v)) else {
                    panic!("{what} gradient missing")
                };
                let (d, s) = max_diff(a, b)?;
                assert!(
                    d <= 1e-4 * s + 1e-5,
                    "{what} gradient {n} {c} {h}: {d} of {s}"
                );
            }
        }
        Ok(())
    }
}
