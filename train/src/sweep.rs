//! The q sweep of the paper (Fig. 6): every q of a grid with several seeds, scored by the
//! ordinary NLL of the held-out episodes, summarised per q as mean ± std, median and each
//! seed's value, and the best q.
//!
//! The best q is the one with the lowest *median*: each seed holds out other episodes, and one
//! seed whose held-out set happens to contain a bad drive (a no-stop drive's NLL is in the
//! hundreds where clean drives score about −3) would otherwise decide the mean alone.

use std::path::Path;
use std::sync::atomic::AtomicBool;

use serde::Serialize;

use qbc_schemas::{Dataset, EpisodeMeta, Progress, Silent, write_atomic};

use crate::checkpoint::Run;
use crate::error::{Error, Result};
use crate::options::TrainOptions;
use crate::plot;
use crate::predict::predict_episodes;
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
    /// Per dataset row, whether its recorded action is a clean demonstration (from ground
    /// truth): each run is then also scored on the clean frames of its held-out episodes, which
    /// a bad drive held out cannot dominate.
    pub clean_rows: Option<Vec<bool>>,
}

impl Default for SweepOptions {
    fn default() -> Self {
        SweepOptions {
            qs: (1..=10).rev().map(|i| i as f64 / 10.0).collect(),
            seeds: vec![0, 1, 2],
            base: TrainOptions::default(),
            clean_rows: None,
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
    /// NLL of the held-out frames whose action is clean (with [`SweepOptions::clean_rows`]).
    pub clean_test_nll: Option<f64>,
    /// Its run folder.
    pub run: String,
    /// Why it stopped early when its training diverged ([`Error::Diverged`]); it then has no
    /// test NLL and its q is scored by the other seeds.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub diverged: Option<String>,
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
    /// Median test NLL over the seeds (what the best q is chosen by).
    pub median: f64,
    /// Each seed's test NLL, in seed order.
    pub per_seed: Vec<(u64, f64)>,
    /// Seeds with a test NLL.
    pub runs: usize,
    /// Median of the seeds' clean held-out NLL (with [`SweepOptions::clean_rows`]).
    pub clean_median: Option<f64>,
}

/// The result of a sweep.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SweepSummary {
    /// Every run.
    pub runs: Vec<SweepRun>,
    /// Per q, in grid order.
    pub scores: Vec<QScore>,
    /// The q with the lowest median test NLL.
    pub best_q: Option<f64>,
}

impl SweepSummary {
    /// The table as Markdown.
    pub fn markdown(&self) -> String {
        let clean = self.scores.iter().any(|s| s.clean_median.is_some());
        let mut md = String::from("| q | test NLL (mean ± std) | median | per seed |");
        md.push_str(match clean {
            true => " clean held-out NLL (median) |\n|---|---|---|---|---|\n",
            false => "\n|---|---|---|---|\n",
        });
        for s in &self.scores {
            let best = if Some(s.q) == self.best_q {
                " **best**"
            } else {
                ""
            };
            let seeds: Vec<String> = s
                .per_seed
                .iter()
                .map(|(seed, v)| format!("{seed}: {v:.4}"))
                .collect();
            md.push_str(&format!(
                "| {} | {:.4} ± {:.4} | {:.4}{best} | {} |",
                s.q,
                s.mean,
                s.std,
                s.median,
                seeds.join(", ")
            ));
            if clean {
                let c = s.clean_median.map_or("-".into(), |v| format!("{v:.4}"));
                md.push_str(&format!(" {c} |"));
            }
            md.push('\n');
        }
        for r in self.runs.iter().filter(|r| r.diverged.is_some()) {
            let why = r.diverged.as_deref().unwrap_or_default();
            md.push_str(&format!("\nq = {} seed {} diverged: {why}\n", r.q, r.seed));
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

/// The NLL of the run's held-out frames whose action is clean (`clean` per dataset row);
/// `None` when it held out none.
fn clean_test_nll(
    ds: &Dataset,
    run_dir: &Path,
    clean: &[bool],
    batch_size: usize,
) -> Result<Option<f64>> {
    if clean.len() as u64 != ds.info.total_frames {
        return Err(Error::Options(format!(
            "the truth covers {} frames, the dataset has {}",
            clean.len(),
            ds.info.total_frames
        )));
    }
    let run = Run::open(run_dir)?;
    let held_out: Vec<EpisodeMeta> = (ds.episodes.iter())
        .filter(|e| run.config.test_episodes.contains(&e.episode_index))
        .cloned()
        .collect();
    let predictions = predict_episodes(ds, &held_out, &run, batch_size, &Silent)?;
    let logp: Vec<f64> = predictions
        .iter()
        .filter(|p| clean.get(p.index as usize).copied().unwrap_or(false))
        .map(|p| p.logp as f64)
        .collect();
    Ok((!logp.is_empty()).then(|| -logp.iter().sum::<f64>() / logp.len() as f64))
}

/// The median of finite values (the mean of the middle two for an even count).
fn median(values: &[f64]) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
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
    // Every q is checked before the first run trains, not when its turn comes.
    for &q in &o.qs {
        crate::q_log::check_q(q).map_err(Error::Options)?;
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
            // A q small enough to diverge (the paper's q = 0.6 collapses) is a finding of
            // the sweep, not the end of it: the run is kept without a test NLL.
            let (test_nll, clean_test_nll, diverged) =
                match train(ds, &run, &opts, progress, &Silent, stop) {
                    Err(e @ Error::Diverged { .. }) => (None, None, Some(e.to_string())),
                    report => {
                        let test_nll = report?.metrics.last().and_then(|m| m.test_nll);
                        let clean = match &o.clean_rows {
                            Some(clean) => clean_test_nll(ds, &run, clean, o.base.batch_size)?,
                            None => None,
                        };
                        (test_nll, clean, None)
                    }
                };
            runs.push(SweepRun {
                q,
                seed,
                test_nll,
                clean_test_nll,
                run: run.display().to_string(),
                diverged,
            });
        }
    }
    let scores: Vec<QScore> = o
        .qs
        .iter()
        .filter_map(|&q| {
            let per_seed: Vec<(u64, f64)> = runs
                .iter()
                .filter(|r| r.q == q)
                .filter_map(|r| Some((r.seed, r.test_nll?)))
                .collect();
            let nll: Vec<f64> = per_seed.iter().map(|(_, v)| *v).collect();
            let n = nll.len();
            (n > 0).then(|| {
                let mean = nll.iter().sum::<f64>() / n as f64;
                let std = (nll.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
                let clean: Vec<f64> = runs
                    .iter()
                    .filter(|r| r.q == q)
                    .filter_map(|r| r.clean_test_nll)
                    .collect();
                QScore {
                    q,
                    mean,
                    std,
                    median: median(&nll),
                    per_seed,
                    runs: n,
                    clean_median: (!clean.is_empty()).then(|| median(&clean)),
                }
            })
        })
        .collect();
    let best_q = scores
        .iter()
        .min_by(|a, b| a.median.total_cmp(&b.median))
        .map(|s| s.q);
    let summary = SweepSummary {
        runs,
        scores,
        best_q,
    };
    let mut csv = String::from("q,seed,test_nll,clean_test_nll,run\n");
    let value = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.6}"));
    for r in &summary.runs {
        csv.push_str(&format!(
            "{},{},{},{},{}\n",
            r.q,
            r.seed,
            value(r.test_nll),
            value(r.clean_test_nll),
            r.run
        ));
    }
    write_atomic(&out.join("sweep.csv"), csv.as_bytes())?;
    write_atomic(&out.join("sweep.md"), summary.markdown().as_bytes())?;
    write_atomic(&out.join("sweep.png"), &summary.plot()?)?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_median_ignores_one_seeds_unlucky_split() {
        assert_eq!(median(&[-2.8, 110.0, -3.4]), -2.8);
        assert_eq!(median(&[1.0, 2.0, 4.0, 10.0]), 3.0);
        assert!(median(&[]).is_nan());
    }
}
