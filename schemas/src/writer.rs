//! Writes a dataset: logs are staged as part files (resumable), then assembled into the
//! LeRobot v3.0 layout in a sibling folder that replaces the dataset in one rename.

use std::collections::{BTreeMap, HashSet};
use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::episode::{EncodedFrame, Episode, EpisodeBuilder, FrameImage};
use crate::error::{Error, Result};
use crate::io::{self, ParquetOut};
use crate::layout::{self, col};
use crate::meta::{self, EpisodeMeta, Info, Source};
use crate::reader::Dataset;
use crate::stats::{FeatureStats, VectorStats};
use crate::tables::{self, Placement};

/// What every episode of a dataset shares.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetSpec {
    /// `(height, width)` of the stored images.
    pub image_size: (u32, u32),
    /// The task string of every episode.
    pub task: String,
    /// A data file rolls over once it holds this many bytes (LeRobot's default: 100 MB; whole
    /// MB, as `info.json` records it).
    pub data_file_bytes: u64,
    /// The data files get a `weight` column (curated exports with `--weights`).
    pub weighted: bool,
}

impl DatasetSpec {
    /// A spec with LeRobot's default data-file size.
    pub fn new(image_size: (u32, u32), task: impl Into<String>) -> Self {
        DatasetSpec {
            image_size,
            task: task.into(),
            data_file_bytes: layout::DATA_FILE_SIZE_MB << 20,
            weighted: false,
        }
    }
}

/// One converted log, ready to be staged.
#[derive(Debug, Clone)]
pub struct StagedLog {
    /// Resume key (content hash of the log + conversion options).
    pub key: String,
    /// The log as given by the user.
    pub file: String,
    /// Measured image rate of the log, frames per second.
    pub rate_hz: f64,
    /// Its episodes, in time order.
    pub episodes: Vec<Episode>,
}

/// Frames of an open episode written to the part at a time: bounds the PNGs held before they
/// go to the Parquet writer (which keeps the episode's row group until it ends).
const PART_BATCH: usize = 256;

/// One log being staged by [`DatasetWriter::stage_part`]: frames are pushed in order, each
/// episode ends with its provenance, and [`PartWriter::finish`] moves the part into place.
/// Dropped unfinished (the log failed midway), it leaves nothing behind.
pub struct PartWriter {
    out: ParquetOut,
    schema: arrow::datatypes::SchemaRef,
    path: PathBuf,
    meta: PartMeta,
    fps: u32,
    image_size: (u32, u32),
    /// Rows of the episodes already ended.
    rows: i64,
    /// The open episode (its frames up to the last `PART_BATCH` are already written).
    open: EpisodeBuilder,
}

impl PartWriter {
    /// Appends a frame to the open episode; `rgb` is interleaved RGB8 of the dataset's size.
    pub fn push(&mut self, rgb: &[u8], action: [f32; 2], log_time_ns: i64) -> Result<()> {
        let image = FrameImage::encode(rgb, self.image_size)?;
        self.push_image(image, action, log_time_ns, None)
    }

    /// Appends a frame whose image is encoded already ([`FrameImage::encode`]), with a weight
    /// for the `weight` column of a weighted dataset.
    pub fn push_image(
        &mut self,
        image: FrameImage,
        action: [f32; 2],
        log_time_ns: i64,
        weight: Option<f32>,
    ) -> Result<()> {
        self.open.push_image(image, action, log_time_ns, weight)?;
        if self.open.len().is_multiple_of(PART_BATCH) {
            let frames = self.open.take_frames();
            self.write_frames(&frames, self.open.len() - frames.len())?;
        }
        Ok(())
    }

    /// Log time of the open episode's first and last frame.
    pub fn open_time_range(&self) -> Option<(i64, i64)> {
        self.open.time_range()
    }

    /// Episodes ended so far.
    pub fn episodes(&self) -> usize {
        self.meta.episodes.len()
    }

    /// Frames of the episodes ended so far.
    pub fn frames(&self) -> u64 {
        self.rows as u64
    }

    /// Ends the open episode with its provenance; an empty one is not written.
    pub fn end_episode(&mut self, source: Source) -> Result<()> {
        let open = std::mem::replace(&mut self.open, EpisodeBuilder::new(self.image_size));
        let length = open.len();
        if length == 0 {
            return Ok(());
        }
        let episode = open.finish(source);
        self.write_frames(&episode.frames, length - episode.frames.len())?;
        self.close_episode(episode.source, length, episode.image_stats)
    }

