//! Training-step and inference timings of the paper's network in candle, on each kernel set
//! ([`Kernels`]), for BENCHMARKS.md:
//! `cargo run --release -p qbc-train --example bench_step -- [WARMUP] [STEPS] [SETS] [BATCHES]`,
//! SETS a comma list of kernel sets (`candle,auto` by default; `all` for every set this CPU
//! runs), BATCHES the training batch sizes, `512,64` by default.
//! Compare with `bench/train_torch.py` (same network, same batches, same threads).

use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use qbc_train::{Adam, AdamConfig, Kernels, Policy, PolicyConfig, q_loss};

/// The median and the fastest of the timings: the median is what the benchmark reports; the
/// fastest helps to compare two builds on a machine shared with other tenants.
fn median(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[0])
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let warmup: usize = args.next().map_or(Ok(3), |s| s.parse())?;
    let steps: usize = args.next().map_or(Ok(5), |s| s.parse())?;
    let sets = args.next().unwrap_or_else(|| "candle,auto".into());
    let sets: Vec<Kernels> = match sets.as_str() {
        "all" => Kernels::ALL.into_iter().filter(|k| k.available()).collect(),
        list => list.split(',').map(str::parse).collect::<Result<_, _>>()?,
    };
    let batches = args.next().unwrap_or_else(|| "512,64".into());
    let batches: Vec<usize> = batches
        .split(',')
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    println!("threads: {}", rayon::current_num_threads());
    for kernels in sets {
        bench(kernels, warmup, steps, &batches)?;
    }
    Ok(())
}

/// The step, inference and latency timings of one kernel set.
fn bench(
    kernels: Kernels,
    warmup: usize,
    steps: usize,
    batches: &[usize],
) -> Result<(), Box<dyn std::error::Error>> {
    let label = format!("kernels {kernels}");
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let config = PolicyConfig {
        kernels,
        ..PolicyConfig::paper()
    };
    let policy = Policy::new(&config, VarBuilder::from_varmap(&vm, DType::F32, &dev))?;
    let vars = vm
        .data()
        .lock()
        .map_err(|_| "poisoned")?
        .iter()
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    let mut adam = Adam::new(vars, AdamConfig::with_lr(1e-5))?;
    for &batch in batches {
        let x = Tensor::rand(0f32, 1.0, (batch, 3, 96, 96), &dev)?;
        let a = Tensor::rand(-1f32, 1.0, (batch, 2), &dev)?;
        let mut times = Vec::new();
        for i in 0..warmup + steps {
            let t = Instant::now();
            let loss = q_loss(&policy.forward(&x)?.log_prob(&a)?, 0.8)?;
            adam.step(&loss.backward()?)?;
            if i >= warmup {
                times.push(t.elapsed().as_secs_f64());
            }
        }
        let (mid, best) = median(times);
        println!(
            "{label} train step, batch {batch}: {:.1} samples/s (median of {steps}; fastest {:.1})",
            batch as f64 / mid,
            batch as f64 / best
        );
    }
    let x = Tensor::rand(0f32, 1.0, (512, 3, 96, 96), &dev)?;
    let mut times = Vec::new();
    for i in 0..warmup + steps {
        let t = Instant::now();
        policy.forward(&x)?.mean.to_vec2::<f32>()?;
        if i >= warmup {
            times.push(t.elapsed().as_secs_f64());
        }
    }
    let (mid, best) = median(times);
    println!(
        "{label} inference, batch 512: {:.1} frames/s (fastest {:.1})",
        512.0 / mid,
        512.0 / best
    );
    let x = Tensor::rand(0f32, 1.0, (1, 3, 96, 96), &dev)?;
    let mut times = Vec::new();
    for i in 0..20 + 50 {
        let t = Instant::now();
        policy.forward(&x)?.mean.to_vec2::<f32>()?;
        if i >= 20 {
            times.push(t.elapsed().as_secs_f64());
        }
    }
    let (mid, best) = median(times);
    println!(
        "{label} latency, batch 1: {:.2} ms (fastest {:.2})",
        1e3 * mid,
        1e3 * best
    );
    Ok(())
}
