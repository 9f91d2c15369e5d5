//! What the fast-path ops (`conv/`, `norm.rs`, `trunk.rs`) share: access to candle's CPU
//! storage, a pool of large buffers, and per-thread scratch.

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

/// Buffers handed back by [`recycle`], reused by [`zeroed`].
///
/// Why: the trunk's activations and gradients are a few large buffers per step (140 MB at
/// batch 512). Freshly allocated, every page of them is faulted in and cleared by the kernel
/// each step, which in a VM cost about a tenth of the step; reused, they stay mapped.
static POOL: std::sync::Mutex<Vec<Vec<f32>>> = std::sync::Mutex::new(Vec::new());

/// Buffers smaller than this are not worth pooling (the allocator reuses them anyway).
const POOLED: usize = 1 << 16;
/// At most this many buffers wait in the pool; beyond, the largest is freed.
const POOL_SIZE: usize = 24;

/// `len` zeros, in a pooled buffer when one is large enough.
pub(crate) fn zeroed(len: usize) -> Vec<f32> {
    match pooled(len) {
        Some(mut v) => {
            v.fill(0.0);
            v
        }
        // Fresh memory is zero already: no second pass over it.
        None => vec![0.0; len],
    }
}

/// `len` floats of any value, in a pooled buffer when one is large enough: for results whose
/// every element is written (saves [`zeroed`]'s pass).
pub(crate) fn reused(len: usize) -> Vec<f32> {
    pooled(len).unwrap_or_else(|| vec![0.0; len])
}

/// The smallest pooled buffer that holds `len` floats, at length `len` (contents unspecified).
fn pooled(len: usize) -> Option<Vec<f32>> {
    if len < POOLED {
        return None;
    }
    let mut pool = POOL.lock().ok()?;
    let best = (0..pool.len())
        .filter(|&i| pool[i].capacity() >= len)
        .min_by_key(|&i| pool[i].capacity())?;
    let mut v = pool.swap_remove(best);
    v.resize(len, 0.0);
    Some(v)
}

/// Hands `v` back for [`zeroed`] to reuse.
pub(crate) fn recycle(v: Vec<f32>) {
    if v.capacity() < POOLED {
        return;
    }
    if let Ok(mut pool) = POOL.lock() {
        pool.push(v);
        if pool.len() > POOL_SIZE
            && let Some(i) = (0..pool.len()).max_by_key(|&i| pool[i].capacity())
        {
            pool.swap_remove(i);
        }
    }
}

thread_local! {
    /// Per-thread scratch for column matrices and regrouped gradients. rayon's threads live
    /// as long as the process, so the buffers are allocated (and page-faulted) once rather
    /// than for every block of every step.
    static SCRATCH: std::cell::RefCell<(Vec<f32>, Vec<f32>)> =
        const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
}

/// Runs `f` on this thread's scratch buffers of `a` and `b` elements (contents unspecified).
pub(crate) fn with_scratch<R>(
    a: usize,
    b: usize,
    f: impl FnOnce(&mut [f32], &mut [f32]) -> R,
) -> R {
    SCRATCH.with(|cell| match cell.try_borrow_mut() {
        Ok(mut bufs) => {
            let (x, y) = &mut *bufs;
            if x.len() < a {
                x.resize(a, 0.0);
            }
            if y.len() < b {
                y.resize(b, 0.0);
            }
            f(&mut x[..a], &mut y[..b])
        }
        // Re-entered on the same thread (a nested rayon task): fresh buffers.
        Err(_) => f(&mut vec![0.0; a], &mut vec![0.0; b]),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A recycled buffer comes back zeroed and at the asked length.
    #[test]
    fn pooled_buffers_come_back_zeroed() {
        recycle(vec![7.0; 3 * POOLED]);
        let v = zeroed(2 * POOLED);
        assert_eq!(v.len(), 2 * POOLED);
        assert!(v.iter().all(|&x| x == 0.0));
        assert_eq!(zeroed(5), vec![0.0; 5]);
    }
}
