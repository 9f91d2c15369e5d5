//! # qbc-ingest: ROS logs to LeRobot v3.0 episodes
//!
//! In: ROS 2 MCAP (`ros2msg` schemas, `cdr`), rosbag2 folders (`metadata.yaml` with sqlite3
//! `.db3` or `.mcap` storage) and ROS 1 bags v2.0 (none/bz2/lz4 chunks), detected by magic.
//! Out: a [`qbc_schemas`] dataset of 96×96 RGB frames paired with `[forward, turn]` joystick
//! actions, split into episodes by the paper's protocol (a drive ends 3 s after the chair stops).
//!
//! The entry point is [`run`]; [`inspect`] reports what a log holds. Logs convert in parallel;
//! one that fails is reported in [`IngestReport::logs`] and the others still convert. A log is
//! identified by the hash of its bytes and of the options, so re-running skips what is done.
//!
//! ```no_run
//! use qbc_ingest::{IngestOptions, run};
//! let report = run(&["logs/".into()], "dataset".as_ref(), &IngestOptions::default(), &qbc_schemas::Silent)?;
//! println!("{} logs failed", report.failed());
//! # Ok::<(), qbc_ingest::Error>(())
//! ```
#![warn(missing_docs)]

mod bag;
mod container;
mod convert;
mod db3;
mod episode;
mod error;
pub mod image;
mod inspect;
mod log;
mod mcap;
pub mod msg;
mod options;
mod rosbag2;
mod select;
#[cfg(test)]
mod testutil;
mod write;

/// Byte-level entry points of the readers for the cargo-fuzz targets in `fuzz/` (which build
/// with `--cfg fuzzing`); not part of the API.
#[cfg(fuzzing)]
#[doc(hidden)]
pub mod fuzzing {
    use crate::container::Scan;
    use crate::msg::{MsgKind, Wire};

    /// An MCAP file's bytes through the indexed or linear walk, and its topics.
    pub fn mcap(data: &[u8]) {
        let mut s = Scan::default();
        let _ = crate::mcap::scan(data, &mut s, &|_| true, &mut |_, _, _| Ok(()));
        let _ = crate::mcap::indexed_topics(data);
    }

    /// A ROS 1 bag's bytes through the record walk, and its topics.
    pub fn bag(data: &[u8]) {
        let mut s = Scan::default();
        let _ = crate::bag::scan(data, &mut s, &|_| true, &mut |_, _, _| Ok(()));
        let _ = crate::bag::indexed_topics(data);
    }

    /// The text of a rosbag2 `metadata.yaml`.
    pub fn rosbag2_metadata(text: &str) {
        let _ = crate::rosbag2::metadata(std::path::Path::new("metadata.yaml"), text);
    }

    /// One message payload decoded as ingest decodes it: an action to its values, an image
    /// to RGB resized to 96×96.
    pub fn message(kind: MsgKind, wire: Wire, data: &[u8]) {
        if kind.is_image() {
            let _ = crate::convert::render(kind, wire, data, (96, 96), Default::default());
        } else {
            let _ = crate::msg::action(data, wire, kind);
        }
    }
}

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::Serialize;
use sha2::{Digest, Sha256};

use qbc_schemas::{DatasetSpec, DatasetWriter, Progress, WriteSummary};

pub use container::{Compression, Format, LogFile, Scan, Topic, TopicCount, Visit, detect};
pub use convert::{ChosenTopic, LogReport};
pub use episode::Drops;
pub use error::{Error, Fault, FaultKind, MsgError, Result};
pub use image::JpegDecode;
pub use inspect::{Inspection, TopicInfo, inspect};
pub use log::{Discovered, Skipped, discover, open, scan};
pub use options::{IngestOptions, Stamp};
pub use write::Ros2McapWriter;

/// What became of one log.
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum LogOutcome {
    /// Converted by this run.
    Converted(Box<LogReport>),
    /// Already in the dataset with the same content and options.
    AlreadyPresent {
        /// The log.
        file: String,
    },
    /// Staged by an interrupted earlier run; taken as it was.
    Resumed {
        /// The log.
        file: String,
    },
    /// Could not be converted.
    Failed {
        /// The log.
        file: String,
        /// Why, in one line.
        error: String,
    },
}

/// What [`run`] did.
#[derive(Debug, Clone, Serialize)]
pub struct IngestReport {
    /// One outcome per log, in input order.
    pub logs: Vec<LogOutcome>,
    /// The dataset written, if anything new was added.
    pub dataset: Option<WriteSummary>,
    /// Paths not visited twice (links to files or folders already searched).
    pub skipped: Vec<Skipped>,
    /// Hidden files and folders inside the searched folders, not searched.
    pub hidden: Vec<PathBuf>,
}

