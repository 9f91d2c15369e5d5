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
//! - [`conv`] and [`norm`], the CPU fast path: convolutions on direct AVX-512 kernels (GEMM
//!   where those do not apply) and a fused InstanceNorm + ReLU, as candle custom ops with their
//!   own backward; the policy runs its whole convolutional trunk as one such op (candle's
//!   kernels stay as the tested reference, [`Policy::reference`]);
//! - [`plot`], the PNG charts (learning curves, the q sweep, the curation report's).
//!
//! ```no_run
//! use qbc_train::{TrainOptions, train, Silent};
//! let stop = std::sync::atomic::AtomicBool::new(false);
//! let o = TrainOptions { q: 0.8, epochs: 5, ..TrainOptions::default() };
//! let report = train("dataset".as_ref(), "run".as_ref(), &o, false, 8 << 30, &Silent, &stop)?;
//! println!("test NLL {:?}", report.metrics.last().and_then(|m| m.test_nll));
//! # Ok::<(), qbc_train::Error>(())
//! ```
#![warn(missing_docs)]

mod adam;
pub mod conv;
mod cpu;
mod data;
#[cfg(target_arch = "x86_64")]
mod direct;
mod error;
pub mod norm;
pub mod plot;
mod policy;
mod predict;
mod q_log;
mod sweep;
mod trainer;
mod trunk;

pub use adam::{Adam, AdamConfig};
pub use data::Frames;
pub use error::{Error, Result};
pub use policy::{ConvSpec, Gaussian, Policy, PolicyConfig};
pub use predict::predict;
pub use q_log::{q_log, q_log_scalar, q_loss, rho, rho_scalar};
pub use sweep::{QScore, SweepOptions, SweepRun, SweepSummary, sweep};
pub use trainer::{
    CONFIG, EpochMetrics, LEARNING_CURVE, METRICS, MODEL, RunConfig, Silent, TrainOptions,
    TrainProgress, TrainReport, learning_curve, load_run, read_run_config, split, train,
};
