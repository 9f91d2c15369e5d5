//! The error type of the dataset layer.

use std::path::PathBuf;

/// Everything that can go wrong reading or writing a dataset.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A Parquet file could not be read or written.
    #[error("{path}: {source}")]
    Parquet {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: parquet::errors::ParquetError,
    },
    /// Arrow rejected a batch (a bug in qbc's schema code, or a foreign file).
    #[error("arrow: {0}")]
    Arrow(#[from] arrow::error::ArrowError),
    /// JSON metadata could not be parsed.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: serde_json::Error,
    },
    /// The dataset breaks the layout contract.
    #[error("{path}: {message}")]
    Layout {
        /// The file or folder.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A stored image could not be decoded or encoded.
    #[error("image: {0}")]
    Image(#[from] image::ImageError),
    /// New episodes do not fit the dataset they are appended to.
    #[error("incompatible episodes: {0}")]
    Incompatible(String),
    /// A stored frame's PNG header gives another size than the dataset declares.
    #[error("frame is {}x{} pixels, the dataset declares {}x{}", found.1, found.0, declared.1, declared.0)]
    FrameSize {
        /// `(height, width)` in the PNG header.
        found: (u32, u32),
        /// `(height, width)` in `meta/info.json`.
        declared: (u32, u32),
    },
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Error {
        let path = path.into();
        move |source| Error::Io { path, source }
    }
    /// A Parquet error on `path`.
    pub fn parquet(
        path: impl Into<PathBuf>,
    ) -> impl FnOnce(parquet::errors::ParquetError) -> Error {
        let path = path.into();
        move |source| Error::Parquet { path, source }
    }
    /// A layout violation at `path`.
    pub fn layout(path: impl Into<PathBuf>, message: impl Into<String>) -> Error {
        Error::Layout {
            path: path.into(),
            message: message.into(),
        }
    }
}
