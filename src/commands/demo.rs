//! `qbc demo`: runs [`qbc::demo`] and prints what each stage did.

use std::io::Write;

use qbc::demo::{DemoOptions, run as demo};

use crate::cli::DemoArgs;
use crate::commands::ingest;
use crate::commands::output::{Bar, Outcome, print_json, stop_on_ctrl_c};

pub fn run(a: &DemoArgs) -> anyhow::Result<Outcome> {
    let o = DemoOptions {
        out: a.out.clone(),
        quick: a.quick,
    };
    let r = demo(&o, &Bar::new(a.json), stop_on_ctrl_c()?)?;
    if a.json {
        print_json(&r)?;
        return Ok(Outcome::Success);
    }
    let mut w = std::io::stdout().lock();
    writeln!(
        w,
        "wrote {} ({} drives: {:?}; {} camera, {} joystick messages)",
        r.log,
        r.drives.len(),
        r.drives,
        r.example.frames,
        r.example.actions
    )?;
    ingest::print_report(&r.ingest, std::path::Path::new(&r.dataset.root))?;
    writeln!(
        w,
        "{}: {} episodes, {} frames, {} fps",
        r.dataset.root, r.dataset.episodes, r.dataset.frames, r.dataset.fps,
    )?;
    let seconds: f64 = r.train.metrics.iter().map(|m| m.seconds).sum();
    writeln!(
        w,
        "{}: q = 0.8 policy, {} epochs in {seconds:.1} s",
        r.train.run,
        r.train.metrics.len()
    )?;
    writeln!(
        w,
        "{}: episodes by mean weight, lowest first {:?}; flagged {:?} (the injected bad drives are episodes {:?})",
        r.scores_dir, r.scores.ranking, r.scores.flagged_episodes, r.bad_episodes
    )?;
    writeln!(
        w,
        "report: {}",
        std::path::Path::new(&r.scores_dir)
            .join(qbc_curate::REPORT_HTML)
            .display()
    )?;
    Ok(Outcome::Success)
}
