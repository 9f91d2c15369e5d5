//! Metadata types: `meta/info.json`, `meta/stats.json`, episode rows and qbc's source rows.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::layout::{self, col};
use crate::stats::FeatureStats;

/// One entry of `info.json`'s `features`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Feature {
    /// `image`, `float32`, `int64`, …
    pub dtype: String,
    /// Shape of one frame's value (`[1]` for scalars, `[h, w, 3]` for images).
    pub shape: Vec<u64>,
    /// Component names, or null.
    pub names: Option<Vec<String>>,
}

/// `meta/info.json`, field for field as LeRobot v3.0 writes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Info {
    /// Always [`layout::CODEBASE_VERSION`].
    pub codebase_version: String,
    /// Always [`layout::ROBOT_TYPE`].
    pub robot_type: Option<String>,
    /// Number of episodes.
    pub total_episodes: u64,
    /// Number of frames (rows of all data files).
    pub total_frames: u64,
    /// Number of tasks.
    pub total_tasks: u64,
    /// Files per chunk folder.
    pub chunks_size: u64,
    /// Data-file rollover size.
    pub data_files_size_in_mb: u64,
    /// Video-file rollover size (unused: no videos).
    pub video_files_size_in_mb: u64,
    /// Frames per second of every episode.
    pub fps: u32,
    /// `{"train": "0:N"}`.
    pub splits: BTreeMap<String, String>,
    /// The data-file path template.
    pub data_path: String,
    /// Always null: frames are stored as PNG in the data files.
    pub video_path: Option<String>,
    /// Every column of the data files.
    pub features: BTreeMap<String, Feature>,
}

impl Info {
    /// The `info.json` of a dataset with `fps`, `image_size = (height, width)`, data files of
    /// `data_file_mb` and the given totals; `weighted` datasets have a `weight` column.
    pub fn new(
        fps: u32,
        image_size: (u32, u32),
        weighted: bool,
        data_file_mb: u64,
        episodes: u64,
        frames: u64,
        tasks: u64,
    ) -> Info {
        Info {
            codebase_version: layout::CODEBASE_VERSION.into(),
            robot_type: Some(layout::ROBOT_TYPE.into()),
            total_episodes: episodes,
            total_frames: frames,
            total_tasks: tasks,
            chunks_size: layout::CHUNKS_SIZE,
            data_files_size_in_mb: data_file_mb,
            video_files_size_in_mb: layout::VIDEO_FILE_SIZE_MB,
            fps,
            splits: BTreeMap::from([("train".to_string(), format!("0:{episodes}"))]),
            data_path: layout::DATA_PATH_TEMPLATE.into(),
            video_path: None,
            features: features(image_size, weighted),
        }
    }

    /// The data files have a `weight` column.
    pub fn weighted(&self) -> bool {
        self.features.contains_key(col::WEIGHT)
    }

    /// `(height, width)` of the stored images.
    pub fn image_size(&self) -> Option<(u32, u32)> {
        let f = self.features.get(col::IMAGE)?;
        match f.shape.as_slice() {
            [h, w, 3] => Some((u32::try_from(*h).ok()?, u32::try_from(*w).ok()?)),
            _ => None,
        }
    }
}

/// The features of a qbc dataset, every data-file column (LeRobot refuses undeclared columns).
pub fn features(image_size: (u32, u32), weighted: bool) -> BTreeMap<String, Feature> {
    let scalar = |dtype: &str| Feature {
        dtype: dtype.into(),
        shape: vec![1],
        names: None,
    };
    let names = |n: &[&str]| Some(n.iter().map(|s| s.to_string()).collect());
    let mut features = BTreeMap::from([
        (
            col::IMAGE.to_string(),
            Feature {
                dtype: "image".into(),
                shape: vec![image_size.0.into(), image_size.1.into(), 3],
                names: names(&["height", "width", "channels"]),
            },
        ),
        (
            col::ACTION.to_string(),
            Feature {
                dtype: "float32".into(),
                shape: vec![2],
                names: names(&col::ACTION_NAMES),
            },
        ),
        (col::TIMESTAMP.to_string(), scalar("float32")),
        (col::FRAME_INDEX.to_string(), scalar("int64")),
        (col::EPISODE_INDEX.to_string(), scalar("int64")),
        (col::INDEX.to_string(), scalar("int64")),
        (col::TASK_INDEX.to_string(), scalar("int64")),
        (col::LOG_TIME_NS.to_string(), scalar("int64")),
    ]);
    if weighted {
        features.insert(col::WEIGHT.to_string(), scalar("float32"));
    }
    features
}

/// Serialises statistics the way `stats.json` holds them: lists shaped like the feature
/// (images `(3, 1, 1)`), `count` as a one-element list.
pub fn stats_to_json(feature: &Feature, stats: &FeatureStats) -> Value {
    let is_image = feature.dtype == "image";
    let shaped = |v: &[f64]| -> Value {
        if is_image {
            json!(v.iter().map(|x| json!([[x]])).collect::<Vec<_>>())
        } else {
            json!(v)
        }
    };
    let mut map = serde_json::Map::new();
    for name in FeatureStats::names() {
        map.insert(name.into(), shaped(stats.get(name).unwrap_or_default()));
    }
    map.insert("count".into(), json!([stats.count]));
    Value::Object(map)
}

