//! `qbc demo`: the main job on a built-in default. Write a synthetic ROS 2 MCAP of wheelchair
//! drives (two of them bad), ingest it, train a q = 0.8 policy on every drive, and score the
//! drives: the report names the demonstrations the policy refused to imitate.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use anyhow::Context;
use serde::Serialize;

use qbc_ingest::example::{DEMO_DRIVES, Drive, ExampleLog, write_example};
use qbc_schemas::{Dataset, DatasetSummary, Progress};

/// What to run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DemoOptions {
    /// Output folder: the log, the dataset, the run and the scores go under it.
    pub out: PathBuf,
    /// Fewer drives and epochs, for a fast smoke run.
    pub quick: bool,
}

impl Default for DemoOptions {
    fn default() -> Self {
        DemoOptions {
            out: "qbc-demo".into(),
            quick: false,
        }
    }
}

/// Everything the demo did, stage by stage.
#[derive(Debug, Clone, Serialize)]
pub struct DemoReport {
    /// The synthetic log.
    pub log: String,
    /// Its drives and message counts.
    pub example: ExampleLog,
    /// The drives, in log order (one episode each).
    pub drives: Vec<Drive>,
    /// The ingest.
    pub ingest: qbc_ingest::IngestReport,
    /// The dataset written.
    pub dataset: DatasetSummary,
    /// The q = 0.8 training.
    pub train: qbc_train::TrainReport,
    /// The curation summary.
    pub scores: qbc_curate::Summary,
    /// The scores folder (with `report.html`).
    pub scores_dir: String,
    /// Episodes of the injected bad drives.
    pub bad_episodes: Vec<usize>,
}

/// The demo's training: short, at a learning rate that learns this small set quickly, on every
/// episode (curation scores the data the policy learned from). 1e-4: at 3e-4 the q = 0.8
/// training diverged on the GEMM kernels of an AMD EPYC (train NLL 0.6 → 287 in 8 epochs, the
/// zigzag drive then ranked highest); at 1e-4 both seeds tried rank the two bad drives lowest
/// and flag exactly them (here on the GEMM kernels; the session before found the same for
/// 1e-4 on the AVX-512 kernels).
fn training(quick: bool) -> qbc_train::TrainOptions {
    qbc_train::TrainOptions {
        q: 0.8,
        lr: 1e-4,
        batch_size: 32,
        epochs: if quick { 3 } else { 8 },
        test_fraction: 0.0,
        max_memory: 8 << 30,
        provenance: crate::provenance(),
        ..qbc_train::TrainOptions::default()
    }
}

/// Removes what a previous demo left at `path`.
fn fresh(path: &Path) -> anyhow::Result<()> {
    if path.exists() {
        std::fs::remove_dir_all(path)
            .with_context(|| format!("removing the previous {}", path.display()))?;
    }
    Ok(())
}

/// Runs the demo into `o.out`. `stop` interrupts it: before training (a set flag is seen once
/// the ingest is done) or during training (as `qbc train`'s Ctrl-C).
pub fn run(
    o: &DemoOptions,
    progress: &dyn Progress,
    stop: &AtomicBool,
) -> anyhow::Result<DemoReport> {
    std::fs::create_dir_all(&o.out).with_context(|| format!("creating {}", o.out.display()))?;
    let drives: &[Drive] = if o.quick {
        &[Drive::Clean, Drive::Zigzag, Drive::Clean]
    } else {
        &DEMO_DRIVES
    };
    let log = o.out.join("example.mcap");
    let example = write_example(&log, drives)?;
    let (dataset, run, scores_dir) = (
        o.out.join("dataset"),
        o.out.join("run"),
        o.out.join("scores"),
    );
    for path in [&dataset, &run, &scores_dir] {
        fresh(path)?;
    }
    let ingest = qbc_ingest::run(
        std::slice::from_ref(&log),
        &dataset,
        &qbc_ingest::IngestOptions::default(),
        progress,
    )?;
    if ingest.failed() > 0 {
        anyhow::bail!("ingest of the example log failed: {:?}", ingest.logs);
    }
    let ds = Dataset::open(&dataset)?;
    ds.validate()?;
    if stop.load(std::sync::atomic::Ordering::Relaxed) {
        return Err(qbc_train::Error::Interrupted { run }.into());
    }
    let train = qbc_train::train(
        &ds,
        &run,
        &training(o.quick),
        progress,
        &qbc_schemas::Silent,
        stop,
    )?;
    let policy = qbc_train::Run::open(&run)?;
    let scores = qbc_curate::score(&ds, &policy, &qbc_curate::ScoreOptions::default(), progress)?;
    qbc_curate::write_scores(&scores_dir, &scores, &ds, Some(&policy.policy))?;
    Ok(DemoReport {
        log: log.display().to_string(),
        example,
        drives: drives.to_vec(),
        ingest,
        dataset: ds.summary()?,
        train,
        scores: scores.summary,
        scores_dir: scores_dir.display().to_string(),
        bad_episodes: drives
            .iter()
            .enumerate()
            .filter(|(_, d)| **d != Drive::Clean)
            .map(|(i, _)| i)
            .collect(),
    })
}
