//! What the container readers and the driver share: formats and their magic numbers (with
//! `detect`, which reads a file's first bytes), topics, the scan they fill, and a log's files.
//! It imports only the error and message-kind types, no reader and not the driver, so the
//! readers (`mcap.rs`, `bag.rs`, `db3.rs`) and the driver (`log.rs`, `rosbag2.rs`) depend on
//! it and not on each other.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use crate::error::{Error, Fault, Result};
use crate::msg::{MsgKind, Wire};

/// Largest decompressed chunk accepted from a chunk header (MCAP or ROS 1 bag). Recorders
/// write small chunks (rosbag and the MCAP writers 768 KiB by default, a few MiB when tuned);
/// a forged header must not make a reader hold gigabytes (a ROS 1 bag's `u32` size alone
/// allows 4 GiB). 256 MiB keeps a whole batch of logs within a few GB.
pub const MAX_CHUNK: u64 = 1 << 28;

/// Inflates a compressed chunk of `compressed` bytes that claims `size` bytes: refuses a
/// claim over [`MAX_CHUNK`], reserves no more than the compressed bytes present can
/// plausibly explain (the buffer grows with what the decoder really produces) and checks
/// the produced length against the claim.
pub fn inflate(
    decoder: &mut dyn Read,
    size: u64,
    compressed: usize,
) -> std::result::Result<Vec<u8>, String> {
    if size > MAX_CHUNK {
        return Err(format!(
            "chunk claims {size} decompressed bytes (limit {MAX_CHUNK})"
        ));
    }
    let mut out = Vec::with_capacity(size.min(8 * compressed as u64 + 4096) as usize);
    decoder
        .take(size + 1)
        .read_to_end(&mut out)
        .map_err(|e| e.to_string())?;
    if out.len() as u64 != size {
        return Err(format!(
            "chunk decompressed to {} bytes, header says {size}",
            out.len()
        ));
    }
    Ok(out)
}

/// A log container format, detected by magic bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Format {
    /// ROS 2 (or ROS 1) MCAP.
    Mcap,
    /// rosbag2 sqlite3 storage.
    Db3,
    /// ROS 1 bag v2.0.
    Bag,
}

/// A topic of a log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topic {
    /// Topic name.
    pub name: String,
    /// Message type as recorded (`sensor_msgs/msg/Image`, `sensor_msgs/Image`, …).
    pub msg_type: String,
    /// Wire format of its messages, if qbc can decode it.
    pub wire: Option<Wire>,
}

impl Topic {
    /// The message kind, if qbc decodes this topic.
    pub fn kind(&self) -> Option<MsgKind> {
        self.wire.and(MsgKind::from_type(&self.msg_type))
    }
}

/// Counts and time range of one topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct TopicCount {
    /// Messages.
    pub count: u64,
    /// First log time, ns.
    pub first_ns: i64,
    /// Last log time, ns.
    pub last_ns: i64,
}

impl TopicCount {
    fn add(&mut self, t: i64) {
        if self.count == 0 {
            (self.first_ns, self.last_ns) = (t, t);
        }
        self.first_ns = self.first_ns.min(t);
        self.last_ns = self.last_ns.max(t);
        self.count += 1;
    }
}

/// Receives each wanted message: its topic, log time in ns and payload.
pub type Visit<'v> = dyn FnMut(&Topic, i64, &[u8]) -> Result<()> + 'v;

/// Accumulates what a scan saw; the container readers fill it.
#[derive(Debug, Default)]
pub struct Scan {
    /// Every topic met, with its counts (all messages, wanted or not).
    pub topics: BTreeMap<String, (Topic, TopicCount)>,
    /// Soft faults.
    pub faults: Vec<Fault>,
}

impl Scan {
    /// Records one message and passes it on if its topic is wanted.
    pub(crate) fn message(
        &mut self,
        topic: &Topic,
        log_time_ns: i64,
        data: &[u8],
        wanted: &dyn Fn(&Topic) -> bool,
        visit: &mut Visit<'_>,
    ) -> Result<()> {
        self.topics
            .entry(topic.name.clone())
            .or_insert_with(|| (topic.clone(), TopicCount::default()))
            .1
            .add(log_time_ns);
        if wanted(topic) {
            visit(topic, log_time_ns, data)
        } else {
            Ok(())
        }
    }

    /// Records the counts of a topic that was counted but not read.
    pub(crate) fn counted(&mut self, topic: &Topic, count: TopicCount) {
        self.topics
            .insert(topic.name.clone(), (topic.clone(), count));
    }

    /// Notes a topic that may have no message.
    pub(crate) fn declare(&mut self, topic: &Topic) {
        self.topics
            .entry(topic.name.clone())
            .or_insert_with(|| (topic.clone(), TopicCount::default()));
    }
}

/// A log on disk: one file, or a rosbag2 folder with its storage files.
#[derive(Debug, Clone, PartialEq)]
pub struct LogFile {
    /// What the user named (file or rosbag2 folder).
    pub path: PathBuf,
    /// The storage files to read, in order, with the format they hold.
    pub parts: Vec<(PathBuf, Format)>,
    /// How rosbag2 compressed them (`metadata.yaml`'s `compression_mode`, zstd).
    pub compression: Compression,
}

impl LogFile {
    /// The file or folder name, for progress lines.
    pub fn name(&self) -> std::borrow::Cow<'_, str> {
        self.path
            .file_name()
            .unwrap_or(self.path.as_os_str())
            .to_string_lossy()
    }
}

/// rosbag2's compression modes (with `compression_format: zstd`, the only format it ships).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Compression {
    /// Storage files and messages as they are.
    #[default]
    None,
    /// Each storage file is one zstd stream (`x_0.db3.zstd`).
    File,
    /// Each message's payload is a zstd frame inside a plain storage file.
    Message,
}

/// The first bytes of an MCAP file.
pub(crate) const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";
/// The first bytes of a ROS 1 bag v2.0.
pub(crate) const BAG_MAGIC: &[u8] = b"#ROSBAG V2.0\n";
const SQLITE_MAGIC: &[u8] = b"SQLite format 3\0";

/// Detects a file's format from its first bytes (read from the file, which is not mapped).
pub fn detect(path: &Path) -> Result<Format> {
    let mut head = Vec::with_capacity(16);
    std::fs::File::open(path)
        .and_then(|f| f.take(16).read_to_end(&mut head))
        .map_err(Error::io(path))?;
    if head.is_empty() {
        return Err(Error::Empty { path: path.into() });
    }
    if head.starts_with(MCAP_MAGIC) {
        Ok(Format::Mcap)
    } else if head.starts_with(BAG_MAGIC) {
        Ok(Format::Bag)
    } else if head.starts_with(SQLITE_MAGIC) {
        Ok(Format::Db3)
    } else if head.starts_with(b"#ROSBAG") {
        Err(Error::Container {
            path: path.into(),
            offset: 0,
            message: "ROS bag of a version other than 2.0".into(),
        })
    } else {
        Err(Error::UnknownFormat {
            path: path.into(),
            head,
        })
    }
}
