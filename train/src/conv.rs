//! The fast path of the convolutions, forward and both gradients: the direct AVX-512 kernels
//! of `direct.rs` where they cover the shape, else im2col + one large GEMM per block of
//! images. [`Conv2d`] is one layer as a candle custom op (autograd still composes); the
//! policy's trunk calls the same functions (`trunk.rs`).
//!
//! Why our own kernels: candle 0.11's CPU backward of `conv2d` takes the input gradient through
//! `conv_transpose2d` and the kernel gradient through a convolution of transposed tensors,
//! both far from GEMM speed on this network, and it computes the input gradient of the first
//! layer although images are not parameters (BENCHMARKS.md has the profile). The GEMM path:
//! - forward: `out[b] = W · cols(x[b]) + bias`, `W` as `[oc, c·k·k]`;
//! - kernel gradient: `gW = Σ_b g[b] · cols(x[b])ᵀ`, and the bias gradient `Σ_b Σ_p g[b]`
//!   with it (candle's reduction over all but the channel axis was slow here too);
//! - input gradient: `gx[b] = col2im(Wᵀ · g[b])`, skipped when the op is told the input needs
//!   none.
//!
//! The direct path reads the zero-padded input straight from memory (no column matrix, which
//! is four times the input for conv1) and keeps its sums in registers; the input gradient is a
//! correlation of the output gradient, one stride phase at a time.
//!
//! Images are processed in blocks whose columns are laid side by side, so the late layers
//! (3×3 and 1×1 outputs) still make GEMMs wide enough to run at speed; blocks go to rayon's
//! threads, each GEMM single-threaded, unless there are fewer blocks than threads.

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use gemm::Parallelism;
use rayon::prelude::*;

use crate::cpu::{apply3, contiguous};

/// GEMM columns per block of the forward and input-gradient products: wide enough for the
/// microkernels, small enough to stay in cache.
const FORWARD_COLUMNS: usize = 256;
/// The kernel gradient sums over the columns (its GEMM's inner dimension), so it wants long
/// blocks; measured on the policy's layers (BENCHMARKS.md).
const KERNEL_GRAD_COLUMNS: usize = 4096;
/// Output pixels per block of the direct kernel gradient: its padded input and gradient stay
/// in the 2 MiB L2 cache while every tile streams over them.
#[cfg(target_arch = "x86_64")]
const DIRECT_COLUMNS: usize = 2048;
/// The direct forward streams the whole kernel once per tile of pixels, and transposes it
/// first: below this many output pixels (a frame or two through the late layers) the GEMM
/// path is quicker. The unit tests take the direct kernels on every shape they cover (the GEMM
/// path is tested on the shapes the direct kernels do not cover).
#[cfg(target_arch = "x86_64")]
const DIRECT_MIN_PIXELS: usize = if cfg!(test) { 1 } else { 256 };

/// Geometry of one convolution call.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Geometry {
    n: usize,
    c: usize,
    h: usize,
    w: usize,
    oc: usize,
    k: usize,
    stride: usize,
    padding: usize,
    oh: usize,
    ow: usize,
}

impl Geometry {
    /// Checked from the input's `[n, c, h, w]` and the kernel's `[oc, c, k, k]` dims.
    pub(crate) fn new(x: &[usize], w: &[usize], stride: usize, padding: usize) -> Result<Self> {
        let (&[n, c, h, wd], &[oc, wc, k, k2]) = (x, w) else {
            candle_core::bail!("conv2d expects [n, c, h, w] and [oc, c, k, k], got {x:?} and {w:?}")
        };
        if wc != c
            || k != k2
            || k == 0
            || stride == 0
            || h + 2 * padding < k
            || wd + 2 * padding < k
        {
            candle_core::bail!(
                "conv2d shapes {x:?} and {w:?} (stride {stride}, padding {padding}) do not fit"
            )
        }
        let oh = (h + 2 * padding - k) / stride + 1;
        let ow = (wd + 2 * padding - k) / stride + 1;
        Ok(Geometry {
            n,
            c,
            h,
            w: wd,
            oc,
            k,
            stride,
            padding,
            oh,
            ow,
        })
    }

    /// The output's dims, `[n, oc, oh, ow]`.
    pub(crate) fn output(&self) -> [usize; 4] {
        [self.n, self.oc, self.oh, self.ow]
    }

