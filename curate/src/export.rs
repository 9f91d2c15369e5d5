//! `qbc export`: a curated LeRobot v3.0 dataset made from a scored one. Flagged segments (or
//! whole flagged episodes) are left out; an episode with a segment cut out of its middle
//! becomes two episodes, since LeRobot's `timestamp = frame_index / fps` has no gaps. The
//! dataset's `meta/qbc/curation.json` says what was removed and why.

use std::collections::hash_map::Entry;
use std::collections::{HashMap, HashSet};
use std::ops::Range;
use std::path::Path;

use serde::{Deserialize, Serialize};

use qbc_schemas::curation::SampleScore;
use qbc_schemas::curation::{self, files};
use qbc_schemas::{
    Dataset, DatasetSpec, DatasetWriter, FrameImage, FrameRow, PartWriter, SplitReason, decode_png,
    layout, read_json, write_json,
};

use crate::error::{Error, Result};
use crate::score::{Summary, merge_runs};

/// What to leave out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Drop {
    /// The frames of flagged segments.
    Segments,
    /// Every frame of a flagged episode.
    Episodes,
    /// Nothing (with `weights`: the whole dataset, weighted).
    Nothing,
}

/// How to export.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExportOptions {
    /// What to leave out.
    pub drop: Drop,
    /// Pieces of an episode shorter than this many frames after a cut are left out too.
    pub min_frames: usize,
    /// Add a `weight` column (`ρ / mean ρ` of the scores) for weighted training elsewhere.
    pub weights: bool,
}

impl Default for ExportOptions {
    fn default() -> Self {
        ExportOptions {
            drop: Drop::Segments,
            min_frames: 10,
            weights: false,
        }
    }
}

/// One range of frames left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Removal {
    /// Episode of the scored dataset.
    pub episode_index: u64,
    /// Frames (positions in that episode).
    pub frames: Range<u64>,
    /// Log time of its first frame.
    pub start_log_time_ns: i64,
    /// Log time of its last frame.
    pub end_log_time_ns: i64,
    /// The source log.
    pub source_file: String,
    /// Why.
    pub reason: String,
}

/// What [`export`] did; also the content of `meta/qbc/curation.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExportSummary {
    /// The dataset exported from.
    pub from_dataset: String,
    /// The scores folder used.
    pub scores: String,
    /// The policy run that scored it.
    pub run: String,
    /// The q of the scores.
    pub q: f64,
    /// The options.
    pub options: ExportOptions,
    /// Episodes before and after.
    pub episodes: Kept,
    /// Frames before and after.
    pub frames: Kept,
    /// Every range left out.
    pub removed: Vec<Removal>,
}

/// A count before and after the export.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Kept {
    /// In the scored dataset.
    pub before: u64,
    /// In the export.
    pub after: u64,
}

