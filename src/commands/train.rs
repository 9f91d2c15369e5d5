//! `qbc train DATASET -o RUN` and `qbc sweep DATASET -o DIR`.

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};

use indicatif::{ProgressBar, ProgressStyle};

use qbc_train::{EpochMetrics, SweepOptions, TrainOptions, TrainProgress};

use crate::cli::{SweepArgs, TrainArgs, TrainingArgs};
use crate::commands::{Outcome, print_json};

/// Training progress as a bar with ETA and a line per epoch.
pub struct Bar(pub ProgressBar);

impl TrainProgress for Bar {
    fn epoch_start(&self, epoch: usize, steps: usize) {
        self.0.set_position(0);
        self.0.set_length(steps as u64);
        self.0.set_message(format!("epoch {epoch}"));
    }
    fn step(&self) {
        self.0.inc(1);
    }
    fn epoch_done(&self, m: &EpochMetrics) {
        let test = m.test_nll.map_or("-".into(), |t| format!("{t:.4}"));
        self.0.println(format!(
            "epoch {:>3}: loss {:.4}  train NLL {:.4}  test NLL {test}  mean rho {:.3}  ({:.1} s)",
            m.epoch, m.train_loss, m.train_nll, m.mean_rho, m.seconds
        ));
    }
}

fn options(t: &TrainingArgs, q: f64, seed: u64) -> TrainOptions {
    TrainOptions {
        q,
        lr: t.lr,
        batch_size: t.batch_size,
        epochs: t.epochs,
        seed,
        test_fraction: t.test_fraction,
        test_episodes: t.test_episodes.clone(),
        ..TrainOptions::default()
    }
}

/// The progress bar of training (hidden with `quiet`).
pub fn bar(quiet: bool) -> anyhow::Result<ProgressBar> {
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(0)
    };
    bar.set_style(ProgressStyle::with_template(
        "{msg} [{bar:30}] {pos}/{len} steps {elapsed_precise} (eta {eta})",
    )?);
    Ok(bar)
}

/// Set by Ctrl-C: training stops after the current step and keeps its last complete epoch.
static STOP: AtomicBool = AtomicBool::new(false);

/// Installs the Ctrl-C handler; a second Ctrl-C exits at once (the checkpoint files are
/// replaced atomically, so even that loses no complete epoch).
pub fn stop_on_ctrl_c() -> anyhow::Result<&'static AtomicBool> {
    ctrlc::set_handler(|| {
        if STOP.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
    })?;
    Ok(&STOP)
}

/// The exit of an interrupted run: 130, as shells report SIGINT.
pub fn interrupted(what: &str) -> anyhow::Result<Outcome> {
    eprintln!("qbc: interrupted; {what} keeps its last complete epoch, continue with --resume");
    Ok(Outcome::Interrupted)
}

fn max_memory(t: &TrainingArgs) -> u64 {
    (t.max_memory_gb * (1u64 << 30) as f64) as u64
}

pub fn run(a: &TrainArgs) -> anyhow::Result<Outcome> {
    let t = &a.training;
    let bar = bar(t.json)?;
    let stop = stop_on_ctrl_c()?;
    let o = options(t, a.q, a.seed);
    let report = qbc_train::train(
        &a.dataset,
        &a.out,
        &o,
        t.resume,
        max_memory(t),
        &Bar(bar.clone()),
        stop,
    )?;
    bar.finish_and_clear();
    if report.interrupted {
        return interrupted(&report.run);
    }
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
    }
    Ok(Outcome::Success)
}

pub fn sweep(a: &SweepArgs) -> anyhow::Result<Outcome> {
    let t = &a.training;
    let bar = bar(t.json)?;
    let stop = stop_on_ctrl_c()?;
    let o = SweepOptions {
        qs: a.q.clone(),
        seeds: (0..a.seeds).collect(),
        base: options(t, 1.0, 0),
    };
    let result = qbc_train::sweep(
        &a.dataset,
        &a.out,
        &o,
        t.resume,
        max_memory(t),
        &Bar(bar.clone()),
        stop,
    );
    let summary = match result {
        Err(_) if stop.load(Ordering::SeqCst) => return interrupted("every run of the sweep"),
        other => other?,
    };
    bar.finish_and_clear();
    if t.json {
        print_json(&summary)?;
    } else {
        let mut w = std::io::stdout().lock();
        writeln!(w, "{}", summary.markdown())?;
        match summary.best_q {
            Some(q) => writeln!(
                w,
                "best q: {q} (lowest mean test NLL); table in {}",
                a.out.join("sweep.md").display()
            )?,
            None => writeln!(w, "no run had held-out episodes: no best q")?,
        }
    }
    Ok(Outcome::Success)
}