    /// Rows of a column matrix: `c·k·k`.
    fn ckk(&self) -> usize {
        self.c * self.k * self.k
    }

    /// Output pixels per image.
    fn ohw(&self) -> usize {
        self.oh * self.ow
    }

    /// Images per block: enough for about `columns` GEMM columns (output pixels of all its
    /// images), but at least one block per thread.
    fn block(&self, columns: usize) -> usize {
        let wide = columns.div_ceil(self.ohw());
        let per_thread = self.n.div_ceil(rayon::current_num_threads());
        wide.min(per_thread).max(1)
    }

    /// The output columns `ox` whose input column `ox·stride + kj − padding` is inside the
    /// image, as a range: the rest read the zero padding.
    fn valid(&self, kj: usize) -> std::ops::Range<usize> {
        let (s, shift) = (self.stride as isize, kj as isize - self.padding as isize);
        let lo = ((-shift).max(0) as usize).div_ceil(s as usize);
        let hi = ((self.w as isize - shift).max(0) as usize).div_ceil(s as usize);
        let hi = hi.min(self.ow);
        lo.min(hi)..hi
    }

    /// The input row of output row `oy` at kernel row `ki`, if inside the image.
    fn row(&self, oy: usize, ki: usize) -> Option<usize> {
        (oy * self.stride + ki)
            .checked_sub(self.padding)
            .filter(|&y| y < self.h)
    }

    /// `cols[r, b·ohw + p]` for the `bk` images of `x`, row `r = (ci, ki, kj)`, pixel
    /// `p = (oy, ox)`. Every element is written, so `cols` may hold anything before.
    ///
    /// Each zero-padded image row is first split by phase: `t[y][j % s][j / s] = row_y[j]`.
    /// Kernel column `kj` of output row `oy` is then the contiguous run
    /// `t[oy·s + ki][kj % s][kj / s ..][..ow]`, so every copy is a `memcpy` even for the
    /// stride-4 first layer (a strided gather was a third of the training step).
    fn im2col(&self, x: &[f32], bk: usize, cols: &mut [f32]) {
        let (s, p, ow, oh) = (self.stride, self.padding, self.ow, self.oh);
        let q = (self.w + 2 * p).div_ceil(s);
        let hp = self.h + 2 * p;
        let width = bk * self.ohw();
        let mut t = vec![0f32; hp * s * q];
        // One padded image row; its padding stays zero.
        let mut padded = vec![0f32; s * q];
        for ci in 0..self.c {
            for b in 0..bk {
                let plane = &x[(b * self.c + ci) * self.h * self.w..][..self.h * self.w];
                // Padded rows stay zero; image rows are split by phase.
                for (y, line) in plane.chunks_exact(self.w).enumerate() {
                    padded[p..p + self.w].copy_from_slice(line);
                    split_phases(&padded, s, &mut t[(y + p) * s * q..][..s * q]);
                }
                for ki in 0..self.k {
                    for kj in 0..self.k {
                        let row = (ci * self.k + ki) * self.k + kj;
                        let dst = &mut cols[row * width + b * self.ohw()..][..self.ohw()];
                        for (oy, d) in dst.chunks_exact_mut(ow).enumerate().take(oh) {
                            let yp = oy * s + ki;
                            d.copy_from_slice(&t[(yp * s + kj % s) * q + kj / s..][..ow]);
                        }
                    }
                }
            }
        }
    }

    /// Height and width of a zero-padded image.
    fn padded(&self) -> (usize, usize) {
        (self.h + 2 * self.padding, self.w + 2 * self.padding)
    }

    /// Per output pixel of `bk` padded images ([`Geometry::pad`]), image by image and row by
    /// row, the offset of its patch's top-left corner.
    fn corners(&self, bk: usize) -> Vec<usize> {
        let (hp, wp) = self.padded();
        let (c, s) = (self.c, self.stride);
        (0..bk)
            .flat_map(|b| {
                (0..self.oh).flat_map(move |oy| {
                    (0..self.ow).map(move |ox| b * c * hp * wp + oy * s * wp + ox * s)
                })
            })
            .collect()
    }

