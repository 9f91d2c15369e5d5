//! Every file name, column name and constant of the on-disk dataset: the one place that knows them.

use std::path::{Path, PathBuf};

/// LeRobot's `CODEBASE_VERSION` that the layout follows.
pub const CODEBASE_VERSION: &str = "v3.0";
/// `robot_type` written into `meta/info.json`.
pub const ROBOT_TYPE: &str = "whill_model_cr";
/// LeRobot's `DEFAULT_CHUNK_SIZE`: files per chunk folder.
pub const CHUNKS_SIZE: u64 = 1000;
/// LeRobot's `DEFAULT_DATA_FILE_SIZE_IN_MB`: a data file rolls over past this size.
pub const DATA_FILE_SIZE_MB: u64 = 100;
/// LeRobot's `DEFAULT_VIDEO_FILE_SIZE_IN_MB` (no videos are written; kept for `info.json`).
pub const VIDEO_FILE_SIZE_MB: u64 = 500;
/// The `data_path` template of `info.json`.
pub const DATA_PATH_TEMPLATE: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
/// The task every ingested episode carries (one task per dataset).
pub const DEFAULT_TASK: &str = "drive to the stop sign and stop";

/// `meta/info.json`.
pub const INFO: &str = "meta/info.json";
/// `meta/stats.json`.
pub const STATS: &str = "meta/stats.json";
/// `meta/tasks.parquet`.
pub const TASKS: &str = "meta/tasks.parquet";
/// `meta/qbc/sources.parquet`: qbc's provenance table, one row per episode.
pub const SOURCES: &str = "meta/qbc/sources.parquet";
/// What `qbc export` removed from the dataset it was made from, and why (JSON).
pub const CURATION: &str = "meta/qbc/curation.json";
/// Staging folder (inside the dataset's parent) used while a dataset is being written.
pub const STAGING_SUFFIX: &str = ".qbc-partial";

/// `data/chunk-XXX/file-YYY.parquet`.
pub fn data_file(chunk: u64, file: u64) -> PathBuf {
    PathBuf::from(format!("data/chunk-{chunk:03}/file-{file:03}.parquet"))
}

/// `meta/episodes/chunk-XXX/file-YYY.parquet`.
pub fn episodes_file(chunk: u64, file: u64) -> PathBuf {
    PathBuf::from(format!(
        "meta/episodes/chunk-{chunk:03}/file-{file:03}.parquet"
    ))
}

/// The (chunk, file) pair that follows `(chunk, file)`, as LeRobot's `update_chunk_file_indices`.
pub fn next_chunk_file(chunk: u64, file: u64) -> (u64, u64) {
    if file + 1 == CHUNKS_SIZE {
        (chunk + 1, 0)
    } else {
        (chunk, file + 1)
    }
}

/// The sibling folder a dataset at `root` is staged in before it is moved into place.
pub fn staging_dir(root: &Path) -> PathBuf {
    let mut name = root
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_else(|| "dataset".into());
    name.push(STAGING_SUFFIX);
    root.with_file_name(name)
}

/// Frame (data file) column names.
pub mod col {
    /// PNG image, `struct<bytes: binary, path: string>` (HF `Image`).
    pub const IMAGE: &str = "observation.image";
    /// `fixed_size_list<float32>[2]`: `[forward, turn]`.
    pub const ACTION: &str = "action";
    /// `float32`, `frame_index / fps`.
    pub const TIMESTAMP: &str = "timestamp";
    /// `int64`, position within the episode.
    pub const FRAME_INDEX: &str = "frame_index";
    /// `int64`, the episode.
    pub const EPISODE_INDEX: &str = "episode_index";
    /// `int64`, global row position.
    pub const INDEX: &str = "index";
    /// `int64`, row of `meta/tasks.parquet`.
    pub const TASK_INDEX: &str = "task_index";
    /// `int64`, the source log time of the frame's image message.
    pub const LOG_TIME_NS: &str = "log_time_ns";
    /// `float32`, only in datasets exported with `--weights`: the frame's q-BC weight
    /// `ρ / mean ρ`, for weighted training elsewhere.
    pub const WEIGHT: &str = "weight";
    /// Names of the two action components, in order.
    pub const ACTION_NAMES: [&str; 2] = ["forward", "turn"];
}

/// Episode table (`meta/episodes/...`) column names.
pub mod ep {
    /// `int64`.
    pub const EPISODE_INDEX: &str = "episode_index";
    /// `list<string>`.
    pub const TASKS: &str = "tasks";
    /// `int64`, frames in the episode.
    pub const LENGTH: &str = "length";
    /// `int64`, first global index.
    pub const FROM: &str = "dataset_from_index";
    /// `int64`, one past the last global index.
    pub const TO: &str = "dataset_to_index";
    /// `int64`.
    pub const DATA_CHUNK: &str = "data/chunk_index";
    /// `int64`.
    pub const DATA_FILE: &str = "data/file_index";
    /// `int64`.
    pub const META_CHUNK: &str = "meta/episodes/chunk_index";
    /// `int64`.
    pub const META_FILE: &str = "meta/episodes/file_index";
    /// Prefix of the per-episode statistics columns, `stats/<feature>/<stat>`.
    pub const STATS_PREFIX: &str = "stats/";
}
