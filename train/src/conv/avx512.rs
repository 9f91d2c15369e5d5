//! The convolutions on the direct AVX-512 kernels of [`kernels`]: the forward and the input
//! gradient as correlations read straight from zero-padded planes (no column matrix, which is
//! four times the input for conv1), the kernel gradient with its sums in registers. Every
//! function here needs AVX-512F; [`crate::Kernels`] decides at run time whether they run.

pub(crate) mod kernels;

use rayon::prelude::*;

use crate::conv::gemm::FORWARD_COLUMNS;
use crate::conv::geometry::{Geometry, pad_planes};
use crate::cpu::with_scratch;

pub(crate) use kernels::{correlates, supports};

/// Output pixels per block of the direct kernel gradient: its padded input and gradient stay
/// in the 2 MiB L2 cache while every tile streams over them.
const DIRECT_COLUMNS: usize = 2048;

impl Geometry {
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

    /// Whether the phase-wise input gradient ([`input_grad`]) does at most twice the
    /// products it needs: every input pixel of a phase takes every tap of the phase, including
    /// those that fall outside the output (a 1×1 output, as conv5's, wastes 8 in 9).
    pub(crate) fn phases_pay(&self) -> bool {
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
}

/// `dst[i][b][a] = src[i][a][b] + shift[b]` for each `[rows][cols]` matrix `i` of `src` (no
/// shift when `shift` is empty), by [`kernels::transpose`]: between the `[channel][pixel]`
/// planes of candle's tensors and the `[pixel][channel]` rows of the direct kernels, with the
/// bias added on the way.
fn transpose_each(src: &[f32], rows: usize, cols: usize, shift: &[f32], dst: &mut [f32]) {
    for (s, d) in src
        .chunks_exact(rows * cols)
        .zip(dst.chunks_exact_mut(rows * cols))
    {
        kernels::transpose(s, rows, cols, shift, d);
    }
}

/// The convolution forward through the direct AVX-512 kernel ([`kernels::correlate`]): per
/// block of images, the zero-padded input, no column matrix.
pub(crate) fn forward(g: &Geometry, x: &[f32], w: &[f32], bias: &[f32]) -> Vec<f32> {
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
                kernels::correlate(padded, &corners, &taps, &by_tap, oc, by_pixel);
                transpose_each(by_pixel, ohw, oc, bias, out);
            });
        });
    out
}

/// The kernel gradient through the direct AVX-512 kernel ([`kernels::kernel_grad`]): per
/// block of images, the zero-padded input and the gradient as `[pixel][oc]`, no column matrix.
pub(crate) fn kernel_grad(g: &Geometry, x: &[f32], grad: &[f32]) -> Vec<f32> {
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
            let patches = kernels::Patches {
                x: padded,
                offsets: &corners,
                rows: &rows,
                k: g.k,
            };
            // [kk][o], then the bias gradient.
            let mut by_tap = vec![0f32; ckk * oc + oc];
            kernels::kernel_grad(&patches, by_pixel, oc, &mut by_tap[..ckk * oc]);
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

/// One stride phase of [`input_grad`].
struct Phase {
    /// Offsets of the taps `(o, a, b)` in a padded image of output gradients.
    taps: Vec<usize>,
    /// The kernel as `[tap][input channel]`.
    m: Vec<f32>,
    /// The input pixels `(y, x)` of the phase.
    pixels: Vec<(usize, usize)>,
}

/// The input gradient through the direct AVX-512 kernel ([`kernels::correlate`]), as a
/// correlation of the output gradient, one stride phase at a time.
///
/// Input pixel `y` gets its gradient from kernel rows `ki ≡ y + pad (mod s)` only: with
/// `ki = ki0 + a·s` and `Y = (y + pad − ki0)/s`, from output row `oy = Y − a`. So each phase
/// `(ki0, kj0)` of the input is a stride-1 correlation of the zero-padded output gradient with
/// the taps `(o, a, b)` of the kernel `W[o][·][ki0 + a·s][kj0 + b·s]`, vectorised over the
/// input channels. No column matrix and no scattered `+=`: every input pixel is written once.
pub(crate) fn input_grad(g: &Geometry, grad: &[f32], w: &[f32]) -> Vec<f32> {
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
                    kernels::correlate(padded, &offsets, taps, m, c, out);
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