/// Exports `ds` without what the scores folder `scores` flagged into a new dataset at `out`.
pub fn export(ds: &Dataset, scores: &Path, out: &Path, o: &ExportOptions) -> Result<ExportSummary> {
    let dataset = &ds.root;
    let summary: Summary = read_json(&scores.join(files::SUMMARY))?;
    let samples = curation::read_samples(&scores.join(files::SAMPLES))?;
    if samples.len() as u64 != ds.info.total_frames {
        return Err(Error::Options(format!(
            "{} scores {} frames but {} has {}: score this dataset first",
            scores.display(),
            samples.len(),
            dataset.display(),
            ds.info.total_frames
        )));
    }
    if out.exists() {
        return Err(Error::Options(format!(
            "{} exists; export writes a new dataset",
            out.display()
        )));
    }
    let size = ds
        .info
        .image_size()
        .ok_or_else(|| qbc_schemas::Error::layout(&ds.root, "no image feature"))?;
    let task = ds.tasks.first().cloned().unwrap_or_default();
    let mut spec = DatasetSpec::new(size, task);
    spec.data_file_bytes = ds.info.data_files_size_in_mb.saturating_mul(1 << 20);
    spec.weighted = o.weights;
    let writer = DatasetWriter::open(out, spec)?;
    let flagged_episodes: HashSet<i64> = summary.flagged_episodes.iter().copied().collect();

    let mut removed = Vec::new();
    let mut keys: Vec<String> = Vec::new();
    // One staged part per source log, as ingest stages them, written as the episodes come (one
    // episode in memory at a time) and finished after the log's last episode.
    let mut parts: HashMap<String, PartWriter> = HashMap::new();
    let mut last_of: HashMap<&str, u64> = HashMap::new();
    for (e, s) in ds.episodes.iter().zip(&ds.sources) {
        last_of.insert(&s.key, e.episode_index);
    }
    let mut frames_out = 0;
    for e in &ds.episodes {
        let source = ds.sources.get(e.episode_index as usize).ok_or_else(|| {
            qbc_schemas::Error::layout(
                ds.root.join(layout::SOURCES),
                format!("no source for episode {}", e.episode_index),
            )
        })?;
        let scored = &samples[e.dataset_from_index as usize..e.dataset_to_index as usize];
        let keep: Vec<bool> = match o.drop {
            Drop::Segments => scored.iter().map(|s| !s.flagged).collect(),
            Drop::Episodes => {
                vec![!flagged_episodes.contains(&(e.episode_index as i64)); scored.len()]
            }
            Drop::Nothing => vec![true; scored.len()],
        };
        let reason_of_drop = match o.drop {
            Drop::Segments => "flagged segment".to_string(),
            Drop::Episodes => "flagged episode".to_string(),
            Drop::Nothing => String::new(),
        };
        let rows = ds.frames(e.episode_index)?;
        // Another dataset of as many frames has the same `index` column: its frames are
        // told apart by their episode, position and log time.
        let same = |s: &SampleScore, r: &FrameRow| {
            (s.episode_index, s.frame_index, s.index, s.log_time_ns)
                == (r.episode_index, r.frame_index, r.index, r.log_time_ns)
        };
        if !scored.iter().zip(&rows).all(|(s, r)| same(s, r)) {
            return Err(Error::Options(format!(
                "{} does not score the frames of episode {} of {}",
                scores.display(),
                e.episode_index,
                dataset.display()
            )));
        }
        let removal = |r: Range<usize>, reason: &str| Removal {
            episode_index: e.episode_index,
            frames: r.start as u64..r.end as u64,
            start_log_time_ns: rows[r.start].log_time_ns,
            end_log_time_ns: rows[r.end - 1].log_time_ns,
            source_file: source.file.clone(),
            reason: reason.to_string(),
        };
        // Removed runs, then the kept runs between them: runs without gaps, any length.
        let dropped: Vec<bool> = keep.iter().map(|k| !k).collect();
        removed.extend(
            merge_runs(&dropped, 0, 1)
                .into_iter()
                .map(|r| removal(r, &reason_of_drop)),
        );
        for r in merge_runs(&keep, 0, 1) {
            if r.len() < o.min_frames.max(1) {
                let why = format!("kept piece shorter than {} frames", o.min_frames);
                removed.push(removal(r, &why));
                continue;
            }
            let part = match parts.entry(source.key.clone()) {
                Entry::Occupied(p) => p.into_mut(),
                Entry::Vacant(v) => {
                    keys.push(source.key.clone());
                    let rate = ds.info.fps as f64;
                    v.insert(writer.stage_part(&source.key, &source.file, rate)?)
                }
            };
            for (row, s) in rows[r.clone()].iter().zip(&scored[r.clone()]) {
                let (rgb, _) = decode_png(&row.png)?;
                let weight = o.weights.then_some(s.weight);
                let image = FrameImage::encode(&rgb, size)?;
                part.push_image(image, row.action, row.log_time_ns, weight)?;
            }
            frames_out += r.len() as u64;
            let mut src = source.clone();
            if let Some(raw) = &mut src.raw_action {
                raw.values = raw
                    .values
                    .get(r.clone())
                    .map(<[_]>::to_vec)
                    .ok_or_else(|| {
                        qbc_schemas::Error::layout(
                            ds.root.join(layout::SOURCES),
                            format!(
                                "episode {} has fewer raw actions than frames",
                                e.episode_index
                            ),
                        )
                    })?;
            }
            src.start_log_time_ns = rows[r.start].log_time_ns;
            src.end_log_time_ns = rows[r.end - 1].log_time_ns;
            if r.end < rows.len() {
                src.split_reason = SplitReason::Curated;
            }
            part.end_episode(src)?;
        }
        if last_of.get(source.key.as_str()) == Some(&e.episode_index)
            && let Some(part) = parts.remove(&source.key)
        {
            part.finish()?;
        }
    }
    // Parts whose last episode was not met (a source list out of step with the episodes).
    for (_, part) in parts.drain() {
        part.finish()?;
    }
    removed.sort_by_key(|r| (r.episode_index, r.frames.start));
    if keys.is_empty() {
        writer.close_unchanged()?;
        return Err(Error::Options(
            "every frame would be removed; nothing to export".into(),
        ));
    }
    // The curation record goes into the new dataset before it is swapped in: a killed export
    // leaves no dataset, or one with its record.
    let (_, result) = writer.finish_with(&keys, Some(ds.info.fps), |root, written| {
        let summary = ExportSummary {
            from_dataset: dataset.display().to_string(),
            scores: scores.display().to_string(),
            run: summary.run.clone(),
            q: summary.q,
            options: o.clone(),
            episodes: Kept {
                before: ds.info.total_episodes,
                after: written.total_episodes,
            },
            frames: Kept {
                before: ds.info.total_frames,
                after: frames_out,
            },
            removed,
        };
        write_json(&root.join(layout::CURATION), &summary)?;
        Ok(summary)
    })?;
    Ok(result)
}
