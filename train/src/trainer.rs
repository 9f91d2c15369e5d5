//! The training loop: split by episode, shuffle per epoch from the seed, Adam on `L_q`,
//! metrics and an atomic checkpoint after every epoch, and resume from the last one.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use qbc_schemas::Dataset;

use crate::adam::{Adam, AdamConfig};
use crate::data::Frames;
use crate::error::{Error, Result};
use crate::plot;
use crate::policy::{Policy, PolicyConfig};
use crate::q_log::{q_loss, rho};

/// `model.safetensors`: the weights, PyTorch `state_dict` names.
pub const MODEL: &str = "model.safetensors";
/// `config.json`: architecture and training options.
pub const CONFIG: &str = "config.json";
/// `metrics.csv`: one row per epoch.
pub const METRICS: &str = "metrics.csv";
/// `learning_curve.png`: the metrics plotted, redrawn after every epoch.
pub const LEARNING_CURVE: &str = "learning_curve.png";
const OPTIMIZER: &str = "optimizer.safetensors";
const STATE: &str = "state.json";

/// Training options; [`TrainOptions::default`] is the paper's setting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    /// Tsallis q (1 = ordinary behavioral cloning).
    pub q: f64,
    /// Adam learning rate.
    pub lr: f64,
    /// Frames per step.
    pub batch_size: usize,
    /// Passes over the training frames.
    pub epochs: usize,
    /// Seed of the split, the initial weights and the shuffles.
    pub seed: u64,
    /// Fraction of episodes held out (when `test_episodes` is not given).
    pub test_fraction: f64,
    /// Episodes held out.
    pub test_episodes: Option<Vec<u64>>,
    /// The network.
    pub policy: PolicyConfig,
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions {
            q: 0.8,
            lr: 1e-5,
            batch_size: 512,
            epochs: 100,
            seed: 0,
            test_fraction: 0.1,
            test_episodes: None,
            policy: PolicyConfig::paper(),
        }
    }
}

/// What `config.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    /// The options trained with.
    pub options: TrainOptions,
    /// The dataset folder.
    pub dataset: String,
    /// Frames and episodes of the dataset.
    pub dataset_frames: u64,
    /// Episodes of the dataset.
    pub dataset_episodes: u64,
    /// Names of the action components.
    pub action_names: Vec<String>,
    /// Episodes trained on.
    pub train_episodes: Vec<u64>,
    /// Episodes held out.
    pub test_episodes: Vec<u64>,
    /// qbc version that wrote the run.
    pub qbc_version: String,
    /// Git commit qbc was built from (empty when built outside a checkout).
    #[serde(default)]
    pub git_commit: String,
}

/// One epoch's numbers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpochMetrics {
    /// 1-based epoch.
    pub epoch: usize,
    /// Mean `L_q` over the epoch's steps.
    pub train_loss: f64,
    /// Mean `−logp` of the training frames seen.
    pub train_nll: f64,
    /// Mean `−logp` of the held-out frames after the epoch (the paper's score).
    pub test_nll: Option<f64>,
    /// Mean ρ of the training frames seen.
    pub mean_rho: f64,
    /// Wall time of the epoch.
    pub seconds: f64,
}

/// Hears about training progress; stages never print.
pub trait TrainProgress: Sync {
    /// An epoch of `steps` steps starts.
    fn epoch_start(&self, _epoch: usize, _steps: usize) {}
    /// A step finished.
    fn step(&self) {}
    /// An epoch finished and was saved.
    fn epoch_done(&self, _m: &EpochMetrics) {}
}

/// A [`TrainProgress`] that ignores everything.
pub struct Silent;
impl TrainProgress for Silent {}

/// What [`train`] did.
#[derive(Debug, Clone, Serialize)]
pub struct TrainReport {
    /// The run folder.
    pub run: String,
    /// Every epoch's metrics, resumed ones included.
    pub metrics: Vec<EpochMetrics>,
    /// Test NLL of the initial weights (fresh runs only), the start the epochs are measured from.
    pub initial_test_nll: Option<f64>,
    /// Stopped by the interrupt flag before the last epoch.
    pub interrupted: bool,
    /// Bytes the decoded frames took.
    pub frame_bytes: u64,
}

