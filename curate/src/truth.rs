//! Curation checked against ground truth ([`qbc_schemas::truth`]): of what was flagged, how
//! much was really wrong (precision), and of what was wrong, how much was flagged (recall), for
//! episodes, frames and segments.

use std::collections::HashMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use qbc_schemas::Dataset;
use qbc_schemas::truth::{DriveKind, LogTruth, truth_path};

use crate::error::{Error, Result};
use crate::score::Scores;

/// The truth of a dataset: per episode its drive's kind, per source frame whether it departs.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetTruth {
    /// Per episode: the kind of its drive.
    pub episodes: Vec<DriveKind>,
    /// Per (source file, image log time): the recorded action departs from the clean driver's.
    departs: HashMap<(String, i64), bool>,
}

impl DatasetTruth {
    /// The truth of `ds` from the truth files beside its source logs (`ride.mcap` →
    /// `ride.truth.json`).
    pub fn beside_sources(ds: &Dataset) -> Result<DatasetTruth> {
        let mut logs: HashMap<String, LogTruth> = HashMap::new();
        for s in &ds.sources {
            if !logs.contains_key(&s.file) {
                let truth = LogTruth::read(&truth_path(Path::new(&s.file)))?;
                logs.insert(s.file.clone(), truth);
            }
        }
        Self::of_sources(ds, &logs)
    }

    /// The truth of `ds` from truth files or folders of them (`*.truth.json`), each matched to
    /// the source log of the same file name as its `log`.
    pub fn from_files(ds: &Dataset, paths: &[std::path::PathBuf]) -> Result<DatasetTruth> {
        let mut by_name: HashMap<String, (std::path::PathBuf, LogTruth)> = HashMap::new();
        let mut seen = std::collections::HashSet::new();
        for path in paths {
            let files: Vec<std::path::PathBuf> = if path.is_dir() {
                let entries = std::fs::read_dir(path)
                    .map_err(qbc_schemas::Error::io(path))?
                    .collect::<std::io::Result<Vec<_>>>()
                    .map_err(qbc_schemas::Error::io(path))?;
                let mut files: Vec<_> = (entries.into_iter().map(|e| e.path()))
                    .filter(|p| p.to_string_lossy().ends_with(".truth.json"))
                    .collect();
                files.sort();
                files
            } else {
                vec![path.clone()]
            };
            for file in files {
                // A folder and a file inside it, or a folder given twice: read once.
                if !seen.insert(std::fs::canonicalize(&file).unwrap_or_else(|_| file.clone())) {
                    continue;
                }
                let truth = LogTruth::read(&file)?;
                // Two simulations name their logs alike (drive-000.mcap, from the same start
                // time): which truth is whose cannot be told.
                if let Some((other, _)) = by_name.get(&truth.log) {
                    return Err(Error::Options(format!(
                        "{} and {} both give the truth of a log named {}: pass one folder of \
                         truth files per dataset",
                        other.display(),
                        file.display(),
                        truth.log
                    )));
                }
                by_name.insert(truth.log.clone(), (file, truth));
            }
        }
        let mut logs = HashMap::new();
        for s in &ds.sources {
            let name = Path::new(&s.file)
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            let (_, truth) = by_name.get(&name).ok_or_else(|| {
                Error::Options(format!("no truth file names the log {name} ({})", s.file))
            })?;
            logs.insert(s.file.clone(), truth.clone());
        }
        Self::of_sources(ds, &logs)
    }

    /// The truth of `ds` from one truth per source file; an episode's drive is the one whose
    /// time span overlaps its own.
    fn of_sources(ds: &Dataset, logs: &HashMap<String, LogTruth>) -> Result<DatasetTruth> {
        if ds.sources.len() != ds.episodes.len() {
            return Err(Error::Options(format!(
                "{} has no source per episode: its truth cannot be matched",
                ds.root.display()
            )));
        }
        let mut episodes = Vec::new();
        for s in &ds.sources {
            let drive = logs[&s.file]
                .drives
                .iter()
                .find(|d| d.start_ns <= s.end_log_time_ns && s.start_log_time_ns <= d.end_ns)
                .ok_or_else(|| {
                    Error::Options(format!(
                        "{}: no drive of its truth covers episode {}",
                        s.file, s.key
                    ))
                })?;
            episodes.push(drive.kind);
        }
        let departs = logs
            .iter()
            .flat_map(|(file, log)| {
                log.frames
                    .iter()
                    .map(|f| ((file.clone(), f.log_time_ns), f.departs))
            })
            .collect();
        Ok(DatasetTruth { episodes, departs })
    }

    /// Per scored frame (in `scores` order): whether its action departs.
    fn frames(&self, ds: &Dataset, scores: &Scores) -> Result<Vec<bool>> {
        let at = scores
            .samples
            .iter()
            .map(|x| (x.episode_index, x.log_time_ns));
        self.departs_at(ds, at)
    }

    /// Per dataset row, in order: whether its recorded action departs from the clean driver's
    /// (reads every episode's frames for their log times).
    pub fn departing_rows(&self, ds: &Dataset) -> Result<Vec<bool>> {
        let mut at = Vec::new();
        for e in &ds.episodes {
            at.extend(
                ds.frames(e.episode_index)?
                    .iter()
                    .map(|r| (r.episode_index, r.log_time_ns)),
            );
        }
        self.departs_at(ds, at.into_iter())
    }

