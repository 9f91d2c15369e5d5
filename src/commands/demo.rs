//! `qbc demo`: the main job on a built-in default. Write a synthetic ROS 2 MCAP of wheelchair
//! drives (two of them bad), ingest it, train a q = 0.8 policy on every drive, and score the
//! drives: the report names the demonstrations the policy refused to imitate.

use std::io::Write;

use anyhow::Context;
use serde::Serialize;

use qbc_ingest::example::{DEMO_DRIVES, Drive, ExampleLog, write_example};

use crate::cli::DemoArgs;
use crate::commands::{Outcome, info, ingest, print_json, train};

#[derive(Serialize)]
struct DemoReport {
    log: String,
    example: ExampleLog,
    ingest: qbc_ingest::IngestReport,
    dataset: info::Summary,
    train: qbc_train::TrainReport,
    scores: qbc_curate::Summary,
    /// Episodes of the injected bad drives (one episode per drive).
    bad_episodes: Vec<usize>,
}

/// The demo's training: short, at a learning rate that learns this small set quickly, on every
/// episode (curation scores the data the policy learned from).
fn training(quick: bool) -> qbc_train::TrainOptions {
    qbc_train::TrainOptions {
        q: 0.8,
        lr: 3e-4,
        batch_size: 32,
        epochs: if quick { 3 } else { 8 },
        test_fraction: 0.0,
        ..qbc_train::TrainOptions::default()
    }
}

/// Removes what a previous demo left at `path`.
fn fresh(path: &std::path::Path) -> anyhow::Result<()> {
    if path.exists() {
        std::fs::remove_dir_all(path)
            .with_context(|| format!("removing the previous {}", path.display()))?;
    }
    Ok(())
}

pub fn run(a: &DemoArgs) -> anyhow::Result<Outcome> {
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let drives: &[Drive] = if a.quick {
        &[Drive::Clean, Drive::Zigzag, Drive::Clean]
    } else {
        &DEMO_DRIVES
    };
    let log = a.out.join("example.mcap");
    let example = write_example(&log, drives)?;
    let (dataset, run, scores_dir) = (
        a.out.join("dataset"),
        a.out.join("run"),
        a.out.join("scores"),
    );
    for path in [&dataset, &run, &scores_dir] {
        fresh(path)?;
    }
    let report = ingest::ingest(
        std::slice::from_ref(&log),
        &dataset,
        &qbc_ingest::IngestOptions::default(),
        a.json,
    )?;
    if report.failed() > 0 {
        anyhow::bail!("ingest of the example log failed: {:?}", report.logs);
    }
    let summary = info::summarise(&dataset)?;
    let stop = train::stop_on_ctrl_c()?;
    let bar = train::Bar(train::bar(a.json)?);
    let trained = qbc_train::train(
        &dataset,
        &run,
        &training(a.quick),
        false,
        8 << 30,
        &bar,
        stop,
    )?;
    bar.0.finish_and_clear();
    if trained.interrupted {
        return train::interrupted(&run.display().to_string());
    }
    let scores = qbc_curate::score(
        &dataset,
        &run,
        &qbc_curate::ScoreOptions::default(),
        &|_| (),
    )?;
    qbc_curate::write_scores(&scores_dir, &scores)?;
    let bad_episodes: Vec<usize> = drives
        .iter()
        .enumerate()
        .filter(|(_, d)| **d != Drive::Clean)
        .map(|(i, _)| i)
        .collect();
    if a.json {
        print_json(&DemoReport {
            log: log.display().to_string(),
            example,
            ingest: report,
            dataset: summary,
            train: trained,
            scores: scores.summary,
            bad_episodes,
        })?;
        return Ok(Outcome::Success);
    }
    let mut w = std::io::stdout().lock();
    writeln!(
        w,
        "wrote {} ({} drives: {:?}; {} camera, {} joystick messages)",
        log.display(),
        drives.len(),
        drives,
        example.frames,
        example.actions
    )?;
    ingest::print_report(&report, &dataset)?;
    writeln!(
        w,
        "{}: {} episodes, {} frames, {} fps",
        summary.root, summary.episodes, summary.frames, summary.fps,
    )?;
    let seconds: f64 = trained.metrics.iter().map(|m| m.seconds).sum();
    writeln!(
        w,
        "{}: q = 0.8 policy, {} epochs in {seconds:.1} s",
        run.display(),
        trained.metrics.len()
    )?;
    let s = &scores.summary;
    writeln!(
        w,
        "{}: episodes by mean weight, lowest first {:?}; flagged {:?} (the injected bad drives are episodes {bad_episodes:?})",
        scores_dir.display(),
        s.ranking,
        s.flagged_episodes
    )?;
    writeln!(
        w,
        "report: {}",
        scores_dir.join(qbc_curate::REPORT_HTML).display()
    )?;
    Ok(Outcome::Success)
}