    /// Writes a whole episode held in memory (no episode may be open); an empty one is not
    /// written.
    fn write_episode(&mut self, episode: &Episode) -> Result<()> {
        if episode.frames.is_empty() {
            return Ok(());
        }
        self.write_frames(&episode.frames, 0)?;
        self.close_episode(
            episode.source.clone(),
            episode.frames.len(),
            episode.image_stats.clone(),
        )
    }

    fn write_frames(&mut self, frames: &[EncodedFrame], first_frame: usize) -> Result<()> {
        if frames.is_empty() {
            return Ok(());
        }
        let at = Placement {
            episode_index: self.meta.episodes.len() as i64,
            first_index: self.rows + first_frame as i64,
            first_frame: first_frame as i64,
            fps: self.fps,
        };
        self.out
            .write(&tables::frames_batch(&self.schema, frames, at)?)
    }

    /// One row group per episode: [`DatasetWriter::finish`] reads a part an episode at a time.
    fn close_episode(
        &mut self,
        source: Source,
        length: usize,
        image_stats: FeatureStats,
    ) -> Result<()> {
        if !source.raw_actions_fit(length as u64) {
            return Err(Error::Incompatible(format!(
                "an episode of {length} frames from {} has another number of raw actions",
                source.file
            )));
        }
        self.out.end_row_group()?;
        self.rows += length as i64;
        self.meta.episodes.push(PartEpisode {
            source,
            length,
            image_stats,
        });
        Ok(())
    }

    /// Closes the part (its episode list in the footer) and moves it into place; an open
    /// episode is dropped, so end it first.
    pub fn finish(self) -> Result<()> {
        let json = serde_json::to_string(&self.meta).map_err(|source| Error::Json {
            path: self.path.clone(),
            source,
        })?;
        self.out.finish_with(vec![(PART_META_KEY.into(), json)])
    }
}

/// What [`DatasetWriter::finish`] did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WriteSummary {
    /// The dataset's frame rate.
    pub fps: u32,
    /// Episodes added by this run.
    pub new_episodes: u64,
    /// Frames added by this run.
    pub new_frames: u64,
    /// Episodes in the dataset now.
    pub total_episodes: u64,
    /// Frames in the dataset now.
    pub total_frames: u64,
    /// Logs that were already in the dataset and were skipped.
    pub already_present: Vec<String>,
    /// Logs whose camera is slower than the `--fps` asked for: stored one frame per row, so
    /// their `timestamp` runs faster than real time (`log_time_ns` keeps the real times).
    pub slower_than_fps: Vec<String>,
}

#[derive(Serialize, Deserialize)]
struct PartEpisode {
    source: Source,
    length: usize,
    image_stats: FeatureStats,
}

#[derive(Serialize, Deserialize)]
struct PartMeta {
    file: String,
    rate_hz: f64,
    episodes: Vec<PartEpisode>,
}

const PART_META_KEY: &str = "qbc.part";

/// Builds or extends the dataset at a root folder. Nothing under the root changes until
/// [`DatasetWriter::finish`], which swaps the complete new dataset in.
#[derive(Debug)]
pub struct DatasetWriter {
    root: PathBuf,
    staging: PathBuf,
    spec: DatasetSpec,
    existing: Option<Dataset>,
    /// Held (an advisory lock on `staging/lock`) until the writer is dropped.
    _lock: fs::File,
}

impl DatasetWriter {
    /// Opens `root` for writing: an existing dataset there is extended (its image size must
    /// match), a missing one is created. Parts staged by an interrupted run are kept.
    ///
    /// One writer at a time: the staging folder holds a lock file, and a second writer of
    /// the same dataset (another `qbc ingest` or `qbc export`) fails at once, naming it,
    /// instead of mixing its parts with the first one's.
    pub fn open(root: &Path, spec: DatasetSpec) -> Result<Self> {
        // Checked before anything is created, so a refused root gets no staging folder...
        Self::existing(root, &spec)?;
        let staging = layout::staging_dir(root);
        let parts = staging.join("parts");
        fs::create_dir_all(&parts).map_err(Error::io(&staging))?;
        let lock = lock(root, &staging)?;
        io::recover_replaced(root, layout::INFO)?;
        // ...and again under the lock: another writer may have finished meanwhile.
        let existing = Self::existing(root, &spec)?;
        // Parts a killed run left half-written (still under their temporary names) are useless.
        for entry in fs::read_dir(&parts).map_err(Error::io(&parts))?.flatten() {
            if entry.file_name().to_string_lossy().contains(".tmp-") {
                fs::remove_file(entry.path()).map_err(Error::io(entry.path()))?;
            }
        }
        Ok(DatasetWriter {
            root: root.into(),
            staging,
            spec,
            existing,
            _lock: lock,
        })
    }