    /// Whether the frame of each `(episode, image log time)` departs.
    fn departs_at(&self, ds: &Dataset, at: impl Iterator<Item = (i64, i64)>) -> Result<Vec<bool>> {
        at.map(|(episode, log_time_ns)| {
            let file = &(ds.sources.get(episode as usize))
                .ok_or_else(|| Error::Options(format!("no source for episode {episode}")))?
                .file;
            self.departs
                .get(&(file.clone(), log_time_ns))
                .copied()
                .ok_or_else(|| {
                    Error::Options(format!(
                        "{file}: no truth for the frame at log time {log_time_ns}"
                    ))
                })
        })
        .collect()
    }
}

/// Flagged against truly wrong, for one kind of item.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counts {
    /// Items flagged.
    pub flagged: usize,
    /// Items truly wrong.
    pub wrong: usize,
    /// Items both.
    pub both: usize,
}

impl Counts {
    /// `both / flagged`; `None` when nothing was flagged.
    pub fn precision(&self) -> Option<f64> {
        (self.flagged > 0).then(|| self.both as f64 / self.flagged as f64)
    }

    /// `both / wrong`; `None` when nothing was wrong.
    pub fn recall(&self) -> Option<f64> {
        (self.wrong > 0).then(|| self.both as f64 / self.wrong as f64)
    }
}

/// How the flags of a curation agree with the truth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Agreement {
    /// Flagged episodes against bad drives.
    pub episodes: Counts,
    /// Frames in flagged segments against frames whose action departs.
    pub frames: Counts,
    /// Flagged segments holding a departing frame (`wrong`: runs of departing frames).
    pub segments: Counts,
    /// Episodes judged (of the dataset's; `qbc score` judges every one, the demo only the
    /// trained ones). Absent from summaries written before it: 0.
    #[serde(default)]
    pub judged_episodes: usize,
}

/// Compares the flags of `scores` (of `ds`) with `truth`, over the episodes `judged` (e.g. the
/// ones a policy was trained on: a held-out drive is unfamiliar, not wrong).
pub fn agreement(
    scores: &Scores,
    ds: &Dataset,
    truth: &DatasetTruth,
    judged: &[u64],
) -> Result<Agreement> {
    let judged = |e: i64| judged.contains(&(e as u64));
    let mut departs = truth.frames(ds, scores)?;
    for (d, s) in departs.iter_mut().zip(&scores.samples) {
        *d &= judged(s.episode_index);
    }
    let bad = |e: i64| {
        judged(e)
            && truth
                .episodes
                .get(e as usize)
                .is_some_and(|k| *k != DriveKind::Clean)
    };
    let flagged: Vec<i64> = (scores.summary.flagged_episodes.iter().copied())
        .filter(|e| judged(*e))
        .collect();
    let episodes = Counts {
        flagged: flagged.len(),
        wrong: (0..truth.episodes.len() as i64).filter(|e| bad(*e)).count(),
        both: flagged.iter().filter(|e| bad(**e)).count(),
    };
    // Global row of each episode's first frame, to place segments.
    let mut first = HashMap::new();
    for (row, s) in scores.samples.iter().enumerate() {
        first.entry(s.episode_index).or_insert(row);
    }
    let in_segment: Vec<bool> = (scores.samples.iter())
        .map(|s| s.flagged && judged(s.episode_index))
        .collect();
    let mut segments = Counts {
        flagged: 0,
        wrong: 0,
        both: 0,
    };
    for seg in scores.segments.iter().filter(|s| judged(s.episode_index)) {
        let base = first.get(&seg.episode_index).copied().ok_or_else(|| {
            Error::Options(format!(
                "segment {} names episode {}, which has no frame",
                seg.segment_index, seg.episode_index
            ))
        })?;
        // `end_frame` is one past the segment's last frame.
        let rows = (base + seg.start_frame as usize).min(departs.len())
            ..(base + seg.end_frame as usize).min(departs.len());
        segments.flagged += 1;
        segments.both += usize::from(departs[rows].iter().any(|d| *d));
    }
    // Runs of departing frames within an episode.
    segments.wrong = (0..departs.len())
        .filter(|&i| {
            departs[i]
                && (i == 0
                    || !departs[i - 1]
                    || scores.samples[i - 1].episode_index != scores.samples[i].episode_index)
        })
        .count();
    let frames = Counts {
        flagged: in_segment.iter().filter(|f| **f).count(),
        wrong: departs.iter().filter(|f| **f).count(),
        both: (in_segment.iter().zip(&departs))
            .filter(|(a, b)| **a && **b)
            .count(),
    };
    Ok(Agreement {
        episodes,
        frames,
        segments,
        judged_episodes: (0..ds.episodes.len() as i64).filter(|e| judged(*e)).count(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn precision_and_recall_by_hand() {
        let c = Counts {
            flagged: 4,
            wrong: 5,
            both: 3,
        };
        assert_eq!(c.precision(), Some(0.75));
        assert_eq!(c.recall(), Some(0.6));
        let none = Counts {
            flagged: 0,
            wrong: 0,
            both: 0,
        };
        assert_eq!((none.precision(), none.recall()), (None, None));
    }
}
