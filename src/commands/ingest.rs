//! `qbc ingest LOG_OR_DIR... -o DATASET`.

use std::io::Write;
use std::path::{Path, PathBuf};

use qbc_ingest::{IngestOptions, IngestReport, LogOutcome};

use crate::cli::IngestArgs;
use crate::commands::output::{Bar, Outcome, print_json};

/// Turns the arguments into ingest options.
pub fn options(a: &IngestArgs) -> IngestOptions {
    IngestOptions {
        action_axes: a.action_axes,
        max_age_s: a.max_age,
        still: a.still,
        split_on_stop_s: a.split_on_stop,
        data_file_mb: a.data_file_mb,
        max_reorder_mb: a.max_reorder_mb,
        ..IngestOptions::default()
    }
    .image_topic(a.topics.image_topic.clone())
    .action_topic(a.topics.action_topic.clone())
    .twist_scale(a.max_linear, a.max_angular)
    .stamp(a.stamp.into())
    .fps(a.fps)
    .split(!a.no_split)
    .size(a.size)
    .jpeg_decode(jpeg_decode(a.full_jpeg_decode))
}

/// The decoding `--full-jpeg-decode` asks for.
fn jpeg_decode(full: bool) -> qbc_ingest::JpegDecode {
    if full {
        qbc_ingest::JpegDecode::Full
    } else {
        qbc_ingest::JpegDecode::Scaled
    }
}

/// Runs ingest with a progress bar on stderr; every failed log is named there.
pub fn ingest(
    inputs: &[PathBuf],
    out: &Path,
    o: &IngestOptions,
    quiet: bool,
) -> anyhow::Result<IngestReport> {
    let report = qbc_ingest::run(inputs, out, o, &Bar::new(quiet))?;
    for log in &report.logs {
        if let LogOutcome::Failed { error, .. } = log {
            eprintln!("qbc: {error}");
        }
    }
    Ok(report)
}

/// Prints a report as text.
pub fn print_report(r: &IngestReport, out: &Path) -> anyhow::Result<()> {
    let mut w = std::io::stdout().lock();
    for s in &r.skipped {
        writeln!(
            w,
            "not visited twice: {} leads to {}, already searched",
            s.path.display(),
            s.target.display()
        )?;
    }
    for h in &r.hidden {
        let h = h.display();
        writeln!(
            w,
            "not searched: {h} is hidden (a name starting with '.'); name it to ingest it"
        )?;
    }
    for log in &r.logs {
        match log {
            LogOutcome::Converted(c) => {
                writeln!(
                    w,
                    "converted {}: {} episodes, {} frames at {:.2} Hz ({} <- {}, action <- {})",
                    c.file,
                    c.episodes,
                    c.frames,
                    c.rate_hz,
                    c.image_topic.name,
                    c.image_topic.msg_type,
                    c.action_topic.name
                )?;
                let d = &c.drops;
                writeln!(
                    w,
                    "  dropped frames: {} idle, {} without action, {} stale action, {} subsampled",
                    d.idle, d.no_action, d.stale_action, d.subsampled
                )?;
                for (kind, n) in &c.fault_counts {
                    writeln!(w, "  {kind}: {n}")?;
                }
                for f in c.faults.iter().filter(|f| f.kind.is_warning()) {
                    writeln!(w, "  warning: {}", f.message)?;
                }
            }
            LogOutcome::AlreadyPresent { file } => {
                writeln!(w, "skipped {file}: already in the dataset")?
            }
            LogOutcome::Resumed { file } => {
                writeln!(w, "resumed {file}: staged by an interrupted run")?
            }
            // Its error went to stderr as it happened (`ingest`): each error is printed once.
            LogOutcome::Failed { file, .. } => writeln!(w, "FAILED {file}")?,
        }
    }
    match &r.dataset {
        Some(s) => {
            writeln!(
                w,
                "{}: +{} episodes, +{} frames; now {} episodes, {} frames at {} fps",
                out.display(),
                s.new_episodes,
                s.new_frames,
                s.total_episodes,
                s.total_frames,
                s.fps
            )?;
            for log in &s.slower_than_fps {
                writeln!(
                    w,
                    "  warning: {log} is slower than {} fps: one frame per row, so its \
                     timestamps run fast; log_time_ns keeps the real times",
                    s.fps
                )?;
            }
        }
        None => writeln!(w, "{}: unchanged", out.display())?,
    }
    Ok(())
}

pub fn run(a: &IngestArgs) -> anyhow::Result<Outcome> {
    if let Some(jobs) = a.jobs {
        rayon::ThreadPoolBuilder::new()
            .num_threads(jobs)
            .build_global()?;
    }
    let o = options(a);
    let report = ingest(&a.inputs, &a.out, &o, a.json)?;
    if a.json {
        print_json(&report)?
    } else {
        print_report(&report, &a.out)?
    }
    let failed = report.failed();
    if failed == report.logs.len() {
        anyhow::bail!(
            "{} of {} logs failed; nothing was written",
            failed,
            report.logs.len()
        );
    }
    Ok(if failed > 0 {
        Outcome::Partial
    } else {
        Outcome::Success
    })
}
