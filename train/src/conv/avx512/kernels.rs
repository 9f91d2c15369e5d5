//! The direct AVX-512 kernels of the convolutions: no column matrix, sums in registers.
//! No crate offers these (the `gemm` crate multiplies matrices it is given), and each is a
//! few dozen lines.
//!
//! - [`kernel_grad`]: `gWᵀ[(row, kj)][o] = Σ_p x[offset(p) + row + kj] · g[p][o]`, where `p`
//!   runs over the output pixels of a block of images, `offset(p)` is the corner of its patch,
//!   and `row` is the offset of kernel row `(c, ki)` inside a patch. A tile holds `T` kernel
//!   rows × `K` taps × `V` vectors of 16 output channels in registers; each pixel loads `V`
//!   gradient vectors and broadcasts `T·K` input values. Why: through im2col the kernel
//!   gradient writes the column matrix (four times the input for conv1), `gemm` packs it once
//!   more, and only then multiplies, for a product whose result (`oc × c·k·k`) is tiny; that
//!   was the slowest part of the step (BENCHMARKS.md).
//! - [`correlate`]: `out[p][j] = Σ_t src[offset(p) + tap(t)] · m[t][j]`, a register tile of
//!   pixels × 16-lane channel vectors, taps in passes that keep the kernel slice in L1: the
//!   forward (read straight from the zero-padded input) and the phase-wise input gradient.
//! - [`transpose`]: AVX-512 gathers between the `[channel][pixel]` planes of candle's tensors
//!   and the `[pixel][channel]` rows of the kernels above, with a shift (the bias) added.
//!
//! Each is checked against AVX-512F at run time; the unsafe blocks are bounded by asserts that
//! are checked once per call.

use std::arch::x86_64::{__m512, _mm512_fmadd_ps, _mm512_loadu_ps, _mm512_set1_ps};
use std::arch::x86_64::{_mm512_add_ps, _mm512_i32gather_ps, _mm512_mullo_epi32};
use std::arch::x86_64::{
    _mm512_set1_epi32, _mm512_setr_epi32, _mm512_setzero_ps, _mm512_storeu_ps,
};

/// One block of images, laid out for [`kernel_grad`].
pub(crate) struct Patches<'a> {
    /// The images, zero-padded, image after image: `[img][c][h + 2·pad][w + 2·pad]`.
    pub x: &'a [f32],
    /// Per output pixel of the block (image by image, row by row), the offset in `x` of the
    /// top-left corner of its patch.
    pub offsets: &'a [usize],
    /// Per kernel row `(c, ki)`, in that order, its offset inside a patch.
    pub rows: &'a [usize],
    /// Taps per kernel row (the kernel width).
    pub k: usize,
}

/// How many 16-lane vectors of channels a tile holds: 4, 2 or 1, dividing `n`.
fn vectors(n: usize) -> Option<usize> {
    [4, 2, 1].into_iter().find(|v| n.is_multiple_of(16 * v))
}

/// The register tile for kernel width `k` and `oc` output channels: `(T, V)`, or `None` when
/// the direct kernel does not cover the shape (the caller falls back to im2col + GEMM).
fn tile_shape(k: usize, oc: usize) -> Option<(usize, usize)> {
    let v = vectors(oc)?;
    // About 24 of the 32 vector registers hold sums; the rest the gradients and a broadcast.
    match (k, v) {
        (8, _) => Some((3, 1)),
        (4, 1) => Some((6, 1)),
        (4, _) => Some((3, 2)),
        (3, 1) => Some((8, 1)),
        (3, 2) => Some((4, 2)),
        (3, _) => Some((2, 4)),
        _ => None,
    }
}

/// Whether [`kernel_grad`] runs here for kernel width `k` and `oc` output channels.
pub(crate) fn supports(k: usize, oc: usize) -> bool {
    tile_shape(k, oc).is_some() && std::arch::is_x86_feature_detected!("avx512f")
}

