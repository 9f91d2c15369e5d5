//! The training loop, in the algorithm's order: split the episodes, initialise (or resume),
//! then per epoch shuffle from the seed, take Adam steps on `L_q`, measure the held-out NLL
//! and save a checkpoint ([`crate::checkpoint`]).

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use serde::Serialize;

use qbc_schemas::{Dataset, Progress};

use crate::adam::{Adam, AdamConfig};
use crate::checkpoint::{self, RunConfig};
use crate::data::Frames;
use crate::error::{Error, Result};
use crate::metrics::{Curves, EpochMetrics, StepMetrics};
use crate::options::TrainOptions;
use crate::policy::{Policy, init_weights};
use crate::q_log::{q_loss, rho};

/// What [`train`] did.
#[derive(Debug, Clone, Serialize)]
pub struct TrainReport {
    /// The run folder.
    pub run: String,
    /// Every epoch's metrics, resumed ones included.
    pub metrics: Vec<EpochMetrics>,
    /// Test NLL of the initial weights (fresh runs only), the start the epochs are measured from.
    pub initial_test_nll: Option<f64>,
    /// Bytes the decoded frames took.
    pub frame_bytes: u64,
}

/// Splits the episodes into (train, test): the named ones, or a seeded random fraction
/// (at least one held out when there are two or more).
pub fn split(episodes: u64, o: &TrainOptions) -> Result<(Vec<u64>, Vec<u64>)> {
    let all: Vec<u64> = (0..episodes).collect();
    let mut test = match &o.test_episodes {
        Some(named) => {
            if let Some(bad) = named.iter().find(|e| **e >= episodes) {
                return Err(Error::Options(format!(
                    "--test-episodes names episode {bad}, the dataset has {episodes}"
                )));
            }
            named.clone()
        }
        None => {
            let n = ((episodes as f64 * o.test_fraction).round() as u64)
                .max(u64::from(episodes >= 2 && o.test_fraction > 0.0));
            let mut shuffled = all.clone();
            shuffled.shuffle(&mut StdRng::seed_from_u64(o.seed));
            shuffled.truncate(n as usize);
            shuffled
        }
    };
    test.sort();
    test.dedup();
    let train: Vec<u64> = all.into_iter().filter(|e| !test.contains(e)).collect();
    if train.is_empty() {
        return Err(Error::Options("no episode left to train on".into()));
    }
    Ok((train, test))
}

/// The policy being trained, its variables and their optimiser.
struct Learner {
    vm: VarMap,
    policy: Policy,
    adam: Adam,
}

impl Learner {
    fn new(o: &TrainOptions) -> Result<Learner> {
        let vm = VarMap::new();
        let policy = Policy::new(
            &o.policy,
            VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu),
        )?;
        let mut vars: Vec<(String, Var)> = vm
            .data()
            .lock()
            .map_err(|_| Error::Options("variable map poisoned".into()))?
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let adam = Adam::new(vars, AdamConfig::with_lr(o.lr))?;
        Ok(Learner { vm, policy, adam })
    }
}

/// The sums an epoch's metrics are made of.
#[derive(Default)]
struct Sums {
    loss: f64,
    nll: f64,
    rho: f64,
    frames: usize,
}

/// The sum of a tensor's elements as f64.
fn total(t: &Tensor) -> Result<f64> {
    Ok(t.detach()
        .to_dtype(DType::F64)?
        .sum_all()?
        .to_scalar::<f64>()?)
}

/// `−mean logp` over `idx`, in batches.
fn nll(policy: &Policy, frames: &Frames, idx: &[usize], batch: usize, dev: &Device) -> Result<f64> {
    let mut sum = 0.0;
    for chunk in idx.chunks(batch.max(1)) {
        let (x, a) = frames.batch(chunk, dev)?;
        sum -= total(&policy.forward(&x)?.log_prob(&a)?)?;
    }
    Ok(sum / idx.len().max(1) as f64)
}

/// Where an epoch reports to: its progress bar and the learning curves.
struct Watchers<'a> {
    progress: &'a dyn Progress,
    curves: &'a dyn Curves,
}

/// One pass over the training frames `order` in batches: an Adam step on `L_q` each, epoch
/// `n` of the run in `dir`, after `steps_before` steps. The next batch is assembled on another
/// thread while the current step runs. `stop` ends the epoch after the current step: `None`.
/// A loss that is not finite ends it with [`Error::Diverged`].
fn epoch(
    learner: &mut Learner,
    frames: &Frames,
    (dir, order, n, steps_before): (&Path, &[usize], usize, u64),
    o: &TrainOptions,
    watch: &Watchers,
    stop: &AtomicBool,
) -> Result<Option<Sums>> {
    let dev = Device::Cpu;
    let mut sums = Sums::default();
    std::thread::scope(|scope| {
        // One batch ahead: enough to hide the assembly, and bounded memory.
        let (send, batches) = std::sync::mpsc::sync_channel(1);
        scope.spawn(move || {
            for chunk in order.chunks(o.batch_size) {
                if send.send(frames.batch(chunk, &dev)).is_err() {
                    break;
                }
            }
        });
        for batch in batches {
            if stop.load(Ordering::Relaxed) {
                return Ok(None);
            }
            let (x, a) = batch?;
            let logp = learner.policy.forward(&x)?.log_prob(&a)?;
            let loss = q_loss(&logp, o.q)?;
            learner.adam.step(&loss.backward()?)?;
            let b = x.dim(0)?;
            let step = StepMetrics {
                epoch: n,
                step: steps_before + 1 + (sums.frames / o.batch_size) as u64,
                loss: loss.to_dtype(DType::F64)?.to_scalar::<f64>()?,
                nll: -total(&logp)? / b as f64,
                mean_rho: total(&rho(&logp.detach(), o.q)?)? / b as f64,
            };
            if !(step.loss.is_finite() && step.nll.is_finite()) {
                let what = format!("the q-log loss is {} at step {}", step.loss, step.step);
                return Err(diverged(dir, n, &what));
            }
            sums.loss += step.loss * b as f64;
            sums.nll += step.nll * b as f64;
            sums.rho += step.mean_rho * b as f64;
            sums.frames += b;
            watch.progress.advance(1);
            watch.curves.step(&step);
        }
        Ok(Some(()))
    })
    .map(|done| done.map(|()| sums))
}

