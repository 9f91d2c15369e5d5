//! Reads a dataset: metadata, episodes, frames and decoded images; validates the layout.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::io;
use crate::layout;
use crate::meta::{EpisodeMeta, Info, Source};
use crate::stats::FeatureStats;
use crate::tables::{self, FrameRow};

/// What `qbc info` shows of a dataset: sizes, tasks, sources and the action statistics.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DatasetSummary {
    /// The dataset folder.
    pub root: String,
    /// Frames per second.
    pub fps: u32,
    /// Episodes.
    pub episodes: u64,
    /// Frames.
    pub frames: u64,
    /// Stored image size `(height, width)`.
    pub image_size: Option<(u32, u32)>,
    /// Task descriptions.
    pub tasks: Vec<String>,
    /// Source log -> episodes from it.
    pub sources: BTreeMap<String, u64>,
    /// Episode lengths in frames.
    pub lengths: Vec<u64>,
    /// Statistics of `action`.
    pub action: Option<FeatureStats>,
}

/// A table's error (which names its column and row) as an error of the file it came from.
fn in_file(path: &Path) -> impl FnOnce(Error) -> Error + '_ {
    move |e| Error::layout(path, e.to_string())
}

/// An opened dataset: its metadata in memory, frames read on demand.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// The dataset folder.
    pub root: PathBuf,
    /// `meta/info.json`.
    pub info: Info,
    /// `meta/episodes/…`, in episode order.
    pub episodes: Vec<EpisodeMeta>,
    /// `meta/qbc/sources.parquet`, one per episode (empty for a foreign LeRobot dataset).
    pub sources: Vec<Source>,
    /// `meta/tasks.parquet`.
    pub tasks: Vec<String>,
}

impl Dataset {
    /// Opens the dataset at `root` and checks that its metadata agree with each other.
    pub fn open(root: &Path) -> Result<Dataset> {
        let info: Info = io::read_json(&root.join(layout::INFO))?;
        if info.codebase_version != layout::CODEBASE_VERSION {
            return Err(Error::layout(
                root.join(layout::INFO),
                format!(
                    "codebase_version {} (qbc reads {})",
                    info.codebase_version,
                    layout::CODEBASE_VERSION
                ),
            ));
        }
        let mut episodes = Vec::new();
        let mut file = (0, 0);
        loop {
            let path = root.join(layout::episodes_file(file.0, file.1));
            if !path.exists() {
                break;
            }
            for batch in io::read_parquet(&path, None)? {
                episodes.extend(tables::episodes_from_batch(&batch).map_err(in_file(&path))?);
            }
            file = layout::next_chunk_file(file.0, file.1);
        }
        let sources_path = root.join(layout::SOURCES);
        let sources = if sources_path.exists() {
            let mut out = Vec::new();
            for batch in io::read_parquet(&sources_path, None)? {
                out.extend(tables::sources_from_batch(&batch).map_err(in_file(&sources_path))?);
            }
            out
        } else {
            Vec::new()
        };
        let mut tasks = Vec::new();
        let tasks_path = root.join(layout::TASKS);
        for batch in io::read_parquet(&tasks_path, None)? {
            tasks.extend(tables::tasks_from_batch(&batch).map_err(in_file(&tasks_path))?);
        }
        let ds = Dataset {
            root: root.into(),
            info,
            episodes,
            sources,
            tasks,
        };
        ds.check_metadata()?;
        Ok(ds)
    }

    fn check_metadata(&self) -> Result<()> {
        let fail = |path: &str, m: String| Err(Error::layout(self.root.join(path), m));
        // Timestamps are frame_index / fps.
        if self.info.fps == 0 {
            return fail(layout::INFO, "fps is 0".into());
        }
        if self.episodes.len() as u64 != self.info.total_episodes {
            return fail(
                layout::INFO,
                format!(
                    "total_episodes {} but {} episode rows",
                    self.info.total_episodes,
                    self.episodes.len()
                ),
            );
        }
        let mut next = 0;
        for (i, e) in self.episodes.iter().enumerate() {
            if e.episode_index != i as u64
                || e.dataset_from_index != next
                || next.checked_add(e.length) != Some(e.dataset_to_index)
            {
                return fail(
                    "meta/episodes",
                    format!("episode row {i} is out of order or not contiguous"),
                );
            }
            next = e.dataset_to_index;
        }
        if next != self.info.total_frames {
            return fail(
                layout::INFO,
                format!(
                    "total_frames {} but episodes cover {next}",
                    self.info.total_frames
                ),
            );
        }
        if !self.sources.is_empty() && self.sources.len() != self.episodes.len() {
            return fail(
                layout::SOURCES,
                format!(
                    "{} rows for {} episodes",
                    self.sources.len(),
                    self.episodes.len()
                ),
            );
        }
        for (e, s) in self.episodes.iter().zip(&self.sources) {
            if !s.raw_actions_fit(e.length) {
                return fail(
                    layout::SOURCES,
                    format!(
                        "episode {} has {} frames and another number of raw actions",
                        e.episode_index, e.length
                    ),
                );
            }
        }
        if self.tasks.is_empty() || self.tasks.len() as u64 != self.info.total_tasks {
            return fail(
                layout::TASKS,
                format!(
                    "{} tasks, info.json says {}",
                    self.tasks.len(),
                    self.info.total_tasks
                ),
            );
        }
        Ok(())
    }

