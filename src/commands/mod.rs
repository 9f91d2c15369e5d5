//! One file per command: turn arguments into stage options, call the stage, print.

mod curate;
mod demo;
mod info;
mod ingest;
mod inspect;
mod predict;
mod train;

use crate::cli::{Cli, Command};

/// How a command ended, for the exit code.
pub enum Outcome {
    /// Everything worked.
    Success,
    /// Some inputs failed, the rest were processed.
    Partial,
    /// Stopped by Ctrl-C after saving what was complete.
    Interrupted,
}

/// Runs the command.
pub fn dispatch(cli: Cli) -> anyhow::Result<Outcome> {
    match cli.command {
        Command::Demo(a) => demo::run(&a),
        Command::Inspect(a) => inspect::run(&a),
        Command::Ingest(a) => ingest::run(&a),
        Command::Info(a) => info::run(&a),
        Command::Train(a) => train::run(&a),
        Command::Sweep(a) => train::sweep(&a),
        Command::Predict(a) => predict::run(&a),
        Command::Score(a) => curate::score(&a),
        Command::Export(a) => curate::export(&a),
    }
}

/// Prints `value` as pretty JSON on stdout.
pub fn print_json(value: &impl serde::Serialize) -> anyhow::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    serde_json::to_writer_pretty(&mut out, value)?;
    writeln!(out)?;
    Ok(())
}

/// A progress bar over the frames of a dataset (hidden with `quiet`, e.g. under `--json`).
pub fn frames_bar(
    dataset: &std::path::Path,
    what: &'static str,
    quiet: bool,
) -> anyhow::Result<indicatif::ProgressBar> {
    let frames = qbc_schemas::Dataset::open(dataset)?.info.total_frames;
    let bar = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(frames)
    };
    bar.set_style(indicatif::ProgressStyle::with_template(
        "{msg} [{bar:30}] {pos}/{len} frames {elapsed_precise} (eta {eta})",
    )?);
    bar.set_message(what);
    Ok(bar)
}

/// Formats log-time nanoseconds as seconds.
pub fn secs(ns: i64) -> String {
    format!("{:.3}", ns as f64 / 1e9)
}
