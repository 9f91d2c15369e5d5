//! The run folder: what a training run writes after every epoch, how a resumed run takes it
//! back, and [`Run`], a trained policy opened for the later stages.
//!
//! ```text
//! RUN/config.json          options, dataset, episode split, code version (RunConfig)
//! RUN/model.safetensors    the weights, PyTorch state_dict names
//! RUN/optimizer.safetensors, RUN/state.json   what --resume needs (state.json says which epoch is complete)
//! RUN/metrics.csv, RUN/learning_curve.png     derived from state.json, rewritten whole
//! ```
//! Every file is replaced atomically (`qbc_schemas::write_atomic`), and an epoch's weights and
//! optimiser state are written as `NAME.epoch-N` first, then `state.json` (the commit), then
//! renamed into place; a resume finishes or discards what a killed run left, so a run killed
//! at any moment keeps its last complete epoch whole, never the weights of one epoch with the
//! optimiser or metrics of another.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device};
use candle_nn::{VarBuilder, VarMap};
use serde::{Deserialize, Serialize};

use qbc_schemas::{Dataset, read_json, write_atomic, write_atomic_with, write_json};

use crate::adam::Adam;
use crate::error::{Error, Result};
use crate::metrics::{EpochMetrics, learning_curve, metrics_csv};
use crate::options::{Provenance, TrainOptions};
use crate::policy::Policy;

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

/// What `config.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    /// The options trained with.
    pub options: TrainOptions,
    /// The dataset folder.
    pub dataset: String,
    /// Frames of the dataset.
    pub dataset_frames: u64,
    /// Episodes of the dataset.
    pub dataset_episodes: u64,
    /// Frames of each of those episodes, in order (empty in runs written before 2026-12-20).
    #[serde(default)]
    pub dataset_lengths: Vec<u64>,
    /// Names of the action components.
    pub action_names: Vec<String>,
    /// Episodes trained on.
    pub train_episodes: Vec<u64>,
    /// Episodes held out.
    pub test_episodes: Vec<u64>,
    /// The code that wrote the run.
    #[serde(flatten)]
    pub provenance: Provenance,
}

impl RunConfig {
    /// The configuration of a run of `o` on `ds` with the given split.
    pub(crate) fn new(ds: &Dataset, o: &TrainOptions, train: &[u64], test: &[u64]) -> Self {
        RunConfig {
            options: o.clone(),
            dataset: ds.root.display().to_string(),
            dataset_frames: ds.info.total_frames,
            dataset_episodes: ds.info.total_episodes,
            dataset_lengths: ds.episodes.iter().map(|e| e.length).collect(),
            action_names: qbc_schemas::layout::col::ACTION_NAMES
                .iter()
                .map(|s| s.to_string())
                .collect(),
            train_episodes: train.to_vec(),
            test_episodes: test.to_vec(),
            provenance: o.provenance.clone(),
        }
    }

    /// Whether `ds` is the dataset the run trained on, or one it grew into (episodes appended
    /// since): its first episodes are as long as the run recorded (for a run of before
    /// 2026-12-20, only their total is known). Episode numbers mean the same in both then.
    pub fn trained_on(&self, ds: &Dataset) -> bool {
        let Some(first) = ds.episodes.get(..self.dataset_episodes as usize) else {
            return false;
        };
        let lengths = first.iter().map(|e| e.length);
        match self.dataset_lengths.is_empty() {
            true => lengths.sum::<u64>() == self.dataset_frames,
            false => lengths.eq(self.dataset_lengths.iter().copied()),
        }
    }

    /// The `config.json` of the run folder `dir`.
    pub fn read(dir: &Path) -> Result<RunConfig> {
        Ok(read_json(&dir.join(CONFIG))?)
    }

    fn write(&self, dir: &Path) -> Result<()> {
        Ok(write_json(&dir.join(CONFIG), self)?)
    }
}

/// A trained policy with its configuration, opened from a run folder.
pub struct Run {
    /// The run folder.
    pub dir: PathBuf,
    /// Its `config.json`.
    pub config: RunConfig,
    /// The policy with the checkpoint's weights.
    pub policy: Policy,
}

impl Run {
    /// Opens the run folder `dir`: its configuration and its last checkpoint.
    pub fn open(dir: &Path) -> Result<Run> {
        let config = RunConfig::read(dir)?;
        // The network is built (every weight allocated) before the checkpoint is loaded into
        // it: what config.json declares must fit in the checkpoint's f32 bytes first.
        let model = committed_model(dir)?;
        let bytes = std::fs::metadata(&model).map_err(Error::io(&model))?.len();
        let declared = config.options.policy.min_parameters();
        if declared.is_none_or(|n| n > bytes / 4) {
            return Err(Error::Run {
                path: dir.join(CONFIG),
                message: format!(
                    "declares a network of {} weights, more than the {bytes} bytes of {} hold",
                    declared.map_or("over 2^64".into(), |n| n.to_string()),
                    model.display()
                ),
            });
        }
        let mut vm = VarMap::new();
        let policy = Policy::new(
            &config.options.policy,
            VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu),
        )
        .map_err(in_file(&dir.join(CONFIG)))?;
        vm.load(&model).map_err(in_file(&model))?;
        Ok(Run {
            dir: dir.into(),
            config,
            policy,
        })
    }

    /// The Tsallis q the policy was trained with.
    pub fn q(&self) -> f64 {
        self.config.options.q
    }
}

