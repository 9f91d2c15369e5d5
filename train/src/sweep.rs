//! The q sweep of the paper (Fig. 6): every q of a grid with several seeds, scored by the
//! ordinary NLL of the held-out episodes, summarised as mean ± std per q and the best q.

use std::path::Path;
use std::sync::atomic::AtomicBool;

use serde::Serialize;

use qbc_schemas::{Dataset, Progress, Silent, write_atomic};

use crate::error::{Error, Result};
use crate::options::TrainOptions;
use crate::plot;
use crate::trainer::train;

/// What to sweep; [`SweepOptions::default`] is the paper's grid (q = 1.0 down to 0.1 by 0.1,
/// 3 seeds each, the paper's training).
#[derive(Debug, Clone, PartialEq)]
pub struct SweepOptions {
    /// The q values.
    pub qs: Vec<f64>,
    /// The seeds of each q.
    pub seeds: Vec<u64>,
    /// Everything else (its `q` and `seed` are replaced per run; with `resume`, finished runs
    /// are kept and unfinished ones continued).
    pub base: TrainOptions,
}

impl Default for SweepOptions {
    fn default() -> Self {
        SweepOptions {
            qs: (1..=10).rev().map(|i| i as f64 / 10.0).collect(),
            seeds: vec![0, 1, 2],
            base: TrainOptions::default(),
        }
    }
}

/// One run of the sweep.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SweepRun {
    /// Its q.
    pub q: f64,
    /// Its seed.
    pub seed: u64,
    /// Held-out NLL after the last epoch.
    pub test_nll: Option<f64>,
    /// Its run folder.
    pub run: String,
}

/// Test NLL statistics of one q.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct QScore {
    /// The q.
    pub q: f64,
    /// Mean test NLL over the seeds.
    pub mean: f64,
    /// Population standard deviation over the seeds.
    pub std: f64,
    /// Seeds with a test NLL.
    pub runs: usize,
}

/// The result of a sweep.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SweepSummary {
    /// Every run.
    pub runs: Vec<SweepRun>,
    /// Per q, in grid order.
    pub scores: Vec<QScore>,
    /// The q with the lowest mean test NLL.
    pub best_q: Option<f64>,
}

impl SweepSummary {
    /// The table as Markdown.
    pub fn markdown(&self) -> String {
        let mut md = String::from("| q | test NLL (mean ± std) | seeds |\n|---|---|---|\n");
        for s in &self.scores {
            let best = if Some(s.q) == self.best_q {
                " **best**"
            } else {
                ""
            };
            md.push_str(&format!(
                "| {} | {:.4} ± {:.4}{best} | {} |\n",
                s.q, s.mean, s.std, s.runs
            ));
        }
        md
    }
}

impl SweepSummary {
    /// Test NLL mean ± std against q, the best q marked, as a PNG (the paper's Fig. 6).
    pub fn plot(&self) -> Result<Vec<u8>> {
        let mean = |s: &QScore| (s.q, s.mean);
        let chart = plot::LineChart {
            title: "q sweep: held-out NLL (mean ± std over seeds)".into(),
            x_label: "q".into(),
            y_label: "test NLL".into(),
            series: vec![plot::Series {
                name: String::new(),
                points: self.scores.iter().map(mean).collect(),
                color: plot::PALETTE[0],
            }],
            error_bars: self.scores.iter().map(|s| (s.q, s.mean, s.std)).collect(),
            marks: self
                .scores
                .iter()
                .filter(|s| Some(s.q) == self.best_q)
                .map(|s| (s.q, s.mean, format!(" best q = {}", s.q)))
                .collect(),
            ..Default::default()
        };
        plot::png(720, 480, &[plot::Chart::Line(chart)])
    }
}

/// Runs the sweep into `out/q<q>-seed<s>/`, writing `out/sweep.csv`, `out/sweep.md` and
/// `out/sweep.png`. `stop` ends it as it ends [`train`]: with [`Error::Interrupted`] naming
/// the run that was stopped.
pub fn sweep(
    ds: &Dataset,
    out: &Path,
    o: &SweepOptions,
    progress: &dyn Progress,
    stop: &AtomicBool,
) -> Result<SweepSummary> {
    if o.qs.is_empty() || o.seeds.is_empty() {
        return Err(Error::Options(
            "a sweep needs at least one q and one seed".into(),
        ));
    }
    let mut runs = Vec::new();
    for &q in &o.qs {
        for &seed in &o.seeds {
            let run = out.join(format!("q{q:.2}-seed{seed}"));
            let opts = TrainOptions {
                q,
                seed,
                ..o.base.clone()
            };
            let report = train(ds, &run, &opts, progress, &Silent, stop)?;
            runs.push(SweepRun {
                q,
                seed,
                test_nll: report.metrics.last().and_then(|m| m.test_nll),
                run: run.display().to_string(),
            });
        }
    }
    let scores: Vec<QScore> = o
        .qs
        .iter()
        .filter_map(|&q| {
            let nll: Vec<f64> = runs
                .iter()
                .filter(|r| r.q == q)
                .filter_map(|r| r.test_nll)
                .collect();
            let n = nll.len();
            (n > 0).then(|| {
                let mean = nll.iter().sum::<f64>() / n as f64;
                let std = (nll.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
                QScore {
                    q,
                    mean,
                    std,
                    runs: n,
                }
            })
        })
        .collect();
    let best_q = scores
        .iter()
        .min_by(|a, b| a.mean.total_cmp(&b.mean))
        .map(|s| s.q);
    let summary = SweepSummary {
        runs,
        scores,
        best_q,
    };
    let mut csv = String::from("q,seed,test_nll,run\n");
    for r in &summary.runs {
        csv.push_str(&format!(
            "{},{},{},{}\n",
            r.q,
            r.seed,
            r.test_nll.map_or(String::new(), |v| format!("{v:.6}")),
            r.run
        ));
    }
    write_atomic(&out.join("sweep.csv"), csv.as_bytes())?;
    write_atomic(&out.join("sweep.md"), summary.markdown().as_bytes())?;
    write_atomic(&out.join("sweep.png"), &summary.plot()?)?;
    Ok(summary)
}
