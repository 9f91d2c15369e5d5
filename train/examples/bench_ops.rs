//! Per-op profile of a training step of the paper's network, candle's kernels against the fast
//! path, for BENCHMARKS.md: `cargo run --release -p qbc-train --example bench_ops -- [BATCH]`.
//! Each line: median milliseconds of 10 runs after 3 warm-up runs, and the GFLOP/s of the
//! GEMM work it does (2·m·n·k per product). The backward lines differentiate the plain sum of
//! the output (a weighted sum made candle's own backward of the product dominate).

use std::time::Instant;

use candle_core::{D, DType, Device, Tensor, Var};
use qbc_train::Kernels;
use qbc_train::conv::Conv2d;
use qbc_train::norm::InstanceNormRelu;

fn median_ms(mut f: impl FnMut() -> candle_core::Result<()>) -> candle_core::Result<f64> {
    let mut times = Vec::new();
    for i in 0..13 {
        let t = Instant::now();
        f()?;
        if i >= 3 {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}

fn line(what: &str, ms: f64, flop: f64) {
    let rate = if flop > 0.0 {
        format!("{:7.1} GFLOP/s", flop / ms / 1e6)
    } else {
        String::new()
    };
    println!("{what:<44} {ms:9.2} ms {rate}");
}

/// InstanceNorm written from tensor ops, as the policy does.
fn instance_norm(x: &Tensor) -> candle_core::Result<Tensor> {
    let (n, c, h, w) = x.dims4()?;
    let x = x.reshape((n, c, h * w))?;
    let centred = x.broadcast_sub(&x.mean_keepdim(D::Minus1)?)?;
    let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
    centred
        .broadcast_div(&(var + 1e-5)?.sqrt()?)?
        .reshape((n, c, h, w))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let batch: usize = std::env::args().nth(1).map_or(Ok(64), |s| s.parse())?;
    let dev = Device::Cpu;
    println!(
        "batch {batch}, {} rayon threads",
        rayon::current_num_threads()
    );
    // (c, h, oc, k, stride, padding) of conv1..conv5.
    let layers = [
        (3, 96, 16, 8, 4, 2),
        (16, 24, 32, 4, 2, 1),
        (32, 12, 64, 4, 2, 1),
        (64, 6, 128, 4, 2, 1),
        (128, 3, 128, 3, 1, 0),
    ];
    for (i, &(c, h, oc, k, stride, padding)) in layers.iter().enumerate() {
        let name = format!("conv{}", i + 1);
        let x = Var::rand(0f32, 1.0, (batch, c, h, h), &dev)?;
        let w = Var::rand(-0.1f32, 0.1, (oc, c, k, k), &dev)?;
        let b = Var::rand(-0.1f32, 0.1, oc, &dev)?;
        let oh = (h + 2 * padding - k) / stride + 1;
        let flop = 2.0 * (batch * oc * oh * oh * c * k * k) as f64;
        let y = x.conv2d(&w, padding, stride, 1, 1)?;
        let g = Tensor::rand(-1f32, 1.0, y.shape(), &dev)?;
        line(
            &format!("{name} forward, candle"),
            median_ms(|| x.conv2d(&w, padding, stride, 1, 1).map(|_| ()))?,
            flop,
        );
        line(
            &format!("{name} input gradient, candle (conv_transpose2d)"),
            median_ms(|| g.conv_transpose2d(&w, padding, 0, stride, 1).map(|_| ()))?,
            flop,
        );
        line(
            &format!("{name} forward + backward, candle"),
            median_ms(|| {
                x.conv2d(&w, padding, stride, 1, 1)?
                    .sum_all()?
                    .backward()
                    .map(|_| ())
            })?,
            3.0 * flop,
        );
        let op = Conv2d {
            stride,
            padding,
            input_grad: i > 0,
            kernels: Kernels::Auto,
        };
        line(
            &format!("{name} forward, fast"),
            median_ms(|| op.apply(&x, &w, &b).map(|_| ()))?,
            flop,
        );
        let passes = if i > 0 { 3.0 } else { 2.0 };
        line(
            &format!("{name} forward + backward, fast"),
            median_ms(|| op.apply(&x, &w, &b)?.sum_all()?.backward().map(|_| ()))?,
            passes * flop,
        );
        if i + 1 < layers.len() {
            let z = Var::rand(-1f32, 1.0, y.shape(), &dev)?;
            line(
                &format!("norm{} InstanceNorm + ReLU fwd + bwd (tensor ops)", i + 1),
                median_ms(|| instance_norm(&z)?.relu()?.sum_all()?.backward().map(|_| ()))?,
                0.0,
            );
            let (gamma, beta) = (
                Var::ones(oc, DType::F32, &dev)?,
                Var::zeros(oc, DType::F32, &dev)?,
            );
            let fused = InstanceNormRelu { eps: 1e-5 };
            line(
                &format!("norm{} InstanceNorm + ReLU fwd + bwd, fused", i + 1),
                median_ms(|| {
                    fused
                        .apply(&z, &gamma, &beta)?
                        .sum_all()?
                        .backward()
                        .map(|_| ())
                })?,
                0.0,
            );
        }
    }
    Ok(())
}
