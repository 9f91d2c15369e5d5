//! The tables of a curation (`qbc score`, DESIGN §7): per-frame weights, flagged segments and
//! per-episode scores, each keyed so that a user can find the seconds in the original log.

use std::path::Path;

use crate::columns::{BatchBuilder, Columns};
use crate::error::Result;
use crate::io;

/// File names inside a scores folder.
pub mod files {
    /// Per-frame scores.
    pub const SAMPLES: &str = "samples.parquet";
    /// Flagged segments.
    pub const SEGMENTS: &str = "segments.parquet";
    /// Per-episode scores.
    pub const EPISODES: &str = "episodes.parquet";
    /// The scoring options and summary, for `qbc export`'s provenance.
    pub const SUMMARY: &str = "summary.json";
}

/// One frame's score.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleScore {
    /// The episode.
    pub episode_index: i64,
    /// Position in the episode.
    pub frame_index: i64,
    /// Global row of the dataset.
    pub index: i64,
    /// Log time of the image in its source log.
    pub log_time_ns: i64,
    /// `log π(a|s)` of the recorded action.
    pub logp: f32,
    /// `ρ = exp((1 − q)·logp)`.
    pub rho: f32,
    /// `ρ / mean(ρ)` over the dataset.
    pub weight: f32,
    /// The surprise of the recorded action, `½·Σ((a − μ)/σ)²` (nats): the policy's `−logp`
    /// without its `σ` terms. A policy that fits the frame puts probability `exp(−surprise)`
    /// on actions at least this far out (two action dimensions).
    pub surprise: f32,
    /// How far the recorded action lies from the actions of the nearest images of other
    /// episodes, `½·Σ((a − m)/s)²` (nats; 0 when not compared).
    pub contradiction: f32,
    /// Part of a flagged segment.
    pub flagged: bool,
}

/// A run of flagged frames within one episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// Running number over the dataset.
    pub segment_index: i64,
    /// The episode.
    pub episode_index: i64,
    /// First frame (position in the episode).
    pub start_frame: i64,
    /// One past the last frame.
    pub end_frame: i64,
    /// Log time of the first frame in the source log.
    pub start_log_time_ns: i64,
    /// Log time of the last frame.
    pub end_log_time_ns: i64,
    /// Mean `logp` over the segment.
    pub mean_logp: f32,
    /// Lowest `logp` in the segment.
    pub min_logp: f32,
    /// Mean weight over the segment.
    pub mean_weight: f32,
    /// Mean surprise `½·Σ((a − μ)/σ)²` over the segment: what flagged it.
    pub mean_surprise: f32,
    /// Mean contradiction of the other episodes' nearest images over the segment.
    pub mean_contradiction: f32,
    /// The source log.
    pub source_file: String,
}

/// One episode's score.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeScore {
    /// The episode.
    pub episode_index: i64,
    /// The source log.
    pub source_file: String,
    /// Log time of its first frame.
    pub start_log_time_ns: i64,
    /// Log time of its last frame.
    pub end_log_time_ns: i64,
    /// First global row.
    pub dataset_from_index: i64,
    /// One past the last global row.
    pub dataset_to_index: i64,
    /// Frames.
    pub frames: i64,
    /// Mean `logp`.
    pub mean_logp: f32,
    /// Mean `ρ`.
    pub mean_rho: f32,
    /// Mean weight (1 is the dataset's average frame).
    pub mean_weight: f32,
    /// Fraction of its frames in flagged segments.
    pub flagged_fraction: f32,
    /// Flagged segments in it.
    pub segments: i64,
    /// 1 = the lowest mean `logp` of the dataset.
    pub rank: i64,
    /// Robust z-score of its mean `logp` among the episodes the policy trained on.
    pub robust_z: f32,
    /// It holds a flagged segment, or it was trained on and its `robust_z` is below
    /// `−flag_episode_z`.
    pub flagged: bool,
    /// Why it was flagged (empty when not).
    pub reason: String,
}

