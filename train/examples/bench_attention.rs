//! VisualBackProp timings for BENCHMARKS.md: frames/s of each variant at batch 512 beside the
//! policy's forward pass alone, on the paper's network with random weights and frames:
//! `cargo run --release -p qbc-train --example bench_attention -- [REPEATS] [BATCH]`.

use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use qbc_train::attention::{Backprojection, Variant, attention_maps};
use qbc_train::{Policy, PolicyConfig};

/// The median of the timings.
fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let repeats: usize = args.next().map_or(Ok(5), |s| s.parse())?;
    let batch: usize = args.next().map_or(Ok(512), |s| s.parse())?;
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let policy = Policy::new(
        &PolicyConfig::paper(),
        VarBuilder::from_varmap(&vm, DType::F32, &dev),
    )?;
    let net = Backprojection::of(&policy)?;
    let bytes: Vec<u8> = (0..batch * 3 * 96 * 96)
        .map(|i| (i * 7919 % 251) as u8)
        .collect();
    let x = Tensor::from_vec(bytes, (batch, 3, 96, 96), &dev)?;
    println!(
        "threads: {}, batch {batch}, median of {repeats}",
        rayon::current_num_threads()
    );
    let time = |f: &dyn Fn() -> Result<(), Box<dyn std::error::Error>>| {
        let mut t = Vec::new();
        for _ in 0..repeats + 1 {
            let s = Instant::now();
            f()?;
            t.push(s.elapsed().as_secs_f64());
        }
        t.remove(0);
        Ok::<f64, Box<dyn std::error::Error>>(batch as f64 / median(t))
    };
    let forward = time(&|| {
        policy.forward(&x)?.mean.to_vec2::<f32>()?;
        Ok(())
    })?;
    println!("forward alone: {forward:.1} frames/s");
    for v in Variant::ALL {
        let rate = time(&|| {
            attention_maps(&policy, &net, &x, &[v])?;
            Ok(())
        })?;
        println!("{}: {rate:.1} frames/s (forward and map)", v.name());
    }
    let all = time(&|| {
        attention_maps(&policy, &net, &x, &Variant::ALL)?;
        Ok(())
    })?;
    println!("all four in one pass: {all:.1} frames/s");
    Ok(())
}
