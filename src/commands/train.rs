//! `qbc train DATASET -o RUN [--rerun (--save F.rrd | --connect [URL] | --spawn)]` and
//! `qbc sweep DATASET -o DIR`.

use std::io::Write;

use qbc_schemas::{Dataset, Silent};
use qbc_train::{Curves, PolicyConfig, SweepOptions, TrainOptions};
use qbc_viz::curves::LiveCurves;

use crate::cli::{SweepArgs, TrainArgs, TrainingArgs};
use crate::commands::output::{Bar, Outcome, print_json, stop_on_ctrl_c};

fn options(t: &TrainingArgs, q: f64, seed: u64) -> TrainOptions {
    TrainOptions {
        q,
        lr: t.lr,
        batch_size: t.batch_size,
        epochs: t.epochs,
        seed,
        test_fraction: t.test_fraction,
        test_episodes: t.test_episodes.clone(),
        policy: PolicyConfig {
            kernels: t.kernels,
            ..PolicyConfig::paper()
        },
        resume: t.resume,
        max_memory: (t.max_memory_gb * (1u64 << 30) as f64) as u64,
        provenance: qbc::provenance(),
    }
}

pub fn run(a: &TrainArgs) -> anyhow::Result<Outcome> {
    let t = &a.training;
    let stop = stop_on_ctrl_c()?;
    let ds = Dataset::open(&a.dataset)?;
    let curves = match (a.rerun, a.sink.sink()) {
        (true, Some(sink)) => Some(LiveCurves::open(&sink, &a.out.display().to_string())?),
        (false, Some(_)) => anyhow::bail!("--save, --connect and --spawn go with --rerun"),
        (_, None) => None,
    };
    let report = qbc_train::train(
        &ds,
        &a.out,
        &options(t, a.q, a.seed),
        &Bar::new(t.json),
        curves.as_ref().map_or(&Silent as &dyn Curves, |c| c),
        stop,
    );
    // The curves so far are kept even when training stops early.
    let saved = curves.map(LiveCurves::finish).transpose()?.flatten();
    let report = report?;
    if t.json {
        print_json(&report)?;
    } else if let Some(last) = report.metrics.last() {
        let mut w = std::io::stdout().lock();
        let mb = report.frame_bytes as f64 / (1u64 << 20) as f64;
        writeln!(w, "decoded frames held in memory: {mb:.1} MiB")?;
        let test = last.test_nll.map_or("-".into(), |t| format!("{t:.4}"));
        writeln!(
            w,
            "{}: {} epochs, final test NLL {test}, mean rho {:.3}",
            report.run, last.epoch, last.mean_rho
        )?;
        if let Some((path, bytes)) = saved {
            writeln!(
                w,
                "learning curves: {path} ({:.1} KiB); open it with `rerun {path}`",
                bytes as f64 / 1024.0
            )?;
        }
    }
    Ok(Outcome::Success)
}

pub fn sweep(a: &SweepArgs) -> anyhow::Result<Outcome> {
    let t = &a.training;
    let stop = stop_on_ctrl_c()?;
    let ds = Dataset::open(&a.dataset)?;
    let clean_rows = match a.truth.is_empty() {
        true => None,
        false => {
            let truth = qbc_curate::truth::DatasetTruth::from_files(&ds, &a.truth)?;
            Some(truth.departing_rows(&ds)?.iter().map(|d| !d).collect())
        }
    };
    let o = SweepOptions {
        qs: a.q.clone(),
        seeds: (0..a.seeds).collect(),
        base: options(t, 1.0, 0),
        clean_rows,
    };
    let summary = qbc_train::sweep(&ds, &a.out, &o, &Bar::new(t.json), stop)?;
    if t.json {
        print_json(&summary)?;
    } else {
        let mut w = std::io::stdout().lock();
        writeln!(w, "{}", summary.markdown())?;
        match summary.best_q {
            Some(q) => writeln!(
                w,
                "best q: {q} (lowest median test NLL over the seeds); table in {}",
                a.out.join("sweep.md").display()
            )?,
            None => writeln!(w, "no run has a held-out NLL: no best q")?,
        }
    }
    // Some runs diverged while the others trained: exit 3, as for logs that failed alone.
    match summary.runs.iter().any(|r| r.diverged.is_some()) {
        true => Ok(Outcome::Partial),
        false => Ok(Outcome::Success),
    }
}
