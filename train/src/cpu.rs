//! What the fast-path ops (`conv.rs`, `norm.rs`) share: access to candle's CPU storage.

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Tensor};

/// The f32 values of `s` under layout `l`; the fast-path kernels take contiguous input only
/// (`what` names the argument in the error).
pub(crate) fn contiguous<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        candle_core::bail!("{what} must be f32")
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => candle_core::bail!("{what} must be contiguous"),
    }
}

/// Applies `op` to `(a, b, c)`, each made contiguous first.
pub(crate) fn apply3<C: CustomOp3 + Send + Sync + 'static>(
    op: C,
    a: &Tensor,
    b: &Tensor,
    c: &Tensor,
) -> Result<Tensor> {
    a.contiguous()?
        .apply_op3(&b.contiguous()?, &c.contiguous()?, op)
}
