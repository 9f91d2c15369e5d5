//! The convolutions of every kernel set against candle's own `conv2d`.

use candle_core::{Device, Result, Tensor, Var};

use super::Conv2d;
use crate::kernels::Kernels;

/// Our kernel sets that this CPU runs; the others are reported as skipped.
fn our_kernel_sets(test: &str) -> Vec<Kernels> {
    crate::kernels::sets_for_test(test, &[Kernels::Avx512, Kernels::Gemm])
}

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

/// Forward and both gradients of every kernel set against candle's own conv2d, on the policy's
/// layer shapes and on odd ones. `Avx512` takes the direct kernels on every shape they cover
/// (also below `DIRECT_MIN_PIXELS`), `Gemm` takes im2col + GEMM on all of them.
#[test]
fn matches_candle_forward_and_gradients() -> Result<()> {
    for kernels in our_kernel_sets("conv::matches_candle_forward_and_gradients") {
        matches_candle(kernels)?;
    }
    Ok(())
}

fn matches_candle(kernels: Kernels) -> Result<()> {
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
            kernels,
        }
        .apply(&x, &w, &b)?;
        assert!(
            max_rel(&ours, &reference) < 1e-4,
            "{kernels} forward {n} {c} {h} {oc} {k}"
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
                "{kernels} {what} gradient {n} {c} {h} {oc} {k}: {}",
                max_rel(a, b)
            );
        }
    }
    Ok(())
}

/// The kernel gradient sums its blocks in a fixed order: repeated runs agree to the bit, in
/// every kernel set.
#[test]
fn gradients_are_deterministic() -> Result<()> {
    let dev = Device::Cpu;
    let x = Var::rand(0f32, 1.0, (64, 16, 24, 24), &dev)?;
    let w = Var::rand(-0.5f32, 0.5, (32, 16, 4, 4), &dev)?;
    let b = Var::rand(-0.5f32, 0.5, 32, &dev)?;
    for kernels in our_kernel_sets("conv::gradients_are_deterministic") {
        let op = Conv2d {
            stride: 2,
            padding: 1,
            input_grad: true,
            kernels,
        };
        let grad = || -> Result<Vec<f32>> {
            let g = op.apply(&x, &w, &b)?.sqr()?.sum_all()?.backward()?;
            g.get(&w)
                .map_or(Ok(Vec::new()), |t| t.flatten_all()?.to_vec1())
        };
        let first = grad()?;
        for _ in 0..5 {
            assert!(grad()? == first, "{kernels}");
        }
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
        kernels: Kernels::Auto,
    }
    .apply(&x, &w, &b)?;
    let g = y.sum_all()?.backward()?;
    assert!(g.get(&x).is_none() && g.get(&w).is_some() && g.get(&b).is_some());
    Ok(())
}
