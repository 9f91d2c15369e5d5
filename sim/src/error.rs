//! The error type of the simulator.

use std::path::PathBuf;

/// What can go wrong while simulating, writing logs or driving a policy.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A log could not be written.
    #[error(transparent)]
    Ingest(#[from] qbc_ingest::Error),
    /// A truth file or dataset could not be written or read.
    #[error(transparent)]
    Dataset(#[from] qbc_schemas::Error),
    /// The policy could not be loaded or run.
    #[error(transparent)]
    Train(#[from] qbc_train::Error),
    /// A tensor operation failed.
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    /// A frame could not be coded.
    #[error("camera frame: {0}")]
    Image(String),
    /// A folder could not be made.
    #[error("{}: {source}", path.display())]
    Io {
        /// The folder.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The options do not fit.
    #[error("{0}")]
    Options(String),
    /// Simulating or closed-loop driving was stopped (Ctrl-C) before it ended; the text says
    /// what was being done and what was kept.
    #[error("interrupted (Ctrl-C) {0}")]
    Interrupted(String),
    /// The driver gave a command that cannot be driven.
    #[error("{0}")]
    Command(String),
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, Error>;