/// `gwt[(row·k + kj)·oc + o] = Σ_p x[offsets[p] + rows[row] + kj] · g[p·oc + o]`, with `g` the
/// block's output gradient as `[pixel][oc]`. Panics unless [`supports`]`(k, oc)` and the
/// slices fit each other.
pub(crate) fn kernel_grad(b: &Patches, g: &[f32], oc: usize, gwt: &mut [f32]) {
    let Some((t, v)) = tile_shape(b.k, oc) else {
        panic!("no direct kernel for k = {}, {oc} channels", b.k)
    };
    assert!(std::arch::is_x86_feature_detected!("avx512f"), "AVX-512F");
    assert_eq!(g.len(), b.offsets.len() * oc, "gradient size");
    assert_eq!(gwt.len(), b.rows.len() * b.k * oc, "kernel gradient size");
    if b.offsets.is_empty() || b.rows.is_empty() {
        gwt.fill(0.0);
        return;
    }
    let far = b.offsets.iter().max().copied().unwrap_or(0)
        + b.rows.iter().max().copied().unwrap_or(0)
        + b.k;
    assert!(far <= b.x.len(), "a patch reaches past the block");
    macro_rules! run {
        ($($k:literal, $t:literal, $v:literal);*) => {
            match (b.k, t, v) {
                // SAFETY: AVX-512F is present (asserted). Every input read is at
                // offsets[p] + rows[r] + kj < far ≤ x.len(); gradient reads are at
                // p·oc + o with o < oc, p < offsets.len(); stores are inside gwt (sizes
                // asserted above). Tiles past the last row re-read row 0 and are not stored.
                $(($k, $t, $v) => unsafe { tiles::<$k, $t, $v>(b, g, oc, gwt) },)*
                _ => unreachable!("tile_shape and this table agree"),
            }
        };
    }
    run!(8, 3, 1; 4, 6, 1; 4, 3, 2; 3, 8, 1; 3, 4, 2; 3, 2, 4);
}

/// All tiles of the kernel gradient: `T` kernel rows at a time, `16·V` channels at a time.
#[target_feature(enable = "avx512f")]
unsafe fn tiles<const K: usize, const T: usize, const V: usize>(
    b: &Patches,
    g: &[f32],
    oc: usize,
    gwt: &mut [f32],
) {
    for r0 in (0..b.rows.len()).step_by(T) {
        let live = T.min(b.rows.len() - r0);
        let rows: [usize; T] = std::array::from_fn(|i| b.rows[if i < live { r0 + i } else { 0 }]);
        for o0 in (0..oc).step_by(16 * V) {
            // SAFETY: as in `kernel_grad`.
            let acc = unsafe { tile::<K, T, V>(b.x.as_ptr(), b.offsets, rows, g.as_ptr(), oc, o0) };
            for (i, sums) in acc.iter().enumerate().take(live) {
                for (j, lanes) in sums.iter().enumerate() {
                    let at = ((r0 + i) * K + j) * oc + o0;
                    let out = &mut gwt[at..at + 16 * V];
                    for (chunk, s) in out.chunks_exact_mut(16).zip(lanes) {
                        // SAFETY: `chunk` is 16 floats.
                        unsafe { _mm512_storeu_ps(chunk.as_mut_ptr(), *s) }
                    }
                }
            }
        }
    }
}

/// One tile's sums over every pixel of the block, in registers.
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn tile<const K: usize, const T: usize, const V: usize>(
    x: *const f32,
    offsets: &[usize],
    rows: [usize; T],
    g: *const f32,
    oc: usize,
    o0: usize,
) -> [[[__m512; V]; K]; T] {
    let mut acc = [[[_mm512_setzero_ps(); V]; K]; T];
    for (p, &off) in offsets.iter().enumerate() {
        // SAFETY: pixel p < offsets.len() and channels o0 + 16·V ≤ oc lie inside the gradient
        // `[pixel][oc]` (`kernel_grad` asserts its size).
        let gp = unsafe { g.add(p * oc + o0) };
        // SAFETY: the 16·V floats from gp, inside the gradient as above.
        let gv: [__m512; V] = std::array::from_fn(|v| unsafe { _mm512_loadu_ps(gp.add(16 * v)) });
        for (t, sums) in acc.iter_mut().enumerate() {
            // SAFETY: offset + row + K ≤ the padded input's length (`kernel_grad` asserts the
            // farthest patch element is inside it).
            let xr = unsafe { x.add(off + rows[t]) };
            for (j, lanes) in sums.iter_mut().enumerate() {
                // SAFETY: j < K, inside the patch row as above.
                let xv = _mm512_set1_ps(unsafe { *xr.add(j) });
                for (s, gv) in lanes.iter_mut().zip(&gv) {
                    *s = _mm512_fmadd_ps(xv, *gv, *s);
                }
            }
        }
    }
    acc
}