/// [`Error::Diverged`] in epoch `n` of the run in `dir`: `what` went non-finite.
fn diverged(dir: &Path, n: usize, what: &str) -> Error {
    let kept = match n {
        1 => "no epoch is complete".to_string(),
        _ => format!("the run keeps epoch {}", n - 1),
    };
    Error::Diverged {
        run: dir.into(),
        message: format!("{what} in epoch {n}; {kept} (train anew with a smaller --lr)"),
    }
}

/// Trains a policy on `ds` into the run folder `dir`: a fresh run, or with
/// [`TrainOptions::resume`] the continuation of the run in `dir` from its last complete epoch
/// (same options required). `progress` shows each epoch's steps, `curves` hears every step's
/// and epoch's numbers. `stop` ends training after the current step with
/// [`Error::Interrupted`]; the last complete epoch is kept.
pub fn train(
    ds: &Dataset,
    dir: &Path,
    o: &TrainOptions,
    progress: &dyn Progress,
    curves: &dyn Curves,
    stop: &AtomicBool,
) -> Result<TrainReport> {
    o.validate()?;
    o.policy.check_dataset(ds)?;
    let (train_eps, test_eps) = split(ds.info.total_episodes, o)?;
    let train_frames: u64 = ds
        .episodes
        .iter()
        .filter(|e| train_eps.contains(&e.episode_index))
        .map(|e| e.length)
        .sum();
    if o.batch_size as u64 > train_frames {
        return Err(Error::Options(format!(
            "--batch-size {} is larger than the {train_frames} training frames of {}",
            o.batch_size,
            ds.root.display()
        )));
    }
    let mut learner = Learner::new(o)?;
    let config = RunConfig::new(ds, o, &train_eps, &test_eps);
    let mut metrics = if o.resume && checkpoint::has_epochs(dir) {
        checkpoint::resume(dir, &config, &learner.vm, &mut learner.adam)?
    } else {
        init_weights(&learner.vm, o.seed)?;
        checkpoint::start(dir, &config)?;
        Vec::new()
    };
    let frames = Frames::load(ds, o.max_memory)?;
    let index_of = |eps: &[u64]| -> Vec<usize> {
        (0..frames.len())
            .filter(|i| eps.contains(&frames.episodes[*i]))
            .collect()
    };
    let (train_idx, test_idx) = (index_of(&train_eps), index_of(&test_eps));
    let test_nll = |policy: &Policy| -> Result<Option<f64>> {
        match test_idx.is_empty() {
            true => Ok(None),
            false => nll(policy, &frames, &test_idx, o.batch_size, &Device::Cpu).map(Some),
        }
    };
    let initial_test_nll = match metrics.is_empty() {
        true => test_nll(&learner.policy)?,
        false => None,
    };
    for m in &metrics {
        curves.epoch(m);
    }
    let steps_per_epoch = train_idx.len().div_ceil(o.batch_size) as u64;
    let watch = Watchers { progress, curves };
    for n in metrics.len() + 1..=o.epochs {
        let start = Instant::now();
        let mut order = train_idx.clone();
        // Each epoch's shuffle depends only on (seed, epoch), so a resumed run repeats it.
        order.shuffle(&mut StdRng::seed_from_u64(
            o.seed.wrapping_mul(1_000_003).wrapping_add(n as u64),
        ));
        progress.start(&format!("epoch {n}"), steps_per_epoch, "steps");
        let steps_before = (n as u64 - 1) * steps_per_epoch;
        let at = (dir, order.as_slice(), n, steps_before);
        let Some(sums) = epoch(&mut learner, &frames, at, o, &watch, stop)? else {
            return Err(Error::Interrupted { run: dir.into() });
        };
        let per_frame = |v: f64| v / sums.frames.max(1) as f64;
        let m = EpochMetrics {
            epoch: n,
            train_loss: per_frame(sums.loss),
            train_nll: per_frame(sums.nll),
            test_nll: test_nll(&learner.policy)?,
            mean_rho: per_frame(sums.rho),
            seconds: start.elapsed().as_secs_f64(),
        };
        // The last step's update is not in any loss seen: weights it made non-finite, or a
        // held-out NLL that overflowed, would be saved as this epoch.
        for v in learner.vm.all_vars() {
            if !total(v.as_tensor())?.is_finite() {
                return Err(diverged(dir, n, "the weights are not finite at the end"));
            }
        }
        if m.test_nll.is_some_and(|t| !t.is_finite()) {
            return Err(diverged(
                dir,
                n,
                "the held-out NLL is not finite at the end",
            ));
        }
        metrics.push(m);
        checkpoint::save_epoch(dir, &learner.vm, &learner.adam, &metrics, o.q)?;
        curves.epoch(&m);
        progress.finish(&m.to_string());
    }
    Ok(TrainReport {
        run: dir.display().to_string(),
        metrics,
        initial_test_nll,
        frame_bytes: frames.images.len() as u64,
    })
}
