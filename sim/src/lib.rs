//! # qbc-sim: the paper's course, simulated; logs like the real chair's; policies judged in
//! closed loop
//!
//! In: options (and for closed loop, a trained run). Out: ROS 2 MCAP logs with their ground
//! truth, and closed-loop metrics.
//! - [`course`]: the rectangular loop corridor with shelves of coloured objects, the stop sign
//!   and the stop lines, and the 8 start patterns;
//! - [`render`]: the forward camera, ray cast at 320×240, with the sign's box for the truth;
//! - [`chair`]: unicycle kinematics at 50 Hz with the stick's dead zone and wall contacts;
//! - [`driver`]: a human-like driver (pure pursuit, delay, correlated noise, the 3 s stop) and
//!   the injected wrong operations (zigzag, no-stop);
//! - [`record`]: drives written as logs (`qbc sim`), each with `*.truth.json` beside it;
//! - [`example`]: a far simpler world (a stripe and a red disk) for small, fast test logs;
//! - [`closed_loop`]: a policy (or any [`closed_loop::Controller`]) drives the chair from each
//!   start, seeing frames exactly as ingest makes them; success, stop error, crossings,
//!   contacts, lateral RMS, jitter and the attention on the sign (`qbc drive`).
//!
//! ```no_run
//! use qbc_sim::record::{SimOptions, write_logs};
//! let stop = std::sync::atomic::AtomicBool::new(false);
//! let logs = write_logs("logs".as_ref(), &SimOptions::default(), &qbc_schemas::Silent, &stop)?;
//! println!("{} drives", logs.len());
//! # Ok::<(), qbc_sim::Error>(())
//! ```
#![warn(missing_docs)]
#![forbid(unsafe_code)]

pub mod chair;
pub mod closed_loop;
pub mod course;
pub mod driver;
mod error;
pub mod example;
pub mod record;
pub mod render;

pub use error::{Error, Result};
