//! # qbc-viz: what the policy saw
//!
//! In: a dataset, and optionally a trained run and its scores. Out: attention maps, and Rerun
//! recordings (an `.rrd` file, a running viewer, or one started for them). The only crate that
//! depends on `rerun`.
//! - [`attention`] and [`attention_maps`], re-exported from [`qbc_train::attention`]:
//!   VisualBackProp (Bojarski et al.) and the paper's modified form, the four variants of its
//!   Fig. 10, and the share of a map's mass inside a mask. They live with the policy whose
//!   activations they read, so that the curation report (a stage below this one) can show
//!   them too;
//! - [`drive`]: closed-loop drives on the same layout (`qbc drive --save`);
//! - [`timeline`]: the Rerun timelines of a dataset ([`timeline::log_dataset`]): frames,
//!   actions recorded and predicted, ρ, weights and flags, attention overlays, a blueprint.
//!
//! ```no_run
//! use qbc_viz::{attention::{Backprojection, Variant}, attention_maps};
//! let run = qbc_train::Run::open("run".as_ref())?;
//! let frames = candle_core::Tensor::zeros((2, 3, 96, 96), candle_core::DType::U8, &candle_core::Device::Cpu)?;
//! let net = Backprojection::of(&run.policy)?;
//! let maps = attention_maps(&run.policy, &net, &frames, &Variant::ALL)?;
//! println!("{}x{}", maps[0][0].height, maps[0][0].width);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![warn(missing_docs)]
#![forbid(unsafe_code)]

pub mod curves;
pub mod drive;
mod error;
pub mod timeline;

pub use error::{Error, Result};
pub use qbc_train::attention::{self, attention_maps};
