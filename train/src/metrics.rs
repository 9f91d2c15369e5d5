//! What a run measures per epoch, as `metrics.csv` and as the learning-curve chart.

use qbc_schemas::Silent;
use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::plot;

/// One epoch's numbers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpochMetrics {
    /// 1-based epoch.
    pub epoch: usize,
    /// Mean `L_q` over the epoch's steps.
    pub train_loss: f64,
    /// Mean `−logp` of the training frames seen.
    pub train_nll: f64,
    /// Mean `−logp` of the held-out frames after the epoch (the paper's score).
    pub test_nll: Option<f64>,
    /// Mean ρ of the training frames seen.
    pub mean_rho: f64,
    /// Wall time of the epoch.
    pub seconds: f64,
}

impl std::fmt::Display for EpochMetrics {
    /// The line a front end shows when the epoch is done.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let test = self.test_nll.map_or("-".into(), |t| format!("{t:.4}"));
        write!(
            f,
            "epoch {:>3}: loss {:.4}  train NLL {:.4}  test NLL {test}  mean rho {:.3}  ({:.1} s)",
            self.epoch, self.train_loss, self.train_nll, self.mean_rho, self.seconds
        )
    }
}

/// One Adam step's numbers, for a live learning curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepMetrics {
    /// 1-based epoch the step belongs to.
    pub epoch: usize,
    /// 1-based step count since the run began (resumed runs continue it).
    pub step: u64,
    /// `L_q` of the step's batch.
    pub loss: f64,
    /// Mean `−logp` of the batch.
    pub nll: f64,
    /// Mean ρ of the batch.
    pub mean_rho: f64,
}

/// Where a run's learning curves go while it trains (a live chart, a recording): every step's
/// numbers and every epoch's. [`Silent`] drops them.
pub trait Curves {
    /// After each Adam step.
    fn step(&self, s: &StepMetrics);
    /// After each epoch (and, on resume, for every epoch already done).
    fn epoch(&self, m: &EpochMetrics);
}

impl Curves for Silent {
    fn step(&self, _: &StepMetrics) {}
    fn epoch(&self, _: &EpochMetrics) {}
}

/// `metrics.csv`: a header and one row per epoch (the test NLL empty when nothing is held out).
pub(crate) fn metrics_csv(metrics: &[EpochMetrics]) -> String {
    let mut csv = String::from("epoch,train_loss,train_nll,test_nll,mean_rho,seconds\n");
    for m in metrics {
        let test = m.test_nll.map_or(String::new(), |t| format!("{t:.6}"));
        csv.push_str(&format!(
            "{},{:.6},{:.6},{test},{:.6},{:.3}\n",
            m.epoch, m.train_loss, m.train_nll, m.mean_rho, m.seconds
        ));
    }
    csv
}

/// The learning curves of a run at `q` as a PNG: losses per epoch on the left, mean ρ on the
/// right.
pub fn learning_curve(metrics: &[EpochMetrics], q: f64) -> Result<Vec<u8>> {
    let series = |name: &str, color, y: &dyn Fn(&EpochMetrics) -> Option<f64>| plot::Series {
        name: name.into(),
        points: metrics
            .iter()
            .filter_map(|m| Some((m.epoch as f64, y(m)?)))
            .collect(),
        color,
    };
    // Under q < 1 the NLL of all training frames may rise while L_q falls: the noisy frames'
    // weight ρ shrinks, so the policy stops paying for them and their NLL grows. The legend
    // says so, as a reader of the curve would otherwise suspect a bug.
    let nll = if q < 1.0 {
        "train NLL, every frame (may rise: q < 1 lets noisy frames go)"
    } else {
        "train NLL"
    };
    let losses = plot::LineChart {
        title: "Learning curves".into(),
        x_label: "epoch".into(),
        y_label: "nats per frame".into(),
        series: vec![
            series("train loss L_q", plot::PALETTE[0], &|m| Some(m.train_loss)),
            series(nll, plot::PALETTE[1], &|m| Some(m.train_nll)),
            series("test NLL", plot::PALETTE[2], &|m| m.test_nll),
        ],
        integer_x: true,
        ..Default::default()
    };
    let rho = plot::LineChart {
        title: "Mean weight ρ of the training frames".into(),
        x_label: "epoch".into(),
        y_label: "mean ρ".into(),
        series: vec![series("mean ρ", plot::PALETTE[4], &|m| Some(m.mean_rho))],
        integer_x: true,
        ..Default::default()
    };
    plot::png(
        1100,
        420,
        &[plot::Chart::Line(losses), plot::Chart::Line(rho)],
    )
}
