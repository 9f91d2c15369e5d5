//! What every container reader yields: topics, raw messages in file order, and faults.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::error::{Error, Fault, Result};
use crate::msg::{MsgKind, Wire};
use crate::{bag, db3, mcap, rosbag2};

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
    /// The storage files to read, in order.
    pub parts: Vec<(PathBuf, Format)>,
}

/// The first bytes of an MCAP file.
pub(crate) const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";
/// The first bytes of a ROS 1 bag v2.0.
pub(crate) const BAG_MAGIC: &[u8] = b"#ROSBAG V2.0\n";
const SQLITE_MAGIC: &[u8] = b"SQLite format 3\0";

/// Detects a file's format from its first bytes.
pub fn detect(path: &Path) -> Result<Format> {
    use std::io::Read;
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

/// Resolves a path the user named into a log: a file detected by magic, or a rosbag2 folder.
pub fn open(path: &Path) -> Result<LogFile> {
    if path.is_dir() {
        return rosbag2::open(path);
    }
    Ok(LogFile {
        path: path.into(),
        parts: vec![(path.into(), detect(path)?)],
    })
}

/// Finds the logs under `paths`: files are taken as they are (detected by magic when read),
/// folders are rosbag2 bags if they hold `metadata.yaml`, else searched recursively for files
/// with a log magic. Sorted, so runs are reproducible.
pub fn discover(paths: &[PathBuf]) -> Result<Vec<PathBuf>> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
        if dir.join(rosbag2::METADATA).is_file() {
            out.push(dir.into());
            return Ok(());
        }
        let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(Error::io(dir))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        entries.sort();
        for p in entries {
            if p.is_dir() {
                walk(&p, out)?;
            } else if detect(&p).is_ok() {
                out.push(p);
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            walk(p, &mut out)?
        } else {
            out.push(p.clone())
        }
    }
    Ok(out)
}

/// Reads every storage file of `log`, passing the wanted messages to `visit` in file order.
pub fn scan(log: &LogFile, wanted: &dyn Fn(&Topic) -> bool, visit: &mut Visit<'_>) -> Result<Scan> {
    let mut scan = Scan::default();
    for (path, format) in &log.parts {
        match format {
            Format::Mcap => mcap::scan(path, &mut scan, wanted, visit)?,
            Format::Db3 => db3::scan(path, &mut scan, wanted, visit)?,
            Format::Bag => bag::scan(path, &mut scan, wanted, visit)?,
        }
    }
    Ok(scan)
}

/// The topics of `log`, from its index where it has one (else by a scan that decodes nothing).
pub fn topics(log: &LogFile) -> Result<Vec<Topic>> {
    let mut out: BTreeMap<String, Topic> = BTreeMap::new();
    for (path, format) in &log.parts {
        let found = match format {
            Format::Mcap => mcap::topics(path)?,
            Format::Db3 => db3::topics(path)?,
            Format::Bag => bag::topics(path)?,
        };
        for t in found {
            out.entry(t.name.clone()).or_insert(t);
        }
    }
    Ok(out.into_values().collect())
}

/// Memory-maps a log file read-only and checks that it starts with `magic` (a file can change
/// between detection and reading).
pub(crate) fn map_checked(path: &Path, magic: &[u8], what: &str) -> Result<memmap2::Mmap> {
    let data = map(path)?;
    if !data.starts_with(magic) {
        return Err(Error::Container {
            path: path.into(),
            offset: 0,
            message: format!("missing {what} magic"),
        });
    }
    Ok(data)
}

/// Memory-maps a log file read-only.
pub(crate) fn map(path: &Path) -> Result<memmap2::Mmap> {
    let file = std::fs::File::open(path).map_err(Error::io(path))?;
    // SAFETY: the map is read-only; a log rewritten while qbc reads it can yield garbage bytes,
    // which every decoder treats as untrusted input anyway.
    unsafe { memmap2::Mmap::map(&file) }.map_err(Error::io(path))
}
