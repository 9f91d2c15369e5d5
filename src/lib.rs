//! # qbc: the pipelines that wire several stages
//!
//! The stages are crates of their own (`qbc-schemas`, `qbc-ingest`, `qbc-train`,
//! `qbc-curate`); this library holds what runs several of them in a row, so that the `qbc`
//! binary only parses arguments and prints:
//! - [`demo`], the main job on a built-in default;
//! - [`provenance`], the code version written into every run.
#![warn(missing_docs)]
#![forbid(unsafe_code)]

pub mod demo;

/// This build of qbc: its version and the git commit it was built from (empty outside a
/// checkout), for `config.json`.
pub fn provenance() -> qbc_train::Provenance {
    qbc_train::Provenance {
        qbc_version: env!("CARGO_PKG_VERSION").into(),
        git_commit: env!("QBC_GIT_COMMIT").into(),
    }
}