impl IngestReport {
    /// Logs that failed.
    pub fn failed(&self) -> usize {
        self.logs
            .iter()
            .filter(|l| matches!(l, LogOutcome::Failed { .. }))
            .count()
    }
}

/// The resume key of a log: sha256 over its bytes and the conversion options. The files are
/// read, not mapped, so hashing a long log holds no more than a buffer.
pub fn log_key(log: &LogFile, o: &IngestOptions) -> Result<String> {
    let mut h = Sha256::new();
    for (path, _) in &log.parts {
        let mut file = std::fs::File::open(path).map_err(Error::io(path))?;
        std::io::copy(&mut file, &mut h).map_err(Error::io(path))?;
    }
    h.update(o.to_json().as_bytes());
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// Converts the logs under `inputs` into the dataset at `out` (created or extended);
/// `progress` counts frames, its total growing as each log is planned (one long log moves the
/// bar as its frames are decoded).
///
/// Errors only when the dataset itself cannot be opened or written; a log that cannot be
/// converted is a [`LogOutcome::Failed`] and the others go on.
pub fn run(
    inputs: &[PathBuf],
    out: &Path,
    o: &IngestOptions,
    progress: &dyn Progress,
) -> Result<IngestReport> {
    o.validate().map_err(|message| Error::Metadata {
        path: out.into(),
        message,
    })?;
    let Discovered {
        logs,
        skipped,
        hidden,
    } = discover(inputs)?;
    progress.start("ingest", 0, "frames");
    let (w, h) = o.size;
    let writer = DatasetWriter::open(
        out,
        DatasetSpec {
            data_file_bytes: o.data_file_mb << 20,
            ..DatasetSpec::new((h, w), o.task.clone())
        },
    )?;
    let results: Vec<(Option<String>, LogOutcome)> = logs
        .par_iter()
        .map(|path| {
            let file = path.display().to_string();
            let outcome = (|| -> Result<(String, LogOutcome)> {
                let log = open(path)?;
                progress.status(&format!("hashing {}", log.name()));
                let key = log_key(&log, o)?;
                if writer.contains(&key) {
                    return Ok((key, LogOutcome::AlreadyPresent { file: file.clone() }));
                }
                if writer.is_staged(&key) {
                    return Ok((key, LogOutcome::Resumed { file: file.clone() }));
                }
                let report = convert::convert(&log, &key, o, &writer, progress)?;
                Ok((key, LogOutcome::Converted(Box::new(report))))
            })();
            match outcome {
                Ok((key, outcome)) => (Some(key), outcome),
                Err(e) => (
                    None,
                    LogOutcome::Failed {
                        file,
                        error: e.to_string(),
                    },
                ),
            }
        })
        .collect();
    let new = results
        .iter()
        .any(|(_, r)| matches!(r, LogOutcome::Converted(_) | LogOutcome::Resumed { .. }));
    let keys: Vec<String> = results.iter().filter_map(|(k, _)| k.clone()).collect();
    let dataset = if new {
        Some(writer.finish(&keys, o.fps)?)
    } else {
        writer.close_unchanged()?;
        None
    };
    progress.finish("");
    Ok(IngestReport {
        logs: results.into_iter().map(|(_, r)| r).collect(),
        dataset,
        skipped,
        hidden,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Before its frames are planned a long log moves no unit of the bar, so the bar says what
    /// it is busy with: hashing the log, reading it (topics and pass 1), decoding its frames.
    #[test]
    fn progress_names_each_phase_of_a_log() {
        #[derive(Default)]
        struct Statuses(std::sync::Mutex<Vec<String>>);
        impl Progress for Statuses {
            fn status(&self, doing: &str) {
                self.0.lock().expect("lock").push(doing.into());
            }
        }
        let tmp = tempfile::tempdir().expect("tmp");
        let mcap = tmp.path().join("drive_0.mcap");
        let mut w = write::Ros2McapWriter::create(&mcap).expect("create");
        for i in 0..100i64 {
            let t = i * 20_000_000;
            w.joy("/joy", t, t, &[0.1, 0.5]).expect("joy");
            if i % 5 == 0 {
                let rgb = vec![(i % 251) as u8; 16 * 12 * 3];
                w.rgb8_image("/image", t, t, 16, 12, &rgb).expect("image");
            }
        }
        w.finish().expect("finish");
        let statuses = Statuses::default();
        let report = run(
            &[mcap],
            &tmp.path().join("ds"),
            &IngestOptions::default(),
            &statuses,
        )
        .expect("ingest");
        assert_eq!(report.failed(), 0, "{:?}", report.logs);
        assert_eq!(
            statuses.0.into_inner().expect("lock"),
            [
                "hashing drive_0.mcap",
                "reading drive_0.mcap",
                "decoding drive_0.mcap"
            ]
        );
    }
}
