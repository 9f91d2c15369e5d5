//! The im2col + GEMM path of the convolutions, for every shape and CPU: the forward
//! `out[b] = W · cols(x[b]) + bias`, the kernel gradient `gW = Σ_b g[b] · cols(x[b])ᵀ` with the
//! bias gradient, and the input gradient `gx[b] = col2im(Wᵀ · g[b])`, on the `gemm` crate
//! (the one candle uses). Images go in blocks whose columns lie side by side, so the late
//! layers (3×3 and 1×1 outputs) still make GEMMs wide enough to run at speed.

use gemm::Parallelism;
use rayon::prelude::*;

use crate::conv::geometry::Geometry;
use crate::cpu::with_scratch;

/// GEMM columns per block of the forward and input-gradient products: wide enough for the
/// microkernels, small enough to stay in cache.
pub(crate) const FORWARD_COLUMNS: usize = 256;
/// The kernel gradient sums over the columns (its GEMM's inner dimension), so it wants long
/// blocks; measured on the policy's layers (BENCHMARKS.md).
const KERNEL_GRAD_COLUMNS: usize = 4096;

/// `[b, oc, ohw]` to `[oc, b·ohw]`: a block's gradient with the channels as GEMM rows.
fn by_channel(grad: &[f32], oc: usize, ohw: usize, gm: &mut [f32]) {
    let imgs = grad.len() / (oc * ohw);
    for b in 0..imgs {
        for o in 0..oc {
            gm[o * imgs * ohw + b * ohw..][..ohw]
                .copy_from_slice(&grad[(b * oc + o) * ohw..][..ohw]);
        }
    }
}

/// A row-major matrix view: `rows × cols` with a row stride, or its transpose.
#[derive(Clone, Copy)]
struct Mat<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    /// Strides of (row, column) in elements.
    rs: usize,
    cs: usize,
}

impl<'a> Mat<'a> {
    fn new(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Mat {
            data,
            rows,
            cols,
            rs: cols,
            cs: 1,
        }
    }

    fn t(self) -> Self {
        Mat {
            data: self.data,
            rows: self.cols,
            cols: self.rows,
            rs: self.cs,
            cs: self.rs,
        }
    }

    fn fits(&self) -> bool {
        self.rows == 0 || self.cols == 0 || {
            let last = (self.rows - 1) * self.rs + (self.cols - 1) * self.cs;
            last < self.data.len()
        }
    }
}

/// `dst (m × n, row-major) = a · b`, or `+=` with `accumulate`. The `gemm` crate is the one
/// candle itself uses; the bounds are checked here so the unsafe call cannot go out of them.
fn matmul(dst: &mut [f32], a: Mat, b: Mat, accumulate: bool, par: Parallelism) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert!(
        b.rows == k && dst.len() >= m * n && a.fits() && b.fits(),
        "matmul shapes"
    );
    if m == 0 || n == 0 {
        return;
    }
    // SAFETY: every index gemm touches, (i·rs + j·cs) for i < rows, j < cols, is inside the
    // slices (checked above), and dst does not alias the inputs (it is a &mut).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.data.as_ptr(),
            a.cs as isize,
            a.rs as isize,
            b.data.as_ptr(),
            b.cs as isize,
            b.rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            par,
        )
    }
}

/// Block-level parallelism: blocks on rayon's threads with single-threaded GEMMs, or, with
/// fewer blocks than threads, one block at a time with a multi-threaded GEMM.
fn plan(blocks: usize) -> (bool, Parallelism) {
    let threads = rayon::current_num_threads();
    if blocks >= threads {
        (true, Parallelism::None)
    } else {
        (false, Parallelism::Rayon(threads))
    }
}