    /// Whether the phase-wise input gradient ([`direct_input_grad`]) does at most twice the
    /// products it needs: every input pixel of a phase takes every tap of the phase, including
    /// those that fall outside the output (a 1×1 output, as conv5's, wastes 8 in 9).
    fn phases_pay(&self) -> bool {
        let axis = |len: usize, out: usize| {
            let done: usize = (0..self.stride)
                .map(|r| {
                    let pixels = (0..len).filter(|y| (y + self.padding) % self.stride == r);
                    pixels.count() * (r..self.k).step_by(self.stride).count()
                })
                .sum();
            (done, out * self.k)
        };
        let ((dy, uy), (dx, ux)) = (axis(self.h, self.oh), axis(self.w, self.ow));
        dy * dx <= 2 * uy * ux
    }

    /// Per kernel row `(ci, ki)`, in that order, its offset inside a padded patch.
    fn kernel_rows(&self) -> Vec<usize> {
        let (hp, wp) = self.padded();
        (0..self.c)
            .flat_map(|ci| (0..self.k).map(move |ki| ci * hp * wp + ki * wp))
            .collect()
    }

    /// The `bk` images of `x` zero-padded, `[b][c][h + 2·pad][w + 2·pad]`; every element of
    /// `padded` is written.
    fn pad(&self, x: &[f32], bk: usize, padded: &mut [f32]) {
        let (p, (hp, wp)) = (self.padding, self.padded());
        pad_planes(
            x,
            (self.h, self.w),
            (p, p),
            (hp, wp),
            &mut padded[..bk * self.c * hp * wp],
        );
    }

