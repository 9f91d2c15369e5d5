//! The error type of the curation stage.

/// What can go wrong while scoring, reporting or exporting.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The dataset or a scores file could not be read or written.
    #[error(transparent)]
    Dataset(#[from] qbc_schemas::Error),
    /// The policy could not be loaded or run.
    #[error(transparent)]
    Train(#[from] qbc_train::Error),
    /// The search for each frame's nearest images in other episodes failed (candle's matrix
    /// product of the thumbnails).
    #[error("comparing each frame with the other episodes' nearest images: {0}")]
    Neighbours(#[source] candle_core::Error),
    /// The options do not fit.
    #[error("{0}")]
    Options(String),
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, Error>;
