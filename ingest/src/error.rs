//! Errors and soft faults of the ingest stage. Every variant names the file, and where known
//! the topic, offset or field, so a user can find the bad bytes.

use std::path::PathBuf;

/// A message that could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MsgError {
    /// The message ends before `field`.
    #[error("field {field} needs {need} bytes, {have} left")]
    Short {
        /// The field being read.
        field: &'static str,
        /// Bytes it needs.
        need: usize,
        /// Bytes present.
        have: usize,
    },
    /// A string is not UTF-8.
    #[error("field {0} is not UTF-8")]
    Utf8(&'static str),
    /// Unknown CDR encapsulation.
    #[error("unsupported CDR encapsulation {0:02x?}")]
    Encapsulation([u8; 2]),
    /// An image type was decoded as an action.
    #[error("not an action message type")]
    NotAnAction,
}

/// A hard error: the log (or the dataset) could not be converted.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Reading a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not a log qbc can read.
    #[error(
        "{path}: unknown format (no MCAP, ROS 1 bag v2.0 or SQLite magic; first bytes {head:02x?})"
    )]
    UnknownFormat {
        /// The file.
        path: PathBuf,
        /// Its first bytes.
        head: Vec<u8>,
    },
    /// The file is empty.
    #[error("{path}: empty file")]
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// The container is broken beyond recovery.
    #[error("{path}: at offset {offset}: {message}")]
    Container {
        /// The file.
        path: PathBuf,
        /// Byte offset of the bad record.
        offset: u64,
        /// What is wrong.
        message: String,
    },
    /// The rosbag2 `.db3` could not be queried.
    #[error("{path}: sqlite: {source}")]
    Sqlite {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: rusqlite::Error,
    },
    /// A rosbag2 `metadata.yaml` is unusable.
    #[error("{path}: {message}")]
    Metadata {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// No topic of the kind needed.
    #[error("{path}: no {what} topic (topics: {})", candidates.join(", "))]
    NoTopic {
        /// The log.
        path: PathBuf,
        /// `image` or `action`.
        what: &'static str,
        /// Every topic of the log with its type.
        candidates: Vec<String>,
    },
    /// Several topics fit and none is preferred.
    #[error("{path}: ambiguous {what} topic, pass --{what}-topic; candidates: {}", candidates.join(", "))]
    AmbiguousTopic {
        /// The log.
        path: PathBuf,
        /// `image` or `action`.
        what: &'static str,
        /// The fitting topics.
        candidates: Vec<String>,
    },
    /// A topic named on the command line is not in the log or has an unusable type.
    #[error("{path}: topic {topic}: {message}")]
    BadTopic {
        /// The log.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// What is wrong.
        message: String,
    },
    /// Every image of a topic failed (the first failure is shown).
    #[error("{path}: topic {topic}: {message}")]
    Image {
        /// The log.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// What is wrong.
        message: String,
    },
    /// The log produced no frame.
    #[error("{path}: no frames: {message}")]
    NoFrames {
        /// The log.
        path: PathBuf,
        /// Why.
        message: String,
    },
    /// Writing the dataset failed.
    #[error(transparent)]
    Dataset(#[from] qbc_schemas::Error),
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

/// What a soft fault is, for counting and for telling warnings from routine repairs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// The file ends early (a recording that crashed): the complete part was read.
    Truncated,
    /// A chunk failed its CRC or decompression and was skipped.
    BadChunk,
    /// A record that could not be parsed was skipped.
    BadRecord,
    /// A message on a channel or connection never declared.
    UnknownChannel,
    /// A message that could not be decoded.
    Decode,
    /// An image that could not be decoded or converted.
    BadImage,
    /// A Joy message with fewer axes than `--action-axes` names.
    ShortJoyAxes,
    /// An action with NaN or infinite values.
    NonFiniteAction,
}

impl FaultKind {
    /// The name used in reports and counts (`truncated`, `bad_chunk`, …).
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::Truncated => "truncated",
            FaultKind::BadChunk => "bad_chunk",
            FaultKind::BadRecord => "bad_record",
            FaultKind::UnknownChannel => "unknown_channel",
            FaultKind::Decode => "decode",
            FaultKind::BadImage => "bad_image",
            FaultKind::ShortJoyAxes => "short_joy_axes",
            FaultKind::NonFiniteAction => "non_finite_action",
        }
    }

    /// Whether the user should hear of each one: the log itself is damaged (lost data), rather
    /// than single messages being dropped, which the counts already report.
    pub fn is_warning(self) -> bool {
        matches!(self, FaultKind::Truncated | FaultKind::BadChunk)
    }
}

/// A soft fault: data was skipped or repaired and the conversion went on.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Fault {
    /// What it is.
    pub kind: FaultKind,
    /// The topic, where one is concerned.
    pub topic: Option<String>,
    /// Byte offset in the file (or row id in a `.db3`), where known.
    pub offset: Option<u64>,
    /// Messages lost through it, where known.
    pub messages_lost: Option<u64>,
    /// A human-readable description.
    pub message: String,
}

impl Fault {
    /// A fault of `kind` with a message.
    pub fn new(kind: FaultKind, message: impl Into<String>) -> Fault {
        Fault {
            kind,
            topic: None,
            offset: None,
            messages_lost: None,
            message: message.into(),
        }
    }
    /// Names the topic.
    pub fn topic(mut self, topic: &str) -> Fault {
        self.topic = Some(topic.into());
        self
    }
    /// Names the offset.
    pub fn at(mut self, offset: u64) -> Fault {
        self.offset = Some(offset);
        self
    }
    /// Counts the messages lost.
    pub fn lost(mut self, n: u64) -> Fault {
        self.messages_lost = Some(n);
        self
    }
}