/// A candle error on a checkpoint file, naming the file.
fn in_file(path: &Path) -> impl FnOnce(candle_core::Error) -> Error + '_ {
    move |e| Error::Run {
        path: path.into(),
        message: e.to_string(),
    }
}

#[derive(Serialize, Deserialize)]
struct State {
    metrics: Vec<EpochMetrics>,
}

/// Whether `dir` holds a run with at least one complete epoch.
pub(crate) fn has_epochs(dir: &Path) -> bool {
    dir.join(STATE).exists()
}

/// The complete epochs `state.json` records (0 without one).
fn committed_epochs(dir: &Path) -> Result<usize> {
    if !has_epochs(dir) {
        return Ok(0);
    }
    let state: State = read_json(&dir.join(STATE))?;
    Ok(state.metrics.len())
}

/// `NAME.epoch-N`: a checkpoint file of epoch `n` before it is renamed into place.
fn pending(dir: &Path, name: &str, epoch: usize) -> PathBuf {
    dir.join(format!("{name}.epoch-{epoch}"))
}

/// The weights file of the last complete epoch: still under its pending name when the run
/// was killed between its commit and the rename.
fn committed_model(dir: &Path) -> Result<PathBuf> {
    let p = pending(dir, MODEL, committed_epochs(dir)?);
    Ok(if p.exists() { p } else { dir.join(MODEL) })
}

/// Finishes what a killed run left: the pending files of the committed epoch are renamed into
/// place, any other pending file (an epoch never committed) is removed.
fn settle(dir: &Path) -> Result<()> {
    let epochs = committed_epochs(dir)?;
    let entries = std::fs::read_dir(dir).map_err(Error::io(dir))?;
    for entry in entries.flatten() {
        let file = entry.file_name().to_string_lossy().into_owned();
        for name in [MODEL, OPTIMIZER] {
            let Some(epoch) = file
                .strip_prefix(name)
                .and_then(|rest| rest.strip_prefix(".epoch-"))
                .and_then(|n| n.parse::<usize>().ok())
            else {
                continue;
            };
            let path = entry.path();
            if epoch == epochs {
                std::fs::rename(&path, dir.join(name)).map_err(Error::io(&path))?;
            } else {
                std::fs::remove_file(&path).map_err(Error::io(&path))?;
            }
        }
    }
    Ok(())
}

/// Starts a fresh run in `dir`: writes its configuration.
pub(crate) fn start(dir: &Path, config: &RunConfig) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(Error::io(dir))?;
    config.write(dir)
}

/// Takes back the run in `dir` for `config` (same options but for the epoch count, which a
/// resume may extend; same dataset): loads the weights into `vm` and the optimiser state into
/// `adam`, and returns the metrics of the complete epochs.
pub(crate) fn resume(
    dir: &Path,
    config: &RunConfig,
    vm: &VarMap,
    adam: &mut Adam,
) -> Result<Vec<EpochMetrics>> {
    let saved = RunConfig::read(dir)?;
    let same_lengths =
        saved.dataset_lengths.is_empty() || saved.dataset_lengths == config.dataset_lengths;
    if !config.options.same_run(&saved.options)
        || saved.dataset_frames != config.dataset_frames
        || !same_lengths
    {
        return Err(Error::Run {
            path: dir.join(CONFIG),
            message: "the run was started with other options or another dataset; resume needs \
                      the same (only --epochs may change)"
                .into(),
        });
    }
    config.write(dir)?;
    settle(dir)?;
    let (model, optimizer) = (dir.join(MODEL), dir.join(OPTIMIZER));
    vm.clone().load(&model).map_err(in_file(&model))?;
    adam.load(&optimizer).map_err(in_file(&optimizer))?;
    let state: State = read_json(&dir.join(STATE))?;
    Ok(state.metrics)
}

/// Saves a complete epoch: weights and optimiser under their pending names first, then the
/// state that says the epoch is done (the commit), the renames into place, then the files
/// derived from it (`metrics.csv` and the learning curve, which takes about 4 ms to draw).
pub(crate) fn save_epoch(
    dir: &Path,
    vm: &VarMap,
    adam: &Adam,
    metrics: &[EpochMetrics],
    q: f64,
) -> Result<()> {
    let epoch = metrics.len();
    write_atomic_with(&pending(dir, MODEL, epoch), |p| {
        vm.save(p).map_err(in_file(p))
    })?;
    write_atomic_with(&pending(dir, OPTIMIZER, epoch), |p| {
        adam.save(p).map_err(in_file(p))
    })?;
    // The commit: from here on the pending files are this run's last complete epoch.
    write_json(
        &dir.join(STATE),
        &State {
            metrics: metrics.to_vec(),
        },
    )?;
    settle(dir)?;
    write_atomic(&dir.join(METRICS), metrics_csv(metrics).as_bytes())?;
    write_atomic(&dir.join(LEARNING_CURVE), &learning_curve(metrics, q)?)?;
    Ok(())
}