/// The register tile of [`correlate`] for `n` output channels: `(P, V)` pixels × vectors.
fn pixel_tile(n: usize) -> Option<(usize, usize)> {
    // Each of the P pixels needs its own pointer: P stays within the general registers.
    let v = vectors(n)?;
    Some((if v == 4 { 6 } else { 12 }, v))
}

/// Whether [`correlate`] runs here for `n` output channels.
pub(crate) fn correlates(n: usize) -> bool {
    pixel_tile(n).is_some() && std::arch::is_x86_feature_detected!("avx512f")
}

/// `out[p·n + j] = Σ_t src[offsets[p] + taps[t]] · m[t·n + j]`: a convolution read straight
/// from its (padded) input, `taps` the offsets of the kernel's elements inside a patch and `m`
/// the kernel as `[tap][channel]`. Panics unless [`correlates`]`(n)` and the slices fit.
pub(crate) fn correlate(
    src: &[f32],
    offsets: &[usize],
    taps: &[usize],
    m: &[f32],
    n: usize,
    out: &mut [f32],
) {
    let Some((p, v)) = pixel_tile(n) else {
        panic!("no direct kernel for {n} channels")
    };
    assert!(std::arch::is_x86_feature_detected!("avx512f"), "AVX-512F");
    assert_eq!(m.len(), taps.len() * n, "kernel size");
    assert_eq!(out.len(), offsets.len() * n, "output size");
    if offsets.is_empty() {
        return;
    }
    // No taps (no input channel): every sum is 0, and no pixel pointer is formed, so the
    // bound below holds for every pointer the kernels make.
    if taps.is_empty() {
        out.fill(0.0);
        return;
    }
    let far = (offsets.iter().max().copied().unwrap_or(0))
        .checked_add(taps.iter().max().copied().unwrap_or(0))
        .expect("patch offsets overflow");
    assert!(far < src.len(), "a patch reaches past the input");
    match (p, v) {
        // SAFETY: AVX-512F is present (asserted); every input read is at
        // offsets[i] + taps[t] ≤ far < src.len(), kernel reads at t·n + j < m.len(), and
        // stores inside `out` (sizes asserted). Pixels past the end re-read pixel 0 and are
        // not stored.
        (6, 4) => unsafe { pixel_tiles::<6, 4>(src, offsets, taps, m, n, out) },
        // SAFETY: as above.
        (12, 2) => unsafe { pixel_tiles::<12, 2>(src, offsets, taps, m, n, out) },
        // SAFETY: as above.
        (12, 1) => unsafe { pixel_tiles::<12, 1>(src, offsets, taps, m, n, out) },
        _ => unreachable!("pixel_tile and this table agree"),
    }
}

/// Taps per pass of [`correlate`]: a pass streams its part of the kernel (`taps × 16·V`
/// floats, 32 KiB at 128 taps and 64 channels) once per tile of pixels, so it stays in the L1
/// cache; the sums go through `out` between passes.
const TAPS_PER_PASS: usize = 128;

