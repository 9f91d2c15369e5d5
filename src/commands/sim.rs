//! `qbc sim -o LOGDIR [--drives N] [--bad zigzag:2,no-stop:2] [--seed S]`.

use std::io::Write;

use qbc_sim::record::{SimOptions, write_logs};

use crate::cli::SimArgs;
use crate::commands::output::{Bar, Outcome, print_json, stop_on_ctrl_c};

pub fn run(a: &SimArgs) -> anyhow::Result<Outcome> {
    let o = SimOptions {
        drives: a.drives,
        bad: a.bad.iter().map(|b| (b.0, b.1)).collect(),
        seed: a.seed,
        ..SimOptions::default()
    };
    let logs = write_logs(&a.out, &o, &Bar::new(a.json), stop_on_ctrl_c()?)?;
    if a.json {
        print_json(&logs)?;
        return Ok(Outcome::Success);
    }
    let mut w = std::io::stdout().lock();
    for log in &logs {
        writeln!(
            w,
            "{}: {} from {}, {} frames ({} depart from the clean driver's)",
            log.path.display(),
            log.kind.name(),
            log.pattern,
            log.frames,
            log.departing_frames
        )?;
    }
    writeln!(
        w,
        "ingest them with `qbc ingest {} -o DATASET`",
        a.out.display()
    )?;
    Ok(Outcome::Success)
}
