//! # qbc-train: Tsallis q-BC training of the paper's driving policy
//!
//! In: a [`qbc_schemas`] dataset. Out: a run folder with `model.safetensors` (PyTorch
//! `state_dict` names), `config.json`, `metrics.csv` with `learning_curve.png`, and what `--resume`
//! needs.
//! - [`Policy`], built from a [`PolicyConfig`] (the paper's by default) and a `VarBuilder`;
//! - [`q_loss`], `L_q = −mean(ln_q π(a|s))`, ordinary BC at q = 1, and the weight [`rho`];
//! - [`train`], the loop: episode split, seeded shuffles, Adam, a checkpoint per epoch;
//! - [`sweep`], a grid of q × seeds scored by held-out NLL;
//! - [`predict`], the trained policy on every frame of a dataset;
//! - [`Run`], a trained policy opened from its run folder (`checkpoint.rs` owns the folder);
//! - the CPU fast path: [`conv`] (direct AVX-512 kernels, GEMM where those do not apply) and
//!   [`norm`] (a fused InstanceNorm + ReLU), as candle custom ops with their own backward; the
//!   policy runs its whole convolutional trunk as one such op. Which set runs is explicit,
//!   [`Kernels`] (candle's own kernels stay as the tested reference, [`Kernels::Candle`]);
//! - [`attention`], VisualBackProp and the paper's modified form: where the policy looks;
//! - [`plot`], the PNG charts (learning curves, the q sweep, the curation report's).
//!
//! ```no_run
//! use qbc_schemas::{Dataset, Silent};
//! use qbc_train::{TrainOptions, train};
//! let stop = std::sync::atomic::AtomicBool::new(false);
//! let o = TrainOptions { q: 0.8, epochs: 5, ..TrainOptions::default() };
//! let ds = Dataset::open("dataset".as_ref())?;
//! let report = train(&ds, "run".as_ref(), &o, &Silent, &Silent, &stop)?;
//! println!("test NLL {:?}", report.metrics.last().and_then(|m| m.test_nll));
//! # Ok::<(), qbc_train::Error>(())
//! ```
#![warn(missing_docs)]

mod adam;
pub mod attention;
mod checkpoint;
pub mod conv;
mod cpu;
mod data;
mod error;
mod kernels;
mod metrics;
pub mod norm;
mod options;
pub mod plot;
mod policy;
mod predict;
mod q_log;
mod sweep;
mod trainer;
mod trunk;

pub use adam::{Adam, AdamConfig};
pub use checkpoint::{CONFIG, LEARNING_CURVE, METRICS, MODEL, Run, RunConfig};
pub use conv::ConvSpec;
pub use data::{Frames, hwc_to_chw};
pub use error::{Error, Result};
pub use kernels::Kernels;
pub use metrics::{Curves, EpochMetrics, StepMetrics, learning_curve};
pub use options::{Provenance, TrainOptions};
pub use policy::{Activations, Gaussian, Policy, PolicyConfig};
pub use predict::{predict, predict_each, predict_episodes};
pub use q_log::{check_q, q_log, q_log_scalar, q_loss, rho, rho_scalar};
pub use sweep::{QScore, SweepOptions, SweepRun, SweepSummary, sweep};
pub use trainer::{TrainReport, split, train};