    /// The dataset at `root`, if there is one, after checking that `spec` can extend it; an
    /// error if `root` is something else.
    fn existing(root: &Path, spec: &DatasetSpec) -> Result<Option<Dataset>> {
        if !root.join(layout::INFO).exists() {
            let occupied = root.exists()
                && fs::read_dir(root)
                    .map_err(Error::io(root))?
                    .next()
                    .is_some();
            if occupied {
                return Err(Error::layout(
                    root,
                    "exists, is not empty and is not a dataset",
                ));
            }
            return Ok(None);
        }
        let ds = Dataset::open(root)?;
        if ds.info.weighted() != spec.weighted {
            return Err(Error::Incompatible(format!(
                "{} {} a weight column; this run would write frames {}",
                root.display(),
                if ds.info.weighted() { "has" } else { "has no" },
                if spec.weighted { "with one" } else { "without" },
            )));
        }
        if ds.info.image_size() != Some(spec.image_size) {
            return Err(Error::Incompatible(format!(
                "{} stores {:?} images, this run makes {:?}",
                root.display(),
                ds.info.image_size(),
                spec.image_size
            )));
        }
        Ok(Some(ds))
    }

    /// The log with this key is already part of the dataset.
    pub fn contains(&self, key: &str) -> bool {
        self.existing
            .as_ref()
            .is_some_and(|d| d.sources.iter().any(|s| s.key == key))
    }

    /// The log with this key was staged by this or an interrupted earlier run.
    pub fn is_staged(&self, key: &str) -> bool {
        self.part_path(key).exists()
    }

    fn part_path(&self, key: &str) -> PathBuf {
        self.staging.join("parts").join(format!("{key}.parquet"))
    }

    /// Starts staging one log whose image rate is `rate_hz`: its episodes are written to the
    /// part as they come ([`PartWriter`]), so memory holds one episode, not a log. Safe to call
    /// from several threads.
    pub fn stage_part(&self, key: &str, file: &str, rate_hz: f64) -> Result<PartWriter> {
        let schema = tables::frame_schema(self.spec.image_size, self.spec.weighted);
        let path = self.part_path(key);
        Ok(PartWriter {
            out: ParquetOut::create(&path, schema.clone(), Vec::new())?,
            schema,
            path,
            meta: PartMeta {
                file: file.into(),
                rate_hz,
                episodes: Vec::new(),
            },
            fps: rate_hz.round().max(1.0) as u32,
            image_size: self.spec.image_size,
            rows: 0,
            open: EpisodeBuilder::new(self.spec.image_size),
        })
    }

    /// Stages one converted log held in memory (atomically; safe to call from several threads).
    pub fn stage(&self, log: &StagedLog) -> Result<()> {
        let mut part = self.stage_part(&log.key, &log.file, log.rate_hz)?;
        for episode in &log.episodes {
            part.write_episode(episode)?;
        }
        part.finish()
    }

    /// Leaves the dataset as it is; the staging folder goes too unless it holds parts of an
    /// interrupted run (kept for the next run to resume).
    pub fn close_unchanged(self) -> Result<()> {
        let parts = self.staging.join("parts");
        let empty = fs::read_dir(&parts)
            .map_err(Error::io(&parts))?
            .next()
            .is_none();
        if empty {
            fs::remove_dir_all(&self.staging).map_err(Error::io(&self.staging))?;
        }
        Ok(())
    }

    /// Assembles the staged logs, in the order of `keys`, after the existing episodes and
    /// swaps the result into place. `fps` overrides the rate taken from the logs.
    pub fn finish(self, keys: &[String], fps: Option<u32>) -> Result<WriteSummary> {
        Ok(self.finish_with(keys, fps, |_, _| Ok(()))?.0)
    }

