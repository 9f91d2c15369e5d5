//! Which path computes a convolution call: the direct AVX-512 kernels where the kernel set
//! allows them and they cover (and pay for) the shape, else im2col + GEMM.

#[cfg(target_arch = "x86_64")]
use super::avx512;
use super::gemm;
use super::geometry::Geometry;
use crate::kernels::ConvPath;

/// The convolution of `x` `[n, c, h, w]` with `w` `[oc, c, k, k]` plus `bias`, `[n, oc, oh,
/// ow]`: the direct kernel where `path` allows it and it covers the shape, else im2col + GEMM.
pub(crate) fn forward(
    path: ConvPath,
    g: &Geometry,
    x: &[f32],
    w: &[f32],
    bias: &[f32],
) -> Vec<f32> {
    match path {
        #[cfg(target_arch = "x86_64")]
        ConvPath::Direct { min_pixels }
            if avx512::correlates(g.oc) && g.n * g.ohw() >= min_pixels =>
        {
            avx512::forward(g, x, w, bias)
        }
        _ => gemm::forward(g, x, w, bias),
    }
}

/// `[gW | g_bias]` for input `x` and output gradient `grad`, the kernel gradient summed over
/// the images and the bias gradient: the direct kernel where `path` allows it and it covers
/// the shape, else im2col + GEMM.
pub(crate) fn kernel_grad(path: ConvPath, g: &Geometry, x: &[f32], grad: &[f32]) -> Vec<f32> {
    match path {
        #[cfg(target_arch = "x86_64")]
        ConvPath::Direct { .. } if avx512::supports(g.k, g.oc) => avx512::kernel_grad(g, x, grad),
        _ => gemm::kernel_grad(g, x, grad),
    }
}

/// The gradient of the input `[n, c, h, w]` from the output gradient `grad` and the kernel
/// `w`: the direct kernel where `path` allows it and it pays, else GEMM + col2im.
pub(crate) fn input_grad(path: ConvPath, g: &Geometry, grad: &[f32], w: &[f32]) -> Vec<f32> {
    match path {
        #[cfg(target_arch = "x86_64")]
        ConvPath::Direct { min_pixels }
            if avx512::correlates(g.c) && g.n * g.h * g.w >= min_pixels && g.phases_pay() =>
        {
            avx512::input_grad(g, grad, w)
        }
        _ => gemm::input_grad(g, grad, w),
    }
}