    /// Adds the column gradients of a block back onto the image gradients (the transpose of
    /// [`Geometry::im2col`]).
    fn col2im(&self, cols: &[f32], bk: usize, gx: &mut [f32]) {
        let (ohw, width) = (self.ohw(), bk * self.ohw());
        for ci in 0..self.c {
            for ki in 0..self.k {
                for kj in 0..self.k {
                    let row = (ci * self.k + ki) * self.k + kj;
                    let src = &cols[row * width..(row + 1) * width];
                    let valid = self.valid(kj);
                    for b in 0..bk {
                        let dst = &mut gx[(b * self.c + ci) * self.h * self.w..][..self.h * self.w];
                        let src = &src[b * ohw..(b + 1) * ohw];
                        for oy in 0..self.oh {
                            let Some(y) = self.row(oy, ki).filter(|_| !valid.is_empty()) else {
                                continue;
                            };
                            let line = &mut dst[y * self.w..(y + 1) * self.w];
                            let first = valid.start * self.stride + kj - self.padding;
                            let from = &src[oy * self.ow + valid.start..oy * self.ow + valid.end];
                            for (d, v) in line[first..].iter_mut().step_by(self.stride).zip(from) {
                                *d += v;
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Each `[h][w]` plane of `src` placed at `(top, left)` in a zero `[hp][wp]` plane of `dst`;
/// every element of `dst` is written.
fn pad_planes(
    src: &[f32],
    (h, w): (usize, usize),
    (top, left): (usize, usize),
    (hp, wp): (usize, usize),
    dst: &mut [f32],
) {
    for (plane, out) in src.chunks_exact(h * w).zip(dst.chunks_exact_mut(hp * wp)) {
        // Only the border is cleared: the image rows are copied over the rest.
        out[..top * wp].fill(0.0);
        out[(top + h) * wp..].fill(0.0);
        for (y, line) in plane.chunks_exact(w).enumerate() {
            let row = &mut out[(y + top) * wp..(y + top + 1) * wp];
            row[..left].fill(0.0);
            row[left..left + w].copy_from_slice(line);
            row[left + w..].fill(0.0);
        }
    }
}

/// `phases[r][i] = row[i·s + r]`: a `[q, s]` to `[s, q]` transpose, with the stride known at
/// compile time for the policy's strides so the inner loop unrolls.
fn split_phases(row: &[f32], s: usize, phases: &mut [f32]) {
    fn fixed<const S: usize>(row: &[f32], phases: &mut [f32]) {
        let q = row.len() / S;
        for (i, chunk) in row.chunks_exact(S).enumerate() {
            for r in 0..S {
                phases[r * q + i] = chunk[r];
            }
        }
    }
    match s {
        1 => phases.copy_from_slice(row),
        2 => fixed::<2>(row, phases),
        4 => fixed::<4>(row, phases),
        _ => {
            let q = row.len() / s;
            for (i, chunk) in row.chunks_exact(s).enumerate() {
                for (r, v) in chunk.iter().enumerate() {
                    phases[r * q + i] = *v;
                }
            }
        }
    }
}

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

thread_local! {
    /// Per-thread scratch for column matrices and regrouped gradients. rayon's threads live
    /// as long as the process, so the buffers are allocated (and page-faulted) once rather
    /// than for every block of every step.
    static SCRATCH: std::cell::RefCell<(Vec<f32>, Vec<f32>)> =
        const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
}

/// Runs `f` on this thread's scratch buffers of `a` and `b` elements (contents unspecified).
fn with_scratch<R>(a: usize, b: usize, f: impl FnOnce(&mut [f32], &mut [f32]) -> R) -> R {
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
/// ow]`: the direct kernel where it covers the shape, else im2col + GEMM.
pub(crate) fn forward(g: &Geometry, x: &[f32], w: &[f32], bias: &[f32]) -> Vec<f32> {
    let ohw = g.ohw();
    #[cfg(target_arch = "x86_64")]
    if crate::direct::correlates(g.oc) && g.n * ohw >= DIRECT_MIN_PIXELS {
        return direct_forward(g, x, w, bias);
    }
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
/// the images and the bias gradient: the direct kernel where it covers the shape, else
/// im2col + GEMM.
pub(crate) fn kernel_grad(g: &Geometry, x: &[f32], grad: &[f32]) -> Vec<f32> {
    let (n, c, oc) = (g.n, g.c, g.oc);
    #[cfg(target_arch = "x86_64")]
    if crate::direct::supports(g.k, g.oc) {
        return direct_kernel_grad(g, x, grad);
    }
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
/// `w`: the direct kernel where it pays, else GEMM + col2im.
pub(crate) fn input_grad(g: &Geometry, grad: &[f32], w: &[f32]) -> Vec<f32> {
    let (n, c, h, wd) = (g.n, g.c, g.h, g.w);
    #[cfg(target_arch = "x86_64")]
    if crate::direct::correlates(c) && n * h * wd >= DIRECT_MIN_PIXELS && g.phases_pay() {
        return direct_input_grad(g, grad, w);
    }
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

/// `conv2d(x, w) + bias` (square kernel, equal stride and padding on both axes).
#[derive(Debug, Clone, Copy)]
pub struct Conv2d {
    /// Stride.
    pub stride: usize,
    /// Zero padding.
    pub padding: usize,
    /// Whether the backward returns a gradient for the input (false for the first layer).
    pub input_grad: bool,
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
        Ok((CpuStorage::F32(forward(&g, x, w, bias)), shape))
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
            CpuStorage::F32(kernel_grad(&g, x, grad)),
            Shape::from(oc * g.ckk() + oc),
        ))
    }
}

/// `dst[i][b][a] = src[i][a][b] + shift[b]` for each `[rows][cols]` matrix `i` of `src` (no
/// shift when `shift` is empty), by [`crate::direct::transpose`]: between the `[channel][pixel]`
/// planes of candle's tensors and the `[pixel][channel]` rows of the direct kernels, with the
/// bias added on the way.
#[cfg(target_arch = "x86_64")]
fn transpose_each(src: &[f32], rows: usize, cols: usize, shift: &[f32], dst: &mut [f32]) {
    for (s, d) in src
        .chunks_exact(rows * cols)
        .zip(dst.chunks_exact_mut(rows * cols))
    {
        crate::direct::transpose(s, rows, cols, shift, d);
    }
}

/// [`Conv2d`]'s forward through the direct AVX-512 kernel ([`crate::direct::correlate`]): per
/// block of images, the zero-padded input, no column matrix.
#[cfg(target_arch = "x86_64")]
fn direct_forward(g: &Geometry, x: &[f32], w: &[f32], bias: &[f32]) -> Vec<f32> {
    let (ohw, ckk, oc, (hp, wp)) = (g.ohw(), g.ckk(), g.oc, g.padded());
    let mut by_tap = vec![0f32; ckk * oc];
    transpose_each(w, oc, ckk, &[], &mut by_tap);
    let taps: Vec<usize> = g
        .kernel_rows()
        .into_iter()
        .flat_map(|row| (0..g.k).map(move |kj| row + kj))
        .collect();
    let bk = g.block(FORWARD_COLUMNS);
    let mut out = crate::cpu::reused(g.n * oc * ohw);
    out.par_chunks_mut(bk * oc * ohw)
        .enumerate()
        .for_each(|(i, out)| {
            let imgs = out.len() / (oc * ohw);
            let x = &x[i * bk * g.c * g.h * g.w..][..imgs * g.c * g.h * g.w];
            with_scratch(imgs * g.c * hp * wp, imgs * ohw * oc, |padded, by_pixel| {
                g.pad(x, imgs, padded);
                let corners = g.corners(imgs);
                crate::direct::correlate(padded, &corners, &taps, &by_tap, oc, by_pixel);
                transpose_each(by_pixel, ohw, oc, bias, out);
            });
        });
    out
}

/// [`KernelGrad`] through the direct AVX-512 kernel ([`crate::direct::kernel_grad`]): per
/// block of images, the zero-padded input and the gradient as `[pixel][oc]`, no column matrix.
#[cfg(target_arch = "x86_64")]
fn direct_kernel_grad(g: &Geometry, x: &[f32], grad: &[f32]) -> Vec<f32> {
    let (ohw, ckk, oc, c, (hp, wp)) = (g.ohw(), g.ckk(), g.oc, g.c, g.padded());
    let bk = g.block(DIRECT_COLUMNS);
    let blocks = g.n.div_ceil(bk);
    let rows = g.kernel_rows();
    let partial = |i: usize| {
        let imgs = bk.min(g.n - i * bk);
        let x = &x[i * bk * c * g.h * g.w..][..imgs * c * g.h * g.w];
        let grad = &grad[i * bk * oc * ohw..][..imgs * oc * ohw];
        with_scratch(imgs * c * hp * wp, imgs * ohw * oc, |padded, by_pixel| {
            g.pad(x, imgs, padded);
            transpose_each(grad, oc, ohw, &[], by_pixel);
            let corners = g.corners(imgs);
            let patches = crate::direct::Patches {
                x: padded,
                offsets: &corners,
                rows: &rows,
                k: g.k,
            };
            // [kk][o], then the bias gradient.
            let mut by_tap = vec![0f32; ckk * oc + oc];
            crate::direct::kernel_grad(&patches, by_pixel, oc, &mut by_tap[..ckk * oc]);
            for (i, plane) in grad.chunks_exact(ohw).enumerate() {
                by_tap[ckk * oc + i % oc] += plane.iter().sum::<f32>();
            }
            by_tap
        })
    };
    // Summed in block order, as the im2col path: deterministic for the same threads.
    let partials: Vec<Vec<f32>> = (0..blocks).into_par_iter().map(partial).collect();
    let mut by_tap = vec![0f32; ckk * oc + oc];
    for p in partials {
        by_tap.iter_mut().zip(&p).for_each(|(a, b)| *a += b);
    }
    let mut gw = vec![0f32; oc * ckk + oc];
    transpose_each(&by_tap[..ckk * oc], ckk, oc, &[], &mut gw[..oc * ckk]);
    gw[oc * ckk..].copy_from_slice(&by_tap[ckk * oc..]);
    gw
}

/// One stride phase of [`direct_input_grad`].
#[cfg(target_arch = "x86_64")]
struct Phase {
    /// Offsets of the taps `(o, a, b)` in a padded image of output gradients.
    taps: Vec<usize>,
    /// The kernel as `[tap][input channel]`.
    m: Vec<f32>,
    /// The input pixels `(y, x)` of the phase.
    pixels: Vec<(usize, usize)>,
}

/// [`InputGrad`] through the direct AVX-512 kernel ([`crate::direct::correlate`]), as a
/// correlation of the output gradient, one stride phase at a time.
///
/// Input pixel `y` gets its gradient from kernel rows `ki ≡ y + pad (mod s)` only: with
/// `ki = ki0 + a·s` and `Y = (y + pad − ki0)/s`, from output row `oy = Y − a`. So each phase
/// `(ki0, kj0)` of the input is a stride-1 correlation of the zero-padded output gradient with
/// the taps `(o, a, b)` of the kernel `W[o][·][ki0 + a·s][kj0 + b·s]`, vectorised over the
/// input channels. No column matrix and no scattered `+=`: every input pixel is written once.
#[cfg(target_arch = "x86_64")]
fn direct_input_grad(g: &Geometry, grad: &[f32], w: &[f32]) -> Vec<f32> {
    let (c, oc, k, s, p, hw) = (g.c, g.oc, g.k, g.stride, g.padding, g.h * g.w);
    // Taps per axis at most; the gradient is padded by `span − 1` before and `span` after, so
    // that `oy = Y − a` from −(span − 1) to past the last row reads zeros.
    let span = k.div_ceil(s);
    let (hg, wg) = (g.oh + 2 * span - 1, g.ow + 2 * span - 1);
    let plane = hg * wg;
    // Per phase: the taps (offsets into a padded image of gradients) and the kernel as
    // [tap][c], and the input pixels of the phase as (y, x).
    let phases: Vec<Phase> = (0..s)
        .flat_map(|ki0| (0..s).map(move |kj0| (ki0, kj0)))
        .map(|(ki0, kj0)| {
            let (rows, cols) = ((ki0..k).step_by(s).count(), (kj0..k).step_by(s).count());
            let mut taps = Vec::new();
            let mut m = Vec::new();
            for o in 0..oc {
                for a in 0..rows {
                    for b in 0..cols {
                        taps.push(o * plane + (span - 1 - a) * wg + (span - 1 - b));
                        let (ki, kj) = (ki0 + a * s, kj0 + b * s);
                        m.extend((0..c).map(|ci| w[((o * c + ci) * k + ki) * k + kj]));
                    }
                }
            }
            let pixels = (0..g.h)
                .filter(|y| (y + p) % s == ki0)
                .flat_map(|y| {
                    (0..g.w)
                        .filter(move |x| (x + p) % s == kj0)
                        .map(move |x| (y, x))
                })
                .collect();
            Phase { taps, m, pixels }
        })
        .collect();
    let most = phases.iter().map(|ph| ph.pixels.len()).max().unwrap_or(0);
    let bk = g.block(DIRECT_COLUMNS);
    let mut gx = crate::cpu::reused(g.n * c * hw);
    gx.par_chunks_mut(bk * c * hw)
        .enumerate()
        .for_each(|(i, gx)| {
            let imgs = gx.len() / (c * hw);
            let grad = &grad[i * bk * oc * g.ohw()..][..imgs * oc * g.ohw()];
            with_scratch(imgs * oc * plane, imgs * most * c, |padded, by_pixel| {
                pad_planes(grad, (g.oh, g.ow), (span - 1, span - 1), (hg, wg), padded);
                for Phase { taps, m, pixels } in phases.iter().filter(|ph| !ph.pixels.is_empty()) {
                    let at = |b: usize, &(y, x): &(usize, usize)| {
                        b * oc * plane + (y + p) / s * wg + (x + p) / s
                    };
                    let offsets: Vec<usize> = (0..imgs)
                        .flat_map(|b| pixels.iter().map(move |px| at(b, px)))
                        .collect();
                    let out = &mut by_pixel[..offsets.len() * c];
                    crate::direct::correlate(padded, &offsets, taps, m, c, out);
                    for (b, image) in out.chunks_exact(pixels.len() * c).enumerate() {
                        let dst = &mut gx[b * c * hw..][..c * hw];
                        for (&(y, x), channels) in pixels.iter().zip(image.chunks_exact(c)) {
                            for (ci, v) in channels.iter().enumerate() {
                                dst[ci * hw + y * g.w + x] = *v;
                            }
                        }
                    }
                }
            })
        });
    gx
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
        Ok((CpuStorage::F32(input_grad(&g, grad, w)), shape))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn max_rel(a: &Tensor, b: &Tensor) -> f32 {
        let (a, b) = (
            a.flatten_all()
                .and_then(|t| t.to_vec1::<f32>())
                .unwrap_or_default(),
            b.flatten_all()
                .and_then(|t| t.to_vec1::<f32>())
                .unwrap_or_default(),
        );
        assert_eq!(a.len(), b.len());
        let scale = b.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-6);
        a.iter()
            .zip(&b)
            .fold(0f32, |m, (x, y)| m.max((x - y).abs() / scale))
    }

    /// Forward and both gradients against candle's own conv2d, on the policy's layer shapes
    /// and on odd ones.
    #[test]
    fn matches_candle_forward_and_gradients() -> Result<()> {
        let dev = Device::Cpu;
        let cases = [
            // (n, c, h, oc, k, stride, padding)
            (3, 3, 96, 16, 8, 4, 2),
            (5, 16, 24, 32, 4, 2, 1),
            (4, 64, 6, 128, 4, 2, 1),
            (70, 128, 3, 128, 3, 1, 0),
            (2, 3, 11, 5, 3, 2, 1),
            (1, 2, 7, 3, 5, 1, 2),
            // Kernel columns that only ever read padding.
            (2, 1, 1, 2, 3, 1, 1),
            (3, 2, 5, 2, 4, 3, 2),
            // Odd shapes on the direct kernels (multiples of 16 channels): partial tiles of
            // kernel rows and of pixels, every tile shape.
            (3, 5, 9, 16, 3, 2, 1),
            (2, 3, 10, 48, 4, 1, 2),
            (4, 7, 13, 32, 8, 3, 3),
            (65, 2, 3, 64, 3, 1, 0),
            (1, 1, 4, 16, 4, 2, 0),
            (2, 3, 6, 96, 4, 2, 1),
            (3, 2, 7, 32, 3, 2, 2),
            // The direct input gradient (multiples of 16 input channels), also for kernels
            // the direct kernel gradient leaves to GEMM, and a stride above the kernel size.
            (3, 16, 7, 16, 3, 2, 1),
            (2, 32, 5, 16, 4, 3, 2),
            (2, 16, 10, 32, 8, 4, 2),
            (2, 16, 5, 16, 5, 2, 2),
            (2, 16, 9, 16, 3, 4, 0),
            (1, 16, 1, 16, 3, 1, 1),
        ];
        for (n, c, h, oc, k, stride, padding) in cases {
            let x = Var::rand(-1f32, 1.0, (n, c, h, h), &dev)?;
            let w = Var::rand(-0.5f32, 0.5, (oc, c, k, k), &dev)?;
            let b = Var::rand(-0.5f32, 0.5, oc, &dev)?;
            let reference = x
                .as_tensor()
                .conv2d(&w, padding, stride, 1, 1)?
                .broadcast_add(&b.reshape((1, oc, 1, 1))?)?;
            let ours = Conv2d {
                stride,
                padding,
                input_grad: true,
            }
            .apply(&x, &w, &b)?;
            assert!(
                max_rel(&ours, &reference) < 1e-4,
                "forward {n} {c} {h} {oc} {k}"
            );
            // A loss that weights every output differently.
            let r = Tensor::rand(-1f32, 1.0, reference.shape(), &dev)?;
            let g_ref = (reference * &r)?.sum_all()?.backward()?;
            let g_ours = (ours * &r)?.sum_all()?.backward()?;
            for (v, what) in [(&x, "input"), (&w, "kernel"), (&b, "bias")] {
                let (a, b) = (g_ours.get(v), g_ref.get(v));
                let (Some(a), Some(b)) = (a, b) else {
                    panic!("{what} gradient missing")
                };
                assert!(
                    max_rel(a, b) < 1e-4,
                    "{what} gradient {n} {c} {h} {oc} {k}: {}",
                    max_rel(a, b)
                );
            }
        }
        Ok(())
    }

    /// The kernel gradient sums its blocks in a fixed order: repeated runs agree to the bit.
    #[test]
    fn gradients_are_deterministic() -> Result<()> {
        let dev = Device::Cpu;
        let x = Var::rand(0f32, 1.0, (64, 16, 24, 24), &dev)?;
        let w = Var::rand(-0.5f32, 0.5, (32, 16, 4, 4), &dev)?;
        let b = Var::rand(-0.5f32, 0.5, 32, &dev)?;
        let op = Conv2d {
            stride: 2,
            padding: 1,
            input_grad: true,
        };
        let grad = || -> Result<Vec<f32>> {
            let g = op.apply(&x, &w, &b)?.sqr()?.sum_all()?.backward()?;
            g.get(&w)
                .map_or(Ok(Vec::new()), |t| t.flatten_all()?.to_vec1())
        };
        let first = grad()?;
        for _ in 0..5 {
            assert!(grad()? == first);
        }
        Ok(())
    }

    #[test]
    fn the_first_layer_skips_the_input_gradient() -> Result<()> {
        let dev = Device::Cpu;
        let x = Var::rand(0f32, 1.0, (2, 3, 16, 16), &dev)?;
        let w = Var::rand(-0.5f32, 0.5, (4, 3, 4, 4), &dev)?;
        let b = Var::rand(-0.5f32, 0.5, 4, &dev)?;
        let y = Conv2d {
            stride: 2,
            padding: 1,
            input_grad: false,
        }
        .apply(&x, &w, &b)?;
        let g = y.sum_all()?.backward()?;
        assert!(g.get(&x).is_none() && g.get(&w).is_some() && g.get(&b).is_some());
        Ok(())
    }
}