    /// [`DatasetWriter::finish`], with `also` writing more files into the new dataset (whose
    /// root it is given) before it is swapped in: they arrive with it or not at all.
    pub fn finish_with<T>(
        self,
        keys: &[String],
        fps: Option<u32>,
        also: impl FnOnce(&Path, &WriteSummary) -> Result<T>,
    ) -> Result<(WriteSummary, T)> {
        let mut already_present = Vec::new();
        let mut parts = Vec::new();
        let mut seen = HashSet::new();
        for key in keys {
            if !seen.insert(key.clone()) {
                continue;
            }
            if self.contains(key) {
                already_present.push(key.clone());
            } else if self.is_staged(key) {
                // Only the footer now; the frames are streamed one part at a time below.
                let path = self.part_path(key);
                let json = io::parquet_key_value(&path, PART_META_KEY)?
                    .ok_or_else(|| Error::layout(&path, "staged part without qbc.part metadata"))?;
                let meta: PartMeta = serde_json::from_str(&json).map_err(|source| Error::Json {
                    path: path.clone(),
                    source,
                })?;
                parts.push((path, meta));
            }
        }
        let (fps, slower_than_fps) = self.choose_fps(&parts, fps)?;
        let new_root = self.staging.join("dataset");
        if new_root.exists() {
            fs::remove_dir_all(&new_root).map_err(Error::io(&new_root))?;
        }
        let (mut episodes, mut sources, mut next_file) = match &self.existing {
            Some(ds) => {
                link_data_files(ds, &new_root)?;
                let last = ds
                    .episodes
                    .iter()
                    .map(|e| (e.data_chunk_index, e.data_file_index))
                    .max();
                (
                    ds.episodes.clone(),
                    ds.sources.clone(),
                    last.map_or((0, 0), |(c, f)| layout::next_chunk_file(c, f)),
                )
            }
            None => (Vec::new(), Vec::new(), (0, 0)),
        };
        let schema = tables::frame_schema(self.spec.image_size, self.spec.weighted);
        let mut out: Option<(ParquetOut, (u64, u64))> = None;
        let mut next_index = episodes.last().map_or(0, |e| e.dataset_to_index);
        let (mut new_episodes, mut new_frames) = (0, 0);
        for (path, meta) in parts {
            // One episode in memory at a time: a part holds one row group per episode.
            let part = io::RowGroups::open(&path)?;
            let (rows, groups) = part.shape();
            let lengths: u64 = meta.episodes.iter().map(|e| e.length as u64).sum();
            let raw_in_step =
                (meta.episodes.iter()).all(|e| e.source.raw_actions_fit(e.length as u64));
            if (rows, groups) != (lengths, meta.episodes.len()) || !raw_in_step {
                return Err(Error::layout(
                    &path,
                    "staged part does not match its episode list",
                ));
            }
            for (group, part_ep) in meta.episodes.into_iter().enumerate() {
                let batches = part.read(group)?;
                let batch = arrow::compute::concat_batches(&schema, &batches)?;
                if batch.num_rows() != part_ep.length {
                    return Err(Error::layout(
                        &path,
                        "staged part does not match its episode list",
                    ));
                }
                let episode_index = episodes.len() as u64;
                let at = Placement {
                    episode_index: episode_index as i64,
                    first_index: next_index as i64,
                    first_frame: 0,
                    fps,
                };
                let batch = tables::reindex_batch(&schema, &batch, at)?;
                // Roll over to a new data file once the current one is full.
                if let Some((o, _)) =
                    out.take_if(|(o, _)| o.bytes_written() as u64 > self.spec.data_file_bytes)
                {
                    o.finish()?;
                }
                let (writer, (chunk, file)) = match out.take() {
                    Some(open) => out.insert(open),
                    None => {
                        let (c, f) = next_file;
                        next_file = layout::next_chunk_file(c, f);
                        let path = new_root.join(layout::data_file(c, f));
                        out.insert((
                            ParquetOut::create(&path, schema.clone(), Vec::new())?,
                            (c, f),
                        ))
                    }
                };
                writer.write_row_group(&batch)?;
                let length = batch.num_rows() as u64;
                let mut stats = frame_stats(&batch)?;
                stats.insert(col::IMAGE.into(), part_ep.image_stats);
                episodes.push(EpisodeMeta {
                    episode_index,
                    tasks: vec![self.spec.task.clone()],
                    length,
                    dataset_from_index: next_index,
                    dataset_to_index: next_index + length,
                    data_chunk_index: *chunk,
                    data_file_index: *file,
                    stats,
                });
                sources.push(part_ep.source);
                next_index += length;
                new_episodes += 1;
                new_frames += length;
            }
        }
        if let Some((o, _)) = out {
            o.finish()?;
        }
        if episodes.is_empty() {
            return Err(Error::Incompatible(
                "no episode to write: every log failed or held no drive".into(),
            ));
        }
        self.write_meta(&new_root, fps, &episodes, &sources)?;
        let summary = WriteSummary {
            fps,
            new_episodes,
            new_frames,
            total_episodes: episodes.len() as u64,
            total_frames: next_index,
            already_present,
            slower_than_fps,
        };
        let extra = also(&new_root, &summary)?;
        io::replace_dir(&new_root, &self.root)?;
        fs::remove_dir_all(&self.staging).map_err(Error::io(&self.staging))?;
        Ok((summary, extra))
    }

