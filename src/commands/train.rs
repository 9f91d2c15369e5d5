//! `qbc train DATASET -o RUN`.

use std::io::Write;
use std::sync::atomic::AtomicBool;

use indicatif::{ProgressBar, ProgressStyle};

use qbc_train::{EpochMetrics, TrainOptions, TrainProgress};

use crate::cli::TrainArgs;
use crate::commands::{Outcome, print_json};

struct Bar(ProgressBar);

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

pub fn run(a: &TrainArgs) -> anyhow::Result<Outcome> {
    let o = TrainOptions {
        q: a.q,
        lr: a.lr,
        batch_size: a.batch_size,
        epochs: a.epochs,
        seed: a.seed,
        test_fraction: a.test_fraction,
        test_episodes: a.test_episodes.clone(),
        ..TrainOptions::default()
    };
    let bar = if a.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(0)
    };
    bar.set_style(ProgressStyle::with_template(
        "{msg} [{bar:30}] {pos}/{len} steps {elapsed_precise} (eta {eta})",
    )?);
    // A killed run keeps its last complete epoch: every checkpoint file is replaced atomically.
    let never = AtomicBool::new(false);
    let max_memory = (a.max_memory_gb * (1u64 << 30) as f64) as u64;
    let report = qbc_train::train(
        &a.dataset,
        &a.out,
        &o,
        a.resume,
        max_memory,
        &Bar(bar.clone()),
        &never,
    )?;
    bar.finish_and_clear();
    if a.json {
        print_json(&report)?;
    } else if let Some(last) = report.metrics.last() {
        let mb = report.frame_bytes as f64 / (1u64 << 20) as f64;
        writeln!(
            std::io::stdout(),
            "decoded frames held in memory: {mb:.1} MiB"
        )?;
        let test = last.test_nll.map_or("-".into(), |t| format!("{t:.4}"));
        writeln!(
            std::io::stdout(),
            "{}: {} epochs, final test NLL {test}, mean rho {:.3}",
            report.run,
            last.epoch,
            last.mean_rho
        )?;
    }
    Ok(Outcome::Success)
}
