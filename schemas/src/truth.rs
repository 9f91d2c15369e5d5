//! Ground truth beside a log (`<log>.truth.json`, DESIGN §10): what each drive was, which
//! frames' recorded actions depart from what a clean driver would have done there, and where
//! the stop sign is in each frame. The simulator writes it; a hand-labelled log can use the
//! same shape; curation is checked against it.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::io::{read_json, write_json};

/// What kind of drive a demonstration is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DriveKind {
    /// Follows the corridor and stops 3 s at the stop line.
    Clean,
    /// Steers from side to side at the clean speed (a wrong operation).
    Zigzag,
    /// Brakes late or not at all and drives on past the stop line (a wrong operation).
    NoStop,
}

impl DriveKind {
    /// Every kind, clean first.
    pub const ALL: [DriveKind; 3] = [DriveKind::Clean, DriveKind::Zigzag, DriveKind::NoStop];

    /// Its name in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            DriveKind::Clean => "clean",
            DriveKind::Zigzag => "zigzag",
            DriveKind::NoStop => "no-stop",
        }
    }
}

impl std::str::FromStr for DriveKind {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        DriveKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| format!("unknown drive kind {s:?} (clean, zigzag, no-stop)"))
    }
}

/// One camera frame's truth, keyed by the image message's log time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FrameTruth {
    /// Log time of the image message (ns), as the dataset's `log_time_ns`.
    pub log_time_ns: i64,
    /// The recorded action at this frame departs from the clean driver's.
    pub departs: bool,
    /// The stop sign's box in the image, `[x0, y0, x1, y1]` in pixels (end exclusive), when
    /// any of it is in view.
    pub sign_box: Option<[u32; 4]>,
}

/// One drive of a log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DriveTruth {
    /// What the drive was.
    pub kind: DriveKind,
    /// Which of the course's start patterns it drove (e.g. `"cw-2"`).
    pub pattern: String,
    /// Log times of its first and last action message (ns).
    pub start_ns: i64,
    /// See `start_ns`.
    pub end_ns: i64,
}

/// The truth of one log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogTruth {
    /// The log's file name.
    pub log: String,
    /// Width and height of the camera images the boxes refer to.
    pub image_size: (u32, u32),
    /// Its drives in time order.
    pub drives: Vec<DriveTruth>,
    /// Every camera frame in time order.
    pub frames: Vec<FrameTruth>,
}

/// The truth file beside `log`: `ride.mcap` → `ride.truth.json`.
pub fn truth_path(log: &Path) -> PathBuf {
    log.with_extension("truth.json")
}

impl LogTruth {
    /// Writes it beside `log`, atomically.
    pub fn write_beside(&self, log: &Path) -> Result<()> {
        write_json(&truth_path(log), self)
    }

    /// Reads a truth file.
    pub fn read(path: &Path) -> Result<LogTruth> {
        read_json(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_round_trip_by_name_and_the_file_sits_beside_its_log() {
        for k in DriveKind::ALL {
            assert_eq!(k.name().parse::<DriveKind>(), Ok(k));
            assert_eq!(
                serde_json::to_string(&k).expect("json"),
                format!("\"{}\"", k.name())
            );
        }
        assert!("stop".parse::<DriveKind>().is_err());
        assert_eq!(
            truth_path(Path::new("logs/drive-03.mcap")),
            Path::new("logs/drive-03.truth.json")
        );
    }
}