    /// The dataset's fps: the existing one, the override, or the median log rate rounded; every
    /// new log must be within 10% of it.
    fn choose_fps(
        &self,
        parts: &[(PathBuf, PartMeta)],
        fps: Option<u32>,
    ) -> Result<(u32, Vec<String>)> {
        let mut rates: Vec<f64> = parts
            .iter()
            .filter(|(_, m)| !m.episodes.is_empty())
            .map(|(_, m)| m.rate_hz)
            .collect();
        rates.sort_by(f64::total_cmp);
        let chosen = match (self.existing.as_ref().map(|d| d.info.fps), fps) {
            (Some(existing), _) => existing,
            (None, Some(f)) => f,
            (None, None) => rates
                .get(rates.len() / 2)
                .map_or(1, |r| r.round().max(1.0) as u32),
        };
        let describe = |m: &PartMeta| format!("{} ({:.2} Hz)", m.file, m.rate_hz);
        let off = |m: &PartMeta| (m.rate_hz - chosen as f64).abs() > 0.1 * chosen as f64;
        // A rate the user asked for takes cameras slower than it as they are (LeRobot's fps
        // is a whole number, so a camera under 1 Hz has no other way in); faster ones were
        // subsampled to it by ingest.
        let (slower, off): (Vec<&PartMeta>, Vec<&PartMeta>) = parts
            .iter()
            .map(|(_, m)| m)
            .filter(|m| !m.episodes.is_empty() && off(m))
            .partition(|m| fps.is_some() && m.rate_hz < chosen as f64);
        if !off.is_empty() {
            let names: Vec<String> = off.iter().map(|m| describe(m)).collect();
            return Err(Error::Incompatible(format!(
                "image rates differ by more than 10% from {chosen} fps: {}; pass --fps to \
                 subsample faster cameras to a common rate (slower ones are then stored one \
                 frame per row)",
                names.join(", ")
            )));
        }
        Ok((chosen, slower.iter().map(|m| describe(m)).collect()))
    }

    fn write_meta(
        &self,
        root: &Path,
        fps: u32,
        episodes: &[EpisodeMeta],
        sources: &[Source],
    ) -> Result<()> {
        let total_frames = episodes.last().map_or(0, |e| e.dataset_to_index);
        let info = Info::new(
            fps,
            self.spec.image_size,
            self.spec.weighted,
            (self.spec.data_file_bytes >> 20).max(1),
            episodes.len() as u64,
            total_frames,
            1,
        );
        io::write_json(&root.join(layout::INFO), &info)?;
        let mut stats = serde_json::Map::new();
        for (name, feature) in &info.features {
            let parts: Vec<&FeatureStats> =
                episodes.iter().filter_map(|e| e.stats.get(name)).collect();
            match FeatureStats::aggregate(parts.iter().copied()) {
                Some(s) => {
                    stats.insert(name.clone(), meta::stats_to_json(feature, &s));
                }
                // Episodes read from another writer's table, whose statistics disagree.
                None if parts.iter().any(|p| p.count > 0) => {
                    return Err(Error::layout(
                        root.join(layout::STATS),
                        format!(
                            "the episodes' statistics of {name} cannot be pooled: of different dimensions, or counts past 2^64"
                        ),
                    ));
                }
                None => {}
            }
        }
        io::write_json(&root.join(layout::STATS), &Value::Object(stats))?;
        io::write_parquet(
            &root.join(layout::TASKS),
            &[tables::tasks_batch(std::slice::from_ref(&self.spec.task))?],
        )?;
        io::write_parquet(
            &root.join(layout::episodes_file(0, 0)),
            &[tables::episodes_batch(episodes, &info.features)?],
        )?;
        io::write_parquet(
            &root.join(layout::SOURCES),
            &[tables::sources_batch(sources)?],
        )
    }
}