/// Column names; the same as the struct fields.
mod col {
    pub const EPISODE_INDEX: &str = "episode_index";
    pub const FRAME_INDEX: &str = "frame_index";
    pub const INDEX: &str = "index";
    pub const LOG_TIME_NS: &str = "log_time_ns";
    pub const LOGP: &str = "logp";
    pub const RHO: &str = "rho";
    pub const WEIGHT: &str = "weight";
    pub const ROBUST_Z: &str = "robust_z";
    pub const SURPRISE: &str = "surprise";
    pub const CONTRADICTION: &str = "contradiction";
    pub const FLAGGED: &str = "flagged";
    pub const SEGMENT_INDEX: &str = "segment_index";
    pub const START_FRAME: &str = "start_frame";
    pub const END_FRAME: &str = "end_frame";
    pub const START_LOG_TIME_NS: &str = "start_log_time_ns";
    pub const END_LOG_TIME_NS: &str = "end_log_time_ns";
    pub const MEAN_LOGP: &str = "mean_logp";
    pub const MIN_LOGP: &str = "min_logp";
    pub const MEAN_RHO: &str = "mean_rho";
    pub const MEAN_WEIGHT: &str = "mean_weight";
    pub const MEAN_SURPRISE: &str = "mean_surprise";
    pub const MEAN_CONTRADICTION: &str = "mean_contradiction";
    pub const SOURCE_FILE: &str = "source_file";
    pub const FROM_INDEX: &str = "dataset_from_index";
    pub const TO_INDEX: &str = "dataset_to_index";
    pub const FRAMES: &str = "frames";
    pub const FLAGGED_FRACTION: &str = "flagged_fraction";
    pub const SEGMENTS: &str = "segments";
    pub const RANK: &str = "rank";
    pub const REASON: &str = "reason";
}

/// Said of a scores table that lacks a column: columns were added since (`surprise`,
/// `contradiction`, …), so it most likely comes from an older qbc.
const OLDER_SCORES: &str = "scores of an older qbc? run `qbc score` again";

/// Writes `samples.parquet` atomically.
pub fn write_samples(path: &Path, rows: &[SampleScore]) -> Result<()> {
    let batch = BatchBuilder::new(rows)
        .i64(col::EPISODE_INDEX, |r| r.episode_index)
        .i64(col::FRAME_INDEX, |r| r.frame_index)
        .i64(col::INDEX, |r| r.index)
        .i64(col::LOG_TIME_NS, |r| r.log_time_ns)
        .f32(col::LOGP, |r| r.logp)
        .f32(col::RHO, |r| r.rho)
        .f32(col::WEIGHT, |r| r.weight)
        .f32(col::SURPRISE, |r| r.surprise)
        .f32(col::CONTRADICTION, |r| r.contradiction)
        .bool(col::FLAGGED, |r| r.flagged)
        .finish()?;
    io::write_parquet(path, &[batch])
}

/// Reads `samples.parquet`.
pub fn read_samples(path: &Path) -> Result<Vec<SampleScore>> {
    let mut out = Vec::new();
    for b in io::read_parquet(path, None)? {
        let c = Columns::new(&b, path).with_hint(OLDER_SCORES);
        let (e, f, i, t) = (
            c.i64(col::EPISODE_INDEX)?,
            c.i64(col::FRAME_INDEX)?,
            c.i64(col::INDEX)?,
            c.i64(col::LOG_TIME_NS)?,
        );
        let (lp, rho, w, z) = (
            c.f32(col::LOGP)?,
            c.f32(col::RHO)?,
            c.f32(col::WEIGHT)?,
            c.f32(col::SURPRISE)?,
        );
        let contradiction = c.f32(col::CONTRADICTION)?;
        let flagged = c.bool(col::FLAGGED)?;
        out.extend((0..b.num_rows()).map(|r| SampleScore {
            episode_index: e.value(r),
            frame_index: f.value(r),
            index: i.value(r),
            log_time_ns: t.value(r),
            logp: lp.value(r),
            rho: rho.value(r),
            weight: w.value(r),
            surprise: z.value(r),
            contradiction: contradiction.value(r),
            flagged: flagged.value(r),
        }));
    }
    Ok(out)
}

