//! The error type of the training stage.

use std::path::PathBuf;

/// What can go wrong while training.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The dataset could not be read.
    #[error(transparent)]
    Dataset(#[from] qbc_schemas::Error),
    /// A tensor operation failed.
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    /// A run-folder file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// `config.json` or `state.json` is unusable.
    #[error("{path}: {message}")]
    Run {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The decoded frames would not fit in the memory allowed.
    #[error(
        "the decoded frames need {need} bytes, more than the {limit} allowed (--max-memory-gb)"
    )]
    TooLarge {
        /// Bytes needed.
        need: u64,
        /// Bytes allowed.
        limit: u64,
    },
    /// A chart could not be drawn.
    #[error("plot: {0}")]
    Plot(String),
    /// Training was stopped (Ctrl-C) before its last epoch; the run keeps its last complete
    /// epoch and `--resume` continues it.
    #[error("{}: interrupted; the run keeps its last complete epoch, continue with --resume", run.display())]
    Interrupted {
        /// The run folder.
        run: PathBuf,
    },
    /// Training stopped being a number (too large a learning rate): the run keeps its last
    /// complete epoch, if any, whose checkpoint a NaN would have made unreadable.
    #[error("{}: {message}", run.display())]
    Diverged {
        /// The run folder.
        run: PathBuf,
        /// What went non-finite, where, and what the run keeps.
        message: String,
    },
    /// The options do not fit the dataset.
    #[error("{0}")]
    Options(String),
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Error {
        let path = path.into();
        move |source| Error::Io { path, source }
    }
}