#[derive(Serialize, Deserialize)]
struct State {
    metrics: Vec<EpochMetrics>,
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

/// PyTorch's default initialisation from `seed`: conv and linear weights and biases uniform in
/// ±1/√fan_in, norm scales 1 and shifts 0. (candle's CPU initialisers cannot be seeded.)
pub(crate) fn init_weights(vm: &VarMap, seed: u64) -> Result<()> {
    let data = vm
        .data()
        .lock()
        .map_err(|_| Error::Options("variable map poisoned".into()))?;
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let mut rng = StdRng::seed_from_u64(seed ^ 0x5eed_1417);
    for name in names {
        let var = &data[name];
        let layer = name.rsplit_once('.').map_or(name.as_str(), |(l, _)| l);
        let is_norm = layer.contains("norm");
        let values: Vec<f32> = if is_norm {
            vec![if name.ends_with(".weight") { 1.0 } else { 0.0 }; var.elem_count()]
        } else {
            let weight = data
                .get(&format!("{layer}.weight"))
                .ok_or_else(|| Error::Options(format!("{name} without weight")))?;
            let fan_in: usize = weight.dims().iter().skip(1).product();
            let bound = 1.0 / (fan_in.max(1) as f32).sqrt();
            (0..var.elem_count())
                .map(|_| rng.random_range(-bound..bound))
                .collect()
        };
        var.set(&Tensor::from_vec(values, var.shape(), var.device())?)?;
    }
    Ok(())
}

/// Writes `path` under a temporary name with `write`, then renames it into place.
pub(crate) fn write_atomic(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let tmp = path.with_extension("tmp");
    write(&tmp)?;
    std::fs::rename(&tmp, path).map_err(Error::io(path))
}

fn write_metrics(run: &Path, metrics: &[EpochMetrics]) -> Result<()> {
    let mut csv = String::from("epoch,train_loss,train_nll,test_nll,mean_rho,seconds\n");
    for m in metrics {
        let test = m.test_nll.map_or(String::new(), |t| format!("{t:.6}"));
        csv.push_str(&format!(
            "{},{:.6},{:.6},{test},{:.6},{:.3}\n",
            m.epoch, m.train_loss, m.train_nll, m.mean_rho, m.seconds
        ));
    }
    write_atomic(&run.join(METRICS), |p| {
        std::fs::write(p, csv).map_err(Error::io(p))
    })?;
    let curve = learning_curve(metrics)?;
    write_atomic(&run.join(LEARNING_CURVE), |p| {
        std::fs::write(p, curve).map_err(Error::io(p))
    })
}

/// The learning curves as a PNG: losses per epoch on the left, mean ρ on the right.
pub fn learning_curve(metrics: &[EpochMetrics]) -> Result<Vec<u8>> {
    let series = |name: &str, color, y: &dyn Fn(&EpochMetrics) -> Option<f64>| plot::Series {
        name: name.into(),
        points: metrics
            .iter()
            .filter_map(|m| Some((m.epoch as f64, y(m)?)))
            .collect(),
        color,
    };
    let losses = plot::LineChart {
        title: "Learning curves".into(),
        x_label: "epoch".into(),
        y_label: "nats per frame".into(),
        series: vec![
            series("train loss L_q", plot::PALETTE[0], &|m| Some(m.train_loss)),
            series("train NLL", plot::PALETTE[1], &|m| Some(m.train_nll)),
            series("test NLL", plot::PALETTE[2], &|m| m.test_nll),
        ],
        ..Default::default()
    };
    let rho = plot::LineChart {
        title: "Mean weight ρ of the training frames".into(),
        x_label: "epoch".into(),
        y_label: "mean ρ".into(),
        series: vec![series("mean ρ", plot::PALETTE[4], &|m| Some(m.mean_rho))],
        ..Default::default()
    };
    plot::png(
        1100,
        420,
        &[plot::Chart::Line(losses), plot::Chart::Line(rho)],
    )
}

/// `−mean logp` over `idx`, in batches.
fn nll(policy: &Policy, frames: &Frames, idx: &[usize], batch: usize, dev: &Device) -> Result<f64> {
    let mut sum = 0.0;
    for chunk in idx.chunks(batch.max(1)) {
        let (x, a) = frames.batch(chunk, dev)?;
        let logp = policy.forward(&x)?.log_prob(&a)?.detach();
        sum -= logp.to_dtype(DType::F64)?.sum_all()?.to_scalar::<f64>()?;
    }
    Ok(sum / idx.len().max(1) as f64)
}

/// Trains a policy on `dataset` into the run folder `run`. With `resume`, continues the run
/// from its last complete epoch (same options required); `stop` ends training after the
/// current step, keeping the last complete epoch.
pub fn train(
    dataset: &Path,
    run: &Path,
    o: &TrainOptions,
    resume: bool,
    max_memory: u64,
    progress: &dyn TrainProgress,
    stop: &AtomicBool,
) -> Result<TrainReport> {
    let positive = |v: f64| v.is_finite() && v > 0.0;
    if !positive(o.q) || !positive(o.lr) || o.batch_size == 0 {
        return Err(Error::Options(format!(
            "need q > 0, lr > 0 and batch size > 0 (got q {}, lr {}, batch {})",
            o.q, o.lr, o.batch_size
        )));
    }
    let ds = Dataset::open(dataset)?;
    let (train_eps, test_eps) = split(ds.info.total_episodes, o)?;
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let policy = Policy::new(&o.policy, VarBuilder::from_varmap(&vm, DType::F32, &dev))?;
    let mut vars: Vec<(String, candle_core::Var)> = vm
        .data()
        .lock()
        .map_err(|_| Error::Options("variable map poisoned".into()))?
        .iter()
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    let mut adam = Adam::new(vars, AdamConfig::with_lr(o.lr))?;
    std::fs::create_dir_all(run).map_err(Error::io(run))?;
    let config = RunConfig {
        options: o.clone(),
        dataset: dataset.display().to_string(),
        dataset_frames: ds.info.total_frames,
        dataset_episodes: ds.info.total_episodes,
        action_names: qbc_schemas::layout::col::ACTION_NAMES
            .iter()
            .map(|s| s.to_string())
            .collect(),
        train_episodes: train_eps.clone(),
        test_episodes: test_eps.clone(),
        qbc_version: env!("CARGO_PKG_VERSION").into(),
        git_commit: env!("QBC_GIT_COMMIT").into(),
    };
    let mut metrics = Vec::new();
    if resume && run.join(STATE).exists() {
        let path = run.join(CONFIG);
        let text = std::fs::read(&path).map_err(Error::io(&path))?;
        let saved: RunConfig = serde_json::from_slice(&text).map_err(|e| Error::Run {
            path: path.clone(),
            message: e.to_string(),
        })?;
        // Only the epoch count may change: resuming may extend a run.
        let same = TrainOptions {
            epochs: o.epochs,
            ..saved.options.clone()
        } == config.options;
        if !same || saved.dataset_frames != config.dataset_frames {
            return Err(Error::Run { path, message: "the run was started with other options or another dataset; resume needs the same (only --epochs may change)".into() });
        }
        let json = serde_json::to_vec_pretty(&config).map_err(|e| Error::Options(e.to_string()))?;
        write_atomic(&path, |p| std::fs::write(p, &json).map_err(Error::io(p)))?;
        vm.clone().load(run.join(MODEL))?;
        adam.load(&run.join(OPTIMIZER))?;
        let path = run.join(STATE);
        let text = std::fs::read(&path).map_err(Error::io(&path))?;
        let state: State = serde_json::from_slice(&text).map_err(|e| Error::Run {
            path,
            message: e.to_string(),
        })?;
        metrics = state.metrics;
    } else {
        init_weights(&vm, o.seed)?;
        let json = serde_json::to_vec_pretty(&config).map_err(|e| Error::Options(e.to_string()))?;
        write_atomic(&run.join(CONFIG), |p| {
            std::fs::write(p, &json).map_err(Error::io(p))
        })?;
    }
    let frames = Frames::load(&ds, max_memory)?;
    let index_of = |eps: &[u64]| -> Vec<usize> {
        (0..frames.len())
            .filter(|i| eps.contains(&frames.episodes[*i]))
            .collect()
    };
    let (train_idx, test_idx) = (index_of(&train_eps), index_of(&test_eps));
    let initial_test_nll = match (metrics.is_empty(), test_idx.is_empty()) {
        (true, false) => Some(nll(&policy, &frames, &test_idx, o.batch_size, &dev)?),
        _ => None,
    };
    let mut interrupted = false;
    for epoch in metrics.len() + 1..=o.epochs {
        let start = std::time::Instant::now();
        let mut order = train_idx.clone();
        // Each epoch's shuffle depends only on (seed, epoch), so a resumed run repeats it.
        order.shuffle(&mut StdRng::seed_from_u64(
            o.seed.wrapping_mul(1_000_003).wrapping_add(epoch as u64),
        ));
        let steps = order.len().div_ceil(o.batch_size);
        progress.epoch_start(epoch, steps);
        let (mut loss_sum, mut nll_sum, mut rho_sum, mut n) = (0.0, 0.0, 0.0, 0usize);
        for chunk in order.chunks(o.batch_size) {
            if stop.load(Ordering::Relaxed) {
                interrupted = true;
                break;
            }
            let (x, a) = frames.batch(chunk, &dev)?;
            let logp = policy.forward(&x)?.log_prob(&a)?;
            let loss = q_loss(&logp, o.q)?;
            adam.step(&loss.backward()?)?;
            let b = chunk.len();
            loss_sum += loss.to_dtype(DType::F64)?.to_scalar::<f64>()? * b as f64;
            nll_sum -= logp
                .detach()
                .to_dtype(DType::F64)?
                .sum_all()?
                .to_scalar::<f64>()?;
            rho_sum += rho(&logp.detach(), o.q)?
                .to_dtype(DType::F64)?
                .sum_all()?
                .to_scalar::<f64>()?;
            n += b;
            progress.step();
        }
        if interrupted {
            break;
        }
        let test_nll = if test_idx.is_empty() {
            None
        } else {
            Some(nll(&policy, &frames, &test_idx, o.batch_size, &dev)?)
        };
        let m = EpochMetrics {
            epoch,
            train_loss: loss_sum / n.max(1) as f64,
            train_nll: nll_sum / n.max(1) as f64,
            test_nll,
            mean_rho: rho_sum / n.max(1) as f64,
            seconds: start.elapsed().as_secs_f64(),
        };
        metrics.push(m);
        // Checkpoint: weights and optimiser first, then the state that says the epoch is done.
        write_atomic(&run.join(MODEL), |p| vm.save(p).map_err(Error::from))?;
        write_atomic(&run.join(OPTIMIZER), |p| adam.save(p).map_err(Error::from))?;
        let state = serde_json::to_vec(&State {
            metrics: metrics.clone(),
        })
        .map_err(|e| Error::Options(e.to_string()))?;
        write_atomic(&run.join(STATE), |p| {
            std::fs::write(p, &state).map_err(Error::io(p))
        })?;
        // metrics.csv is derived from the state: written last, rewritten whole on resume.
        write_metrics(run, &metrics)?;
        progress.epoch_done(&m);
    }
    Ok(TrainReport {
        run: run.display().to_string(),
        metrics,
        initial_test_nll,
        interrupted,
        frame_bytes: frames.images.len() as u64,
    })
}

/// The `config.json` of a run folder.
pub fn read_run_config(run: &Path) -> Result<RunConfig> {
    let path: PathBuf = run.join(CONFIG);
    let text = std::fs::read(&path).map_err(Error::io(&path))?;
    serde_json::from_slice(&text).map_err(|e| Error::Run {
        path,
        message: e.to_string(),
    })
}

/// The checkpoint of a run folder, for later stages: the run's config and its policy.
pub fn load_run(run: &Path, device: &Device) -> Result<(RunConfig, Policy)> {
    let config = read_run_config(run)?;
    let mut vm = VarMap::new();
    let policy = Policy::new(
        &config.options.policy,
        VarBuilder::from_varmap(&vm, DType::F32, device),
    )?;
    vm.load(run.join(MODEL))?;
    Ok((config, policy))
}