/// Writes `segments.parquet` atomically.
pub fn write_segments(path: &Path, rows: &[Segment]) -> Result<()> {
    let batch = BatchBuilder::new(rows)
        .i64(col::SEGMENT_INDEX, |r| r.segment_index)
        .i64(col::EPISODE_INDEX, |r| r.episode_index)
        .i64(col::START_FRAME, |r| r.start_frame)
        .i64(col::END_FRAME, |r| r.end_frame)
        .i64(col::START_LOG_TIME_NS, |r| r.start_log_time_ns)
        .i64(col::END_LOG_TIME_NS, |r| r.end_log_time_ns)
        .f32(col::MEAN_LOGP, |r| r.mean_logp)
        .f32(col::MIN_LOGP, |r| r.min_logp)
        .f32(col::MEAN_WEIGHT, |r| r.mean_weight)
        .f32(col::MEAN_SURPRISE, |r| r.mean_surprise)
        .f32(col::MEAN_CONTRADICTION, |r| r.mean_contradiction)
        .utf8(col::SOURCE_FILE, |r| &r.source_file)
        .finish()?;
    io::write_parquet(path, &[batch])
}

/// Reads `segments.parquet`.
pub fn read_segments(path: &Path) -> Result<Vec<Segment>> {
    let mut out = Vec::new();
    for b in io::read_parquet(path, None)? {
        let c = Columns::new(&b, path).with_hint(OLDER_SCORES);
        let (s, e, f0, f1, t0, t1) = (
            c.i64(col::SEGMENT_INDEX)?,
            c.i64(col::EPISODE_INDEX)?,
            c.i64(col::START_FRAME)?,
            c.i64(col::END_FRAME)?,
            c.i64(col::START_LOG_TIME_NS)?,
            c.i64(col::END_LOG_TIME_NS)?,
        );
        let (m, lo, w, sur) = (
            c.f32(col::MEAN_LOGP)?,
            c.f32(col::MIN_LOGP)?,
            c.f32(col::MEAN_WEIGHT)?,
            c.f32(col::MEAN_SURPRISE)?,
        );
        let contradiction = c.f32(col::MEAN_CONTRADICTION)?;
        let file = c.utf8(col::SOURCE_FILE)?;
        out.extend((0..b.num_rows()).map(|r| Segment {
            segment_index: s.value(r),
            episode_index: e.value(r),
            start_frame: f0.value(r),
            end_frame: f1.value(r),
            start_log_time_ns: t0.value(r),
            end_log_time_ns: t1.value(r),
            mean_logp: m.value(r),
            min_logp: lo.value(r),
            mean_weight: w.value(r),
            mean_surprise: sur.value(r),
            mean_contradiction: contradiction.value(r),
            source_file: file.value(r).to_string(),
        }));
    }
    Ok(out)
}

/// Writes `episodes.parquet` atomically.
pub fn write_episode_scores(path: &Path, rows: &[EpisodeScore]) -> Result<()> {
    let batch = BatchBuilder::new(rows)
        .i64(col::EPISODE_INDEX, |r| r.episode_index)
        .utf8(col::SOURCE_FILE, |r| &r.source_file)
        .i64(col::START_LOG_TIME_NS, |r| r.start_log_time_ns)
        .i64(col::END_LOG_TIME_NS, |r| r.end_log_time_ns)
        .i64(col::FROM_INDEX, |r| r.dataset_from_index)
        .i64(col::TO_INDEX, |r| r.dataset_to_index)
        .i64(col::FRAMES, |r| r.frames)
        .f32(col::MEAN_LOGP, |r| r.mean_logp)
        .f32(col::MEAN_RHO, |r| r.mean_rho)
        .f32(col::MEAN_WEIGHT, |r| r.mean_weight)
        .f32(col::FLAGGED_FRACTION, |r| r.flagged_fraction)
        .i64(col::SEGMENTS, |r| r.segments)
        .i64(col::RANK, |r| r.rank)
        .f32(col::ROBUST_Z, |r| r.robust_z)
        .bool(col::FLAGGED, |r| r.flagged)
        .utf8(col::REASON, |r| &r.reason)
        .finish()?;
    io::write_parquet(path, &[batch])
}

