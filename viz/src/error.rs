//! The error type of the visualisation stage.

/// What can go wrong while computing attention maps or logging to Rerun.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The dataset or a scores file could not be read or written.
    #[error(transparent)]
    Dataset(#[from] qbc_schemas::Error),
    /// The policy could not be loaded or run.
    #[error(transparent)]
    Train(#[from] qbc_train::Error),
    /// A tensor operation failed.
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    /// The recording could not be created, sent or saved.
    #[error("rerun: {0}")]
    Rerun(String),
    /// The options do not fit the dataset.
    #[error("{0}")]
    Options(String),
    /// Logging was stopped (Ctrl-C); the text says what was not written.
    #[error("interrupted (Ctrl-C) while logging: {0}")]
    Interrupted(String),
}

impl From<rerun::RecordingStreamError> for Error {
    fn from(e: rerun::RecordingStreamError) -> Self {
        Error::Rerun(e.to_string())
    }
}

impl From<rerun::sink::SinkFlushError> for Error {
    fn from(e: rerun::sink::SinkFlushError) -> Self {
        Error::Rerun(e.to_string())
    }
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, Error>;