/// Reads one feature's statistics back from `stats.json` form.
pub fn stats_from_json(value: &Value) -> Option<FeatureStats> {
    fn flatten(v: &Value, out: &mut Vec<f64>) -> Option<()> {
        match v {
            Value::Array(items) => items.iter().try_for_each(|i| flatten(i, out)),
            other => {
                out.push(other.as_f64()?);
                Some(())
            }
        }
    }
    let get = |name: &str| {
        let mut out = Vec::new();
        flatten(value.get(name)?, &mut out)?;
        Some(out)
    };
    let count = value.get("count")?.get(0)?.as_u64()?;
    FeatureStats::from_named(count, get)
}

/// Column names of the per-episode statistic columns, `stats/<feature>/<stat>`.
pub fn stats_column(feature: &str, stat: &str) -> String {
    format!("{}{feature}/{stat}", layout::ep::STATS_PREFIX)
}

/// Every statistic name including `count`, in column order.
pub fn stat_names() -> impl Iterator<Item = &'static str> {
    FeatureStats::names().chain(std::iter::once("count"))
}

/// One row of `meta/episodes/…`: where an episode's frames are and its statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMeta {
    /// The episode.
    pub episode_index: u64,
    /// Its tasks (one).
    pub tasks: Vec<String>,
    /// Frames.
    pub length: u64,
    /// First global `index`.
    pub dataset_from_index: u64,
    /// One past the last global `index`.
    pub dataset_to_index: u64,
    /// Data file holding it.
    pub data_chunk_index: u64,
    /// Data file holding it.
    pub data_file_index: u64,
    /// Statistics per feature.
    pub stats: BTreeMap<String, FeatureStats>,
}

/// Why an episode ended, as recorded in `sources.parquet`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SplitReason {
    /// The chair stood still for `--split-on-stop` seconds (the paper's protocol).
    Stop,
    /// The camera stream had a gap.
    CameraGap,
    /// Camera frames inside the drive were lost (no fresh action for them, or an image that
    /// did not decode): the episode ends before them, so its timestamps stay true.
    LostFrames,
    /// The log ended.
    EndOfLog,
    /// `qbc export` cut the episode before a flagged segment it removed.
    Curated,
}

impl SplitReason {
    /// The name stored in the table.
    pub fn as_str(self) -> &'static str {
        match self {
            SplitReason::Stop => "stop",
            SplitReason::CameraGap => "camera_gap",
            SplitReason::LostFrames => "lost_frames",
            SplitReason::EndOfLog => "end_of_log",
            SplitReason::Curated => "curated",
        }
    }
    /// Parses a stored name.
    pub fn parse(s: &str) -> Option<SplitReason> {
        [
            SplitReason::Stop,
            SplitReason::CameraGap,
            SplitReason::LostFrames,
            SplitReason::EndOfLog,
            SplitReason::Curated,
        ]
        .into_iter()
        .find(|r| r.as_str() == s)
    }
}

/// Where one episode came from: one row of `meta/qbc/sources.parquet`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Source {
    /// The log file (or rosbag2 folder), made absolute (not resolved through links), so the
    /// truth file beside it is found from any folder.
    pub file: String,
    /// The resume key: content hash of the log and hash of the conversion options.
    pub key: String,
    /// The image topic.
    pub image_topic: String,
    /// Its message type.
    pub image_type: String,
    /// The action topic.
    pub action_topic: String,
    /// Its message type.
    pub action_type: String,
    /// Log time of the first frame.
    pub start_log_time_ns: i64,
    /// Log time of the last frame.
    pub end_log_time_ns: i64,
    /// Why the episode ended.
    pub split_reason: SplitReason,
    /// The conversion options as JSON (action scaling, axes, thresholds), for provenance.
    pub options_json: String,
    /// The recorded command each frame's action was made from, before scaling and clamping
    /// (`None` for episodes ingested before qbc kept it, and in curated copies of those).
    pub raw_action: Option<RawAction>,
}

impl Source {
    /// Whether its raw actions (if it has them) are one per frame of an episode of `frames`.
    pub fn raw_actions_fit(&self, frames: u64) -> bool {
        (self.raw_action.as_ref()).is_none_or(|r| r.values.len() as u64 == frames)
    }
}

/// The recorded command behind an episode's actions: `action = clamp(values / scale, -1, 1)`,
/// so a clamped action loses nothing. For `geometry_msgs/Twist` the values are
/// `[linear.x, angular.z]` (m/s, rad/s) and the scale `[--max-linear, --max-angular]`; for
/// `sensor_msgs/Joy` they are the two mapped axes and the scale `[1, 1]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RawAction {
    /// What one unit of action is, per component.
    pub scale: [f64; 2],
    /// One per frame of the episode, in frame order.
    pub values: Vec<[f64; 2]>,
}