/// Statistics of the numeric columns of one episode's batch.
/// Takes the writer's lock in `staging`; fails at once when another writer holds it.
fn lock(root: &Path, staging: &Path) -> Result<fs::File> {
    use std::os::unix::fs::MetadataExt;
    let path = staging.join("lock");
    // A writer that finishes removes the staging folder with its lock file; one that had
    // opened the old file before then locks a file no one else can see, so it checks that its
    // file is still the one at `path`, and tries again if not.
    for _ in 0..3 {
        let file = fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(Error::io(&path))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(fs::TryLockError::WouldBlock) => {
                return Err(Error::layout(
                    root,
                    format!(
                        "another qbc run is writing this dataset (it holds {}); wait for it to end",
                        path.display()
                    ),
                ));
            }
            Err(fs::TryLockError::Error(e)) => return Err(Error::io(&path)(e)),
        }
        let same = fs::metadata(&path)
            .ok()
            .zip(file.metadata().ok())
            .is_some_and(|(a, b)| (a.dev(), a.ino()) == (b.dev(), b.ino()));
        if same {
            return Ok(file);
        }
        let parts = staging.join("parts");
        fs::create_dir_all(&parts).map_err(Error::io(&parts))?;
    }
    Err(Error::layout(&path, "the lock file keeps being replaced"))
}

fn frame_stats(batch: &arrow::array::RecordBatch) -> Result<BTreeMap<String, FeatureStats>> {
    let rows = tables::frame_rows(batch, false)?;
    let mut out = BTreeMap::new();
    let mut add = |name: &str, dims: usize, f: &dyn Fn(&tables::FrameRow) -> Vec<f64>| {
        let mut s = VectorStats::new(dims);
        rows.iter().for_each(|r| s.push(&f(r)));
        out.insert(name.to_string(), s.finish());
    };
    add(col::ACTION, 2, &|r| {
        r.action.iter().map(|v| *v as f64).collect()
    });
    add(col::TIMESTAMP, 1, &|r| vec![r.timestamp as f64]);
    add(col::FRAME_INDEX, 1, &|r| vec![r.frame_index as f64]);
    add(col::EPISODE_INDEX, 1, &|r| vec![r.episode_index as f64]);
    add(col::INDEX, 1, &|r| vec![r.index as f64]);
    add(col::TASK_INDEX, 1, &|_| vec![0.0]);
    add(col::LOG_TIME_NS, 1, &|r| vec![r.log_time_ns as f64]);
    if rows.iter().any(|r| r.weight.is_some()) {
        add(col::WEIGHT, 1, &|r| vec![r.weight.unwrap_or(1.0) as f64]);
    }
    Ok(out)
}

