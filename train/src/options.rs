//! The options of a training run; [`TrainOptions::default`] is the paper's setting.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::policy::PolicyConfig;

/// Training options; [`TrainOptions::default`] is the paper's setting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    /// Tsallis q (1 = ordinary behavioral cloning).
    pub q: f64,
    /// Adam learning rate.
    pub lr: f64,
    /// Frames per step.
    pub batch_size: usize,
    /// Passes over the training frames.
    pub epochs: usize,
    /// Seed of the split, the initial weights and the shuffles.
    pub seed: u64,
    /// Fraction of episodes held out (when `test_episodes` is not given).
    pub test_fraction: f64,
    /// Episodes held out.
    pub test_episodes: Option<Vec<u64>>,
    /// The network.
    pub policy: PolicyConfig,
    /// Continue the run in the output folder from its last complete epoch (how this
    /// invocation runs: not saved in `config.json`).
    #[serde(skip)]
    pub resume: bool,
    /// Refuse datasets whose decoded frames need more bytes than this (not saved).
    #[serde(skip, default = "default_max_memory")]
    pub max_memory: u64,
    /// The code that runs, written into `config.json` beside the options.
    #[serde(skip)]
    pub provenance: Provenance,
}

/// 16 GiB of decoded frames: the paper's 21 137 frames take 0.6 GiB.
fn default_max_memory() -> u64 {
    16 << 30
}

impl TrainOptions {
    /// Checks the values that no dataset can make valid; the message names the flag.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Options(m));
        crate::q_log::check_q(self.q).map_err(Error::Options)?;
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad(format!("--lr must be positive, got {}", self.lr));
        }
        if self.batch_size == 0 {
            return bad("--batch-size must be at least 1".into());
        }
        if self.epochs == 0 {
            return bad("--epochs must be at least 1".into());
        }
        if !(0.0..1.0).contains(&self.test_fraction) {
            return bad(format!(
                "--test-fraction must be in [0, 1), got {}",
                self.test_fraction
            ));
        }
        Ok(())
    }

    /// Whether a run with `saved` options can be continued with these: the same but for the
    /// epoch count (a resume may extend a run) and for how this invocation runs.
    pub fn same_run(&self, saved: &TrainOptions) -> bool {
        let run_part = |o: &TrainOptions| TrainOptions {
            epochs: 0,
            resume: false,
            max_memory: 0,
            provenance: Provenance::default(),
            policy: o.policy.without_kernels(),
            ..o.clone()
        };
        run_part(self) == run_part(saved)
    }
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions {
            q: 0.8,
            lr: 1e-5,
            batch_size: 512,
            epochs: 100,
            seed: 0,
            test_fraction: 0.1,
            test_episodes: None,
            policy: PolicyConfig::paper(),
            resume: false,
            max_memory: default_max_memory(),
            provenance: Provenance::default(),
        }
    }
}

/// Which code wrote a run (DESIGN §6: runs name their code version).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Provenance {
    /// qbc version.
    pub qbc_version: String,
    /// Git commit qbc was built from (empty when built outside a checkout). The binary knows
    /// it (its build script), so that a commit does not rebuild the stages.
    #[serde(default)]
    pub git_commit: String,
}

impl Default for Provenance {
    fn default() -> Self {
        Provenance {
            qbc_version: env!("CARGO_PKG_VERSION").into(),
            git_commit: String::new(),
        }
    }
}