/// Reads `episodes.parquet`.
pub fn read_episode_scores(path: &Path) -> Result<Vec<EpisodeScore>> {
    let mut out = Vec::new();
    for b in io::read_parquet(path, None)? {
        let c = Columns::new(&b, path).with_hint(OLDER_SCORES);
        let (e, t0, t1, from, to, n) = (
            c.i64(col::EPISODE_INDEX)?,
            c.i64(col::START_LOG_TIME_NS)?,
            c.i64(col::END_LOG_TIME_NS)?,
            c.i64(col::FROM_INDEX)?,
            c.i64(col::TO_INDEX)?,
            c.i64(col::FRAMES)?,
        );
        let (logp, rho, w, part, z) = (
            c.f32(col::MEAN_LOGP)?,
            c.f32(col::MEAN_RHO)?,
            c.f32(col::MEAN_WEIGHT)?,
            c.f32(col::FLAGGED_FRACTION)?,
            c.f32(col::ROBUST_Z)?,
        );
        let (segments, rank, flagged) = (
            c.i64(col::SEGMENTS)?,
            c.i64(col::RANK)?,
            c.bool(col::FLAGGED)?,
        );
        let (file, reason) = (c.utf8(col::SOURCE_FILE)?, c.utf8(col::REASON)?);
        out.extend((0..b.num_rows()).map(|r| EpisodeScore {
            episode_index: e.value(r),
            source_file: file.value(r).to_string(),
            start_log_time_ns: t0.value(r),
            end_log_time_ns: t1.value(r),
            dataset_from_index: from.value(r),
            dataset_to_index: to.value(r),
            frames: n.value(r),
            mean_logp: logp.value(r),
            mean_rho: rho.value(r),
            mean_weight: w.value(r),
            flagged_fraction: part.value(r),
            segments: segments.value(r),
            rank: rank.value(r),
            robust_z: z.value(r),
            flagged: flagged.value(r),
            reason: reason.value(r).to_string(),
        }));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_segments_and_episodes_round_trip() -> Result<()> {
        let dir = tempfile::tempdir().map_err(crate::Error::io("tmp"))?;
        let samples = vec![SampleScore {
            episode_index: 1,
            frame_index: 2,
            index: 30,
            log_time_ns: 4,
            logp: -5.5,
            rho: 0.33,
            weight: 0.5,
            surprise: 12.5,
            contradiction: 7.25,
            flagged: true,
        }];
        let path = dir.path().join(files::SAMPLES);
        write_samples(&path, &samples)?;
        assert_eq!(read_samples(&path)?, samples);
        let segments = vec![Segment {
            segment_index: 0,
            episode_index: 1,
            start_frame: 2,
            end_frame: 9,
            start_log_time_ns: 4,
            end_log_time_ns: 90,
            mean_logp: -6.0,
            min_logp: -9.0,
            mean_weight: 0.4,
            mean_surprise: 31.5,
            mean_contradiction: 8.5,
            source_file: "ride.mcap".into(),
        }];
        let path = dir.path().join(files::SEGMENTS);
        write_segments(&path, &segments)?;
        assert_eq!(read_segments(&path)?, segments);
        // A table without a column is most likely an older qbc's: the error says what to do.
        let older = read_samples(&path)
            .map(|_| ())
            .expect_err("a segments table read as samples")
            .to_string();
        assert!(older.contains("run `qbc score` again"), "{older}");
        let episodes = vec![EpisodeScore {
            episode_index: 1,
            source_file: "ride.mcap".into(),
            start_log_time_ns: 4,
            end_log_time_ns: 900,
            dataset_from_index: 10,
            dataset_to_index: 20,
            frames: 10,
            mean_logp: -7.5,
            mean_rho: 0.3,
            mean_weight: 0.6,
            flagged_fraction: 0.7,
            segments: 1,
            rank: 1,
            robust_z: -12.5,
            flagged: true,
            reason: "1 flagged segment".into(),
        }];
        let path = dir.path().join(files::EPISODES);
        write_episode_scores(&path, &episodes)?;
        assert_eq!(read_episode_scores(&path)?, episodes);
        Ok(())
    }
}
