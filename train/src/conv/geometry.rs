//! The shape of one convolution call, and the im2col/col2im copies of the GEMM path.

use candle_core::Result;
use serde::{Deserialize, Serialize};

/// One convolution: output channels, kernel, stride, padding.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ConvSpec {
    /// Output channels.
    pub out: usize,
    /// Square kernel size.
    pub kernel: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding.
    pub padding: usize,
}

/// Geometry of one convolution call.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Geometry {
    pub(crate) n: usize,
    pub(crate) c: usize,
    pub(crate) h: usize,
    pub(crate) w: usize,
    pub(crate) oc: usize,
    pub(crate) k: usize,
    pub(crate) stride: usize,
    pub(crate) padding: usize,
    pub(crate) oh: usize,
    pub(crate) ow: usize,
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
    pub(crate) fn ckk(&self) -> usize {
        self.c * self.k * self.k
    }

    /// Output pixels per image.
    pub(crate) fn ohw(&self) -> usize {
        self.oh * self.ow
    }

    /// Images per block: enough for about `columns` GEMM columns (output pixels of all its
    /// images), but at least one block per thread.
    pub(crate) fn block(&self, columns: usize) -> usize {
        let wide = columns.div_ceil(self.ohw());
        let per_thread = self.n.div_ceil(rayon::current_num_threads());
        wide.min(per_thread).max(1)
    }

    /// The output columns `ox` whose input column `ox·stride + kj − padding` is inside the
    /// image, as a range: the rest read the zero padding.
    pub(crate) fn valid(&self, kj: usize) -> std::ops::Range<usize> {
        let (s, shift) = (self.stride as isize, kj as isize - self.padding as isize);
        let lo = ((-shift).max(0) as usize).div_ceil(s as usize);
        let hi = ((self.w as isize - shift).max(0) as usize).div_ceil(s as usize);
        let hi = hi.min(self.ow);
        lo.min(hi)..hi
    }

    /// The input row of output row `oy` at kernel row `ki`, if inside the image.
    pub(crate) fn row(&self, oy: usize, ki: usize) -> Option<usize> {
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
    pub(crate) fn im2col(&self, x: &[f32], bk: usize, cols: &mut [f32]) {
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

    /// Adds the column gradients of a block back onto the image gradients (the transpose of
    /// [`Geometry::im2col`]).
    pub(crate) fn col2im(&self, cols: &[f32], bk: usize, gx: &mut [f32]) {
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
pub(crate) fn pad_planes(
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
