//! The fast path of the convolutions, forward and both gradients, by job:
//! - `geometry`: the shape of a call ([`ConvSpec`], `Geometry`), im2col and col2im;
//! - `gemm`: im2col + one large GEMM per block of images, for every shape and CPU;
//! - `avx512` (x86-64 only): the direct AVX-512 kernels, where they cover the shape;
//! - `op`: one layer as a candle custom op ([`Conv2d`]); the policy's trunk (`trunk.rs`)
//!   calls the dispatch functions directly;
//! - `dispatch`: which of the two computes a call, from the resolved [`crate::Kernels`].
//!
//! Why our own kernels: candle 0.11's CPU backward of `conv2d` takes the input gradient through
//! `conv_transpose2d` and the kernel gradient through a convolution of transposed tensors,
//! both far from GEMM speed on this network, and it computes the input gradient of the first
//! layer although images are not parameters (BENCHMARKS.md has the profile).
//!
//! Blocks of images go to rayon's threads, each GEMM single-threaded, unless there are fewer
//! blocks than threads; partial sums are added in block order, so results do not depend on
//! which thread finished first.

#[cfg(target_arch = "x86_64")]
mod avx512;
mod dispatch;
mod gemm;
mod geometry;
mod op;
#[cfg(test)]
mod tests;

pub(crate) use dispatch::{forward, input_grad, kernel_grad};
pub use geometry::ConvSpec;
pub(crate) use geometry::Geometry;
pub use op::Conv2d;