/// The convolution of `x` `[n, c, h, w]` with `w` `[oc, c, k, k]` plus `bias`, `[n, oc, oh,
/// ow]`: by im2col + GEMM.
pub(crate) fn forward(g: &Geometry, x: &[f32], w: &[f32], bias: &[f32]) -> Vec<f32> {
    let ohw = g.ohw();
    let (ckk, bk) = (g.ckk(), g.block(FORWARD_COLUMNS));
    let mut out = crate::cpu::zeroed(g.n * g.oc * ohw);
    let wm = Mat::new(w, g.oc, ckk);
    let run = |(i, out): (usize, &mut [f32]), par| {
        let imgs = out.len() / (g.oc * ohw);
        let x = &x[i * bk * g.c * g.h * g.w..][..imgs * g.c * g.h * g.w];
        with_scratch(ckk * imgs * ohw, g.oc * imgs * ohw, |cols, tmp| {
            g.im2col(x, imgs, cols);
            matmul(tmp, wm, Mat::new(cols, ckk, imgs * ohw), false, par);
            // [oc, b·ohw] to [b, oc, ohw], adding the bias on the way.
            for b in 0..imgs {
                for o in 0..g.oc {
                    let src = &tmp[o * imgs * ohw + b * ohw..][..ohw];
                    for (d, v) in out[(b * g.oc + o) * ohw..][..ohw].iter_mut().zip(src) {
                        *d = v + bias[o];
                    }
                }
            }
        })
    };
    let size = bk * g.oc * ohw;
    match plan(g.n.div_ceil(bk)) {
        (true, par) => out
            .par_chunks_mut(size)
            .enumerate()
            .for_each(|c| run(c, par)),
        (false, par) => out.chunks_mut(size).enumerate().for_each(|c| run(c, par)),
    }
    out
}

/// `[gW | g_bias]` for input `x` and output gradient `grad`, the kernel gradient summed over
/// the images and the bias gradient, by im2col + GEMM.
pub(crate) fn kernel_grad(g: &Geometry, x: &[f32], grad: &[f32]) -> Vec<f32> {
    let (n, c, oc) = (g.n, g.c, g.oc);
    let (ohw, ckk, bk) = (g.ohw(), g.ckk(), g.block(KERNEL_GRAD_COLUMNS));
    let blocks = n.div_ceil(bk);
    let partial = |i: usize, par| {
        let imgs = bk.min(n - i * bk);
        let x = &x[i * bk * c * g.h * g.w..][..imgs * c * g.h * g.w];
        let grad = &grad[i * bk * oc * ohw..][..imgs * oc * ohw];
        with_scratch(ckk * imgs * ohw, oc * imgs * ohw, |cols, gm| {
            g.im2col(x, imgs, cols);
            by_channel(grad, oc, ohw, gm);
            let mut gw = vec![0f32; oc * ckk + oc];
            let cm = Mat::new(cols, ckk, imgs * ohw);
            matmul(&mut gw, Mat::new(gm, oc, imgs * ohw), cm.t(), false, par);
            for (o, row) in gm.chunks_exact(imgs * ohw).enumerate() {
                gw[oc * ckk + o] = row.iter().sum();
            }
            gw
        })
    };
    // Partials summed in block order, so the result does not depend on which thread
    // finished first: the same seed and threads give the same weights.
    let partials: Vec<Vec<f32>> = match plan(blocks) {
        (true, par) => (0..blocks)
            .into_par_iter()
            .map(|i| partial(i, par))
            .collect(),
        (false, par) => (0..blocks).map(|i| partial(i, par)).collect(),
    };
    let mut gw = vec![0f32; oc * ckk + oc];
    for p in partials {
        gw.iter_mut().zip(&p).for_each(|(a, b)| *a += b);
    }
    gw
}

/// The gradient of the input `[n, c, h, w]` from the output gradient `grad` and the kernel
/// `w`, by GEMM + col2im.
pub(crate) fn input_grad(g: &Geometry, grad: &[f32], w: &[f32]) -> Vec<f32> {
    let (n, c, h, wd) = (g.n, g.c, g.h, g.w);
    let (ohw, ckk, bk) = (g.ohw(), g.ckk(), g.block(FORWARD_COLUMNS));
    let mut gx = crate::cpu::zeroed(n * c * h * wd);
    let wt = Mat::new(w, g.oc, ckk).t();
    let run = |(i, gx): (usize, &mut [f32]), par| {
        let imgs = gx.len() / (c * h * wd);
        let grad = &grad[i * bk * g.oc * ohw..][..imgs * g.oc * ohw];
        with_scratch(ckk * imgs * ohw, g.oc * imgs * ohw, |cols, gm| {
            by_channel(grad, g.oc, ohw, gm);
            matmul(cols, wt, Mat::new(gm, g.oc, imgs * ohw), false, par);
            // Written before `col2im` reads it: a first read of fresh zeroed memory maps
            // the shared zero page, and the write after it costs a copy-on-write fault
            // with a TLB shootdown per page (a fifth of the step in a VM).
            gx.fill(0.0);
            g.col2im(cols, imgs, gx);
        })
    };
    let size = bk * c * h * wd;
    match plan(n.div_ceil(bk)) {
        (true, par) => gx
            .par_chunks_mut(size)
            .enumerate()
            .for_each(|c| run(c, par)),
        (false, par) => gx.chunks_mut(size).enumerate().for_each(|c| run(c, par)),
    }
    gx
}