/// All tiles of [`correlate`]: `P` pixels at a time, `16·V` channels at a time.
#[target_feature(enable = "avx512f")]
unsafe fn pixel_tiles<const P: usize, const V: usize>(
    src: &[f32],
    offsets: &[usize],
    taps: &[usize],
    m: &[f32],
    n: usize,
    out: &mut [f32],
) {
    let passes = taps.len().div_ceil(TAPS_PER_PASS).max(1);
    for pass in 0..passes {
        let hi = ((pass + 1) * TAPS_PER_PASS).min(taps.len());
        let lo = (pass * TAPS_PER_PASS).min(hi);
        let (taps, m) = (&taps[lo..hi], &m[lo * n..]);
        for p0 in (0..offsets.len()).step_by(P) {
            let live = P.min(offsets.len() - p0);
            let at: [usize; P] =
                std::array::from_fn(|i| offsets[if i < live { p0 + i } else { 0 }]);
            for j0 in (0..n).step_by(16 * V) {
                let mut acc = [[_mm512_setzero_ps(); V]; P];
                if pass > 0 {
                    for (i, lanes) in acc.iter_mut().enumerate().take(live) {
                        let sums = &out[(p0 + i) * n + j0..][..16 * V];
                        for (s, chunk) in lanes.iter_mut().zip(sums.chunks_exact(16)) {
                            // SAFETY: `chunk` is 16 floats.
                            *s = unsafe { _mm512_loadu_ps(chunk.as_ptr()) };
                        }
                    }
                }
                // SAFETY: as in `correlate`.
                unsafe {
                    pixel_tile_sums::<P, V>(src.as_ptr(), at, taps, m.as_ptr(), n, j0, &mut acc)
                };
                for (i, lanes) in acc.iter().enumerate().take(live) {
                    let dst = &mut out[(p0 + i) * n + j0..][..16 * V];
                    for (chunk, s) in dst.chunks_exact_mut(16).zip(lanes) {
                        // SAFETY: `chunk` is 16 floats.
                        unsafe { _mm512_storeu_ps(chunk.as_mut_ptr(), *s) }
                    }
                }
            }
        }
    }
}

/// One tile of [`correlate`]: adds the products of `taps` to the sums in registers.
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn pixel_tile_sums<const P: usize, const V: usize>(
    src: *const f32,
    at: [usize; P],
    taps: &[usize],
    m: *const f32,
    n: usize,
    j0: usize,
    acc: &mut [[__m512; V]; P],
) {
    // SAFETY: each at[i] is one of the offsets, and offset + tap < src.len() (asserted by
    // `correlate`), so the pointers and the reads below stay inside `src`.
    let pixels: [*const f32; P] = std::array::from_fn(|i| unsafe { src.add(at[i]) });
    let mut sums = *acc;
    for (t, &tap) in taps.iter().enumerate() {
        // SAFETY: t < taps.len() and j0 + 16·V ≤ n, inside the kernel (m.len() = taps·n,
        // asserted by `correlate`).
        let mp = unsafe { m.add(t * n + j0) };
        // SAFETY: the 16·V floats from mp, inside the kernel as above.
        let mv: [__m512; V] = std::array::from_fn(|v| unsafe { _mm512_loadu_ps(mp.add(16 * v)) });
        for (lanes, px) in sums.iter_mut().zip(&pixels) {
            // SAFETY: offset + tap < src.len(), as above.
            let xv = _mm512_set1_ps(unsafe { *px.add(tap) });
            for (s, mv) in lanes.iter_mut().zip(&mv) {
                *s = _mm512_fmadd_ps(xv, *mv, *s);
            }
        }
    }
    *acc = sums;
}

/// `dst[b·rows + a] = src[a·cols + b] + shift[b]` for a `[rows][cols]` matrix (no shift when
/// `shift` is empty): between the `[pixel][channel]` rows of the kernels above and candle's
/// `[channel][pixel]` planes. Each output run of 16 is one AVX-512 gather down a column, so
/// the writes are whole vectors. Panics unless AVX-512F is present and the sizes fit.
pub(crate) fn transpose(src: &[f32], rows: usize, cols: usize, shift: &[f32], dst: &mut [f32]) {
    assert!(std::arch::is_x86_feature_detected!("avx512f"), "AVX-512F");
    assert!(
        src.len() >= rows * cols && dst.len() >= rows * cols,
        "transpose sizes"
    );
    assert!(shift.is_empty() || shift.len() >= cols, "transpose shift");
    assert!(16 * cols <= i32::MAX as usize, "transpose stride");
    // SAFETY: AVX-512F is present; gathers read src[(a0 + i)·cols + b] with a0 + i < rows and
    // b < cols, stores write dst[b·rows + a0 ..][..16] with a0 + 16 ≤ rows (asserted sizes).
    unsafe { transpose_gathered(src, rows, cols, shift, dst) }
}