/// Hard-links (or copies, across file systems) the existing data files into the new tree.
fn link_data_files(ds: &Dataset, new_root: &Path) -> Result<()> {
    let files: std::collections::BTreeSet<(u64, u64)> = ds
        .episodes
        .iter()
        .map(|e| (e.data_chunk_index, e.data_file_index))
        .collect();
    for (c, f) in files {
        let rel = layout::data_file(c, f);
        let (from, to) = (ds.root.join(&rel), new_root.join(&rel));
        io::create_parent(&to)?;
        if fs::hard_link(&from, &to).is_err() {
            fs::copy(&from, &to).map_err(Error::io(&from))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::EpisodeBuilder;
    use crate::meta::SplitReason;

    fn staged(key: &str, frames: usize) -> StagedLog {
        let mut b = EpisodeBuilder::new((4, 4));
        for k in 0..frames {
            b.push(&[k as u8; 48], [0.5, -0.1], 1_000 + k as i64)
                .expect("push");
        }
        let source = Source {
            file: format!("{key}.mcap"),
            key: key.into(),
            image_topic: "/cam".into(),
            image_type: "sensor_msgs/msg/Image".into(),
            action_topic: "/joy".into(),
            action_type: "sensor_msgs/msg/Joy".into(),
            start_log_time_ns: 1_000,
            end_log_time_ns: 1_000 + frames as i64,
            split_reason: SplitReason::Stop,
            options_json: "{}".into(),
            raw_action: None,
        };
        StagedLog {
            key: key.into(),
            file: source.file.clone(),
            rate_hz: 10.0,
            episodes: vec![b.finish(source)],
        }
    }

    /// The `dataset` fuzz target's finding: a data file whose footer gives a column chunk a
    /// negative offset made the `parquet` crate panic; reading it is an error naming the file.
    #[test]
    fn a_data_file_whose_footer_points_outside_it_is_an_error_not_a_panic() {
        let input = include_bytes!("../testdata/fuzz/dataset-panic-39494566.bin");
        let tmp = tempfile::tempdir().expect("tmp");
        let root = tmp.path().join("ds");
        let w = DatasetWriter::open(&root, DatasetSpec::new((4, 4), "t")).expect("open");
        w.stage(&staged("a", 3)).expect("stage");
        w.finish(&["a".into()], None).expect("finish");
        let data = root.join(layout::data_file(0, 0));
        fs::write(&data, &input[1..]).expect("write");
        let ds = Dataset::open(&root).expect("open");
        let e = ds.frames(0).expect_err("a damaged data file");
        assert!(e.to_string().contains("claims bytes"), "{e}");
        assert!(ds.validate().is_err());
    }

    /// The `dataset` fuzz target's finding of 2026-12-20: an episode table whose embedded
    /// Arrow schema (`ARROW:schema`) names a type tag that does not exist made arrow-ipc panic
    /// ("Type <UNKNOWN 196> not supported"); opening the dataset is an error naming the file.
    #[test]
    fn an_episode_table_with_a_damaged_arrow_schema_is_an_error_not_a_panic() {
        let input = include_bytes!("../testdata/fuzz/dataset-panic-arrow-schema.bin");
        let tmp = tempfile::tempdir().expect("tmp");
        let root = tmp.path().join("ds");
        let w = DatasetWriter::open(&root, DatasetSpec::new((4, 4), "t")).expect("open");
        w.stage(&staged("a", 3)).expect("stage");
        w.finish(&["a".into()], None).expect("finish");
        let episodes = root.join("meta/episodes/chunk-000/file-000.parquet");
        assert!(episodes.is_file());
        fs::write(&episodes, &input[1..]).expect("write");
        let e = Dataset::open(&root).err().map(|e| e.to_string());
        assert!(
            e.as_deref().is_some_and(|e| e.contains("file-000.parquet")
                && e.contains("ARROW:schema")
                && e.contains("damaged")),
            "{e:?}"
        );
    }

    /// Row groups in another order than `meta/episodes` (another writer's file, or one
    /// rewritten) would hand one episode's frames to the other: reading says whose they are.
    #[test]
    fn frames_of_another_episode_are_refused() {
        let tmp = tempfile::tempdir().expect("tmp");
        let root = tmp.path().join("ds");
        let w = DatasetWriter::open(&root, DatasetSpec::new((4, 4), "t")).expect("open");
        w.stage(&staged("a", 3)).expect("stage");
        w.stage(&staged("b", 3)).expect("stage");
        w.finish(&["a".into(), "b".into()], None).expect("finish");
        let ds = Dataset::open(&root).expect("open");
        assert_eq!(ds.frames(1).expect("episode 1")[2].index, 5);
        let data = root.join(layout::data_file(0, 0));
        let group = |g: usize| io::read_parquet(&data, Some(vec![g])).expect("read");
        let groups = [group(1), group(0)].concat();
        io::write_parquet(&data, &groups).expect("rewrite");
        let e = Dataset::open(&root)
            .expect("open")
            .frames(0)
            .expect_err("swapped");
        assert!(
            e.to_string()
                .contains("row 0 of episode 0 is frame 0 of episode 1"),
            "{e}"
        );
    }

    /// PNG bytes are stored as they are (they do not compress further); the small columns are
    /// Snappy-compressed.
    #[test]
    fn png_bytes_are_stored_uncompressed() {
        let tmp = tempfile::tempdir().expect("tmp");
        let root = tmp.path().join("ds");
        let w = DatasetWriter::open(&root, DatasetSpec::new((4, 4), "t")).expect("open");
        w.stage(&staged("a", 3)).expect("stage");
        w.finish(&["a".into()], None).expect("finish");
        let file = fs::File::open(root.join(layout::data_file(0, 0))).expect("data file");
        let md = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
            .expect("parquet")
            .metadata()
            .clone();
        let codec = |path: &str| {
            let columns = md.row_group(0).columns();
            let c = columns.iter().find(|c| c.column_path().string() == path);
            c.map(|c| c.compression())
        };
        use parquet::basic::Compression;
        let png = format!("{}.bytes", col::IMAGE);
        assert_eq!(codec(&png), Some(Compression::UNCOMPRESSED));
        assert!(matches!(
            codec(col::EPISODE_INDEX),
            Some(Compression::SNAPPY)
        ));
    }

    #[test]
    fn a_swap_killed_between_its_renames_is_undone_by_the_next_writer() {
        let tmp = tempfile::tempdir().expect("tmp");
        let root = tmp.path().join("ds");
        let spec = || DatasetSpec::new((4, 4), "t");
        let w = DatasetWriter::open(&root, spec()).expect("open");
        w.stage(&staged("a", 3)).expect("stage");
        w.finish(&["a".into()], None).expect("finish");
        // The fallback's first rename done, the second not: no dataset at `root`.
        fs::rename(&root, io::displaced(&root)).expect("rename");
        let w = DatasetWriter::open(&root, spec()).expect("reopen");
        assert!(w.contains("a"), "the old dataset is back");
        w.stage(&staged("b", 2)).expect("stage");
        let summary = w.finish(&["b".into()], None).expect("finish");
        assert_eq!(summary.total_episodes, 2);
        assert!(!io::displaced(&root).exists());
    }

    #[test]
    fn a_second_writer_of_the_same_dataset_is_refused_until_the_first_ends() {
        let tmp = tempfile::tempdir().expect("tmp");
        let root = tmp.path().join("ds");
        let spec = || DatasetSpec::new((4, 4), "t");
        let first = DatasetWriter::open(&root, spec()).expect("first");
        first.stage(&staged("a", 3)).expect("stage");
        let e = DatasetWriter::open(&root, spec()).expect_err("second");
        assert!(e.to_string().contains("another qbc run is writing"), "{e}");
        assert!(first.is_staged("a"), "the refused writer removed nothing");
        first.finish(&["a".into()], None).expect("finish");
        let second = DatasetWriter::open(&root, spec()).expect("after the first");
        assert!(second.contains("a"));
        second.close_unchanged().expect("close");
        assert!(!layout::staging_dir(&root).exists());
    }

    #[test]
    fn a_crash_before_finish_leaves_no_dataset_and_resumes() {
        let dir = tempfile::tempdir().expect("tmp");
        let root = dir.path().join("ds");
        let spec = DatasetSpec::new((4, 4), "task");
        let w = DatasetWriter::open(&root, spec.clone()).expect("open");
        w.stage(&staged("a", 5)).expect("stage");
        drop(w); // the process dies here
        assert!(
            !root.join(layout::INFO).exists(),
            "nothing half-written at the root"
        );
        let w = DatasetWriter::open(&root, spec.clone()).expect("reopen");
        assert!(w.is_staged("a"));
        w.stage(&staged("b", 3)).expect("stage");
        let summary = w.finish(&["a".into(), "b".into()], None).expect("finish");
        assert_eq!(
            (summary.total_episodes, summary.total_frames, summary.fps),
            (2, 8, 10)
        );
        assert!(!layout::staging_dir(&root).exists());
        let ds = Dataset::open(&root).expect("dataset");
        ds.validate().expect("valid");
        assert_eq!(ds.sources[1].file, "b.mcap");
        // Appending goes after the existing episodes, into a new data file.
        let w = DatasetWriter::open(&root, spec).expect("append");
        assert!(w.contains("a") && !w.contains("c"));
        w.stage(&staged("c", 2)).expect("stage");
        w.finish(&["a".into(), "c".into()], None).expect("finish");
        let ds = Dataset::open(&root).expect("dataset");
        ds.validate().expect("valid after append");
        assert_eq!(ds.episodes[2].dataset_from_index, 8);
        assert_eq!(ds.episodes[2].data_file_index, 1);
        assert_eq!(ds.stats().expect("stats")["action"].count, 10);
    }

    #[test]
    fn rates_more_than_ten_percent_apart_are_refused_with_the_logs_named() {
        let dir = tempfile::tempdir().expect("tmp");
        let root = dir.path().join("ds");
        let w = DatasetWriter::open(&root, DatasetSpec::new((4, 4), "task")).expect("open");
        w.stage(&staged("a", 2)).expect("stage");
        let mut slow = staged("b", 2);
        slow.rate_hz = 5.0;
        w.stage(&slow).expect("stage");
        let e = w
            .finish(&["a".into(), "b".into()], None)
            .expect_err("mismatch")
            .to_string();
        assert!(e.contains("b.mcap (5.00 Hz)") && e.contains("--fps"), "{e}");
        assert!(!root.exists());
    }
}