    /// Checks every data file against the metadata: row counts, one row group per episode and
    /// the index columns of every row (those `frames` checks), and every timestamp
    /// `frame_index / fps`. Reads all frames (but decodes no image).
    pub fn validate(&self) -> Result<()> {
        for e in &self.episodes {
            let rows = self.frames(e.episode_index)?;
            let fps = f64::from(self.info.fps);
            let off = rows
                .iter()
                .enumerate()
                .find(|(k, r)| (r.timestamp as f64 - *k as f64 / fps).abs() >= 1e-3);
            if let Some((k, r)) = off {
                return Err(Error::layout(
                    self.data_path(e),
                    format!(
                        "episode {} row {k} has timestamp {}, not frame_index / fps",
                        e.episode_index, r.timestamp
                    ),
                ));
            }
        }
        let mut files: Vec<(u64, u64)> = self
            .episodes
            .iter()
            .map(|e| (e.data_chunk_index, e.data_file_index))
            .collect();
        files.dedup();
        let rows: u64 = files
            .iter()
            .map(|(c, f)| {
                io::parquet_shape(&self.root.join(layout::data_file(*c, *f))).map(|s| s.0)
            })
            .sum::<Result<u64>>()?;
        if rows != self.info.total_frames {
            return Err(Error::layout(
                self.root.join("data"),
                format!("{rows} rows, total_frames is {}", self.info.total_frames),
            ));
        }
        Ok(())
    }

    /// The data file of an episode.
    pub fn data_path(&self, e: &EpisodeMeta) -> PathBuf {
        self.root
            .join(layout::data_file(e.data_chunk_index, e.data_file_index))
    }

    /// The frames of one episode, in order.
    pub fn frames(&self, episode_index: u64) -> Result<Vec<FrameRow>> {
        let e = self
            .episodes
            .get(episode_index as usize)
            .ok_or_else(|| Error::layout(&self.root, format!("no episode {episode_index}")))?;
        // One row group per episode: its position is its rank among the episodes of that file.
        let group = self.episodes[..episode_index as usize]
            .iter()
            .filter(|o| {
                (o.data_chunk_index, o.data_file_index) == (e.data_chunk_index, e.data_file_index)
            })
            .count();
        let path = self.data_path(e);
        let batches = io::read_parquet(&path, Some(vec![group]))?;
        // Sized by the rows read, not by the length `meta/episodes` claims.
        let mut rows = Vec::with_capacity(batches.iter().map(|b| b.num_rows()).sum());
        for b in &batches {
            rows.extend(
                tables::frame_rows(b, true)
                    .map_err(|e| Error::layout(&path, format!("episode {episode_index}: {e}")))?,
            );
        }
        if rows.len() as u64 != e.length {
            return Err(Error::layout(
                path,
                format!(
                    "episode {episode_index} has {} rows, expected {}",
                    rows.len(),
                    e.length
                ),
            ));
        }
        // Row groups in another order than `meta/episodes` would hand one episode's frames
        // to another (a held-out drive trained on): every row says whose it is.
        let from = e.dataset_from_index as i64;
        if let Some((k, r)) = rows.iter().enumerate().find(|(k, r)| {
            (r.episode_index, r.frame_index, r.index)
                != (episode_index as i64, *k as i64, from + *k as i64)
        }) {
            return Err(Error::layout(
                path,
                format!(
                    "row {k} of episode {episode_index} is frame {} of episode {} (index {}), \
                     not frame {k} (index {})",
                    r.frame_index,
                    r.episode_index,
                    r.index,
                    from + k as i64
                ),
            ));
        }
        Ok(rows)
    }

    /// Sizes, tasks, sources and action statistics, from the metadata alone.
    pub fn summary(&self) -> Result<DatasetSummary> {
        let mut sources = BTreeMap::new();
        for s in &self.sources {
            *sources.entry(s.file.clone()).or_default() += 1;
        }
        Ok(DatasetSummary {
            root: self.root.display().to_string(),
            fps: self.info.fps,
            episodes: self.info.total_episodes,
            frames: self.info.total_frames,
            image_size: self.info.image_size(),
            tasks: self.tasks.clone(),
            sources,
            lengths: self.episodes.iter().map(|e| e.length).collect(),
            action: self.stats()?.remove(layout::col::ACTION),
        })
    }

    /// `meta/stats.json`, per feature.
    pub fn stats(&self) -> Result<BTreeMap<String, FeatureStats>> {
        let path = self.root.join(layout::STATS);
        let json: serde_json::Map<String, serde_json::Value> = io::read_json(&path)?;
        json.iter()
            .map(|(k, v)| {
                crate::meta::stats_from_json(v)
                    .map(|s| (k.clone(), s))
                    .ok_or_else(|| Error::layout(&path, format!("statistics of {k} are malformed")))
            })
            .collect()
    }
}