#[target_feature(enable = "avx512f")]
unsafe fn transpose_gathered(
    src: &[f32],
    rows: usize,
    cols: usize,
    shift: &[f32],
    dst: &mut [f32],
) {
    let down = _mm512_mullo_epi32(
        _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15),
        _mm512_set1_epi32(cols as i32),
    );
    let whole = rows / 16 * 16;
    for b in 0..cols {
        let add = shift.get(b).copied().unwrap_or(0.0);
        let line = &mut dst[b * rows..(b + 1) * rows];
        for a0 in (0..whole).step_by(16) {
            // SAFETY: as in `transpose`.
            let v = unsafe { _mm512_i32gather_ps::<4>(down, src.as_ptr().add(a0 * cols + b)) };
            let v = _mm512_add_ps(v, _mm512_set1_ps(add));
            // SAFETY: a0 + 16 ≤ whole ≤ rows = line.len().
            unsafe { _mm512_storeu_ps(line.as_mut_ptr().add(a0), v) };
        }
        for (a, d) in line.iter_mut().enumerate().skip(whole) {
            *d = src[a * cols + b] + add;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Whether this CPU lacks the kernels (the test then says so instead of passing silently).
    fn skipped(test: &str) -> bool {
        crate::kernels::sets_for_test(test, &[crate::Kernels::Avx512]).is_empty()
    }

    /// Against the definition, on a tiny block with a partial tile of rows.
    #[test]
    fn sums_match_the_definition() {
        if skipped("avx512::kernel_grad") {
            return;
        }
        let (k, oc) = (3, 16);
        assert!(supports(k, oc));
        let x: Vec<f32> = (0..200).map(|i| ((i * 37) % 11) as f32 - 5.0).collect();
        let offsets = [0, 7, 19, 33, 50];
        let rows = [0, 10, 20, 60, 80];
        let g: Vec<f32> = (0..offsets.len() * oc)
            .map(|i| ((i * 13) % 7) as f32 - 3.0)
            .collect();
        let mut gwt = vec![f32::NAN; rows.len() * k * oc];
        let b = Patches {
            x: &x,
            offsets: &offsets,
            rows: &rows,
            k,
        };
        kernel_grad(&b, &g, oc, &mut gwt);
        for (r, row) in rows.iter().enumerate() {
            for kj in 0..k {
                for o in 0..oc {
                    let want: f32 = offsets
                        .iter()
                        .enumerate()
                        .map(|(p, off)| x[off + row + kj] * g[p * oc + o])
                        .sum();
                    assert_eq!(
                        gwt[(r * k + kj) * oc + o],
                        want,
                        "row {r} tap {kj} channel {o}"
                    );
                }
            }
        }
    }

    /// Against the definition, with a partial tile of pixels and every tile shape.
    #[test]
    fn correlation_matches_the_definition() {
        if skipped("avx512::correlate") {
            return;
        }
        for n in [16, 32, 64] {
            assert!(correlates(n));
            let src: Vec<f32> = (0..300).map(|i| ((i * 37) % 11) as f32 - 5.0).collect();
            let offsets: Vec<usize> = (0..15).map(|i| (i * 17) % 200).collect();
            let taps = [0, 1, 2, 30, 31, 77, 99];
            let m: Vec<f32> = (0..taps.len() * n)
                .map(|i| ((i * 13) % 7) as f32 - 3.0)
                .collect();
            let mut out = vec![f32::NAN; offsets.len() * n];
            correlate(&src, &offsets, &taps, &m, n, &mut out);
            for (p, off) in offsets.iter().enumerate() {
                for j in 0..n {
                    let want: f32 = taps
                        .iter()
                        .enumerate()
                        .map(|(t, tap)| src[off + tap] * m[t * n + j])
                        .sum();
                    assert_eq!(out[p * n + j], want, "pixel {p} channel {j} of {n}");
                }
            }
        }
    }

    /// Against the plain transpose, with a partial run of 16 and a shift.
    #[test]
    fn transpose_matches_the_definition() {
        if skipped("avx512::transpose") {
            return;
        }
        for (rows, cols) in [(37, 5), (16, 16), (3, 40), (576, 16)] {
            let src: Vec<f32> = (0..rows * cols).map(|i| i as f32).collect();
            let shift: Vec<f32> = (0..cols).map(|b| 1000.0 * b as f32).collect();
            let mut dst = vec![f32::NAN; rows * cols];
            transpose(&src, rows, cols, &shift, &mut dst);
            for a in 0..rows {
                for b in 0..cols {
                    assert_eq!(dst[b * rows + a], src[a * cols + b] + shift[b]);
                }
            }
        }
    }
}
