//! `qbc demo`: the main job on a built-in default. For now: write a synthetic ROS 2 MCAP of
//! wheelchair drives (two of them bad), ingest it and summarise the dataset.

use std::io::Write;

use anyhow::Context;
use serde::Serialize;

use qbc_ingest::example::{DEMO_DRIVES, Drive, ExampleLog, write_example};

use crate::cli::DemoArgs;
use crate::commands::{Outcome, info, ingest, print_json};

#[derive(Serialize)]
struct DemoReport {
    log: String,
    example: ExampleLog,
    ingest: qbc_ingest::IngestReport,
    dataset: info::Summary,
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
    let dataset = a.out.join("dataset");
    if dataset.exists() {
        std::fs::remove_dir_all(&dataset)
            .with_context(|| format!("removing the previous {}", dataset.display()))?;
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
    if a.json {
        print_json(&DemoReport {
            log: log.display().to_string(),
            example,
            ingest: report,
            dataset: summary,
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
        "{}: {} episodes, {} frames, {} fps; next: `qbc info {}`",
        summary.root,
        summary.episodes,
        summary.frames,
        summary.fps,
        dataset.display()
    )?;
    Ok(Outcome::Success)
}
