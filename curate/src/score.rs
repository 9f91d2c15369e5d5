//! Scores every frame of a dataset with a trained policy (DESIGN §7): `logp`, the q-weight
//! `ρ = exp((1−q)·logp)` and `weight = ρ / mean ρ`; flags the runs of frames whose recorded
//! action the policy finds surprising, and ranks and flags the episodes.
//!
//! Why the surprise `½·Σ((a − μ)/σ)²` and not a z-score of `logp` among the frames: under
//! q < 1 the policy fits the majority tightly, the median absolute deviation of `logp` is
//! about one nat, and a robust z-score called thousands of clean frames 100-585 SDs low (the
//! 2026-12-18 demo: 1 303 of 2 021 flags on clean frames). The surprise is measured against
//! the policy's own spread: for a policy that fits a frame it is Exp(1)-distributed (two
//! action dimensions), so `--flag-surprise 20` means odds of e⁻²⁰ per frame, whatever the
//! dataset's share of bad drives or the policy's σ.
//!
//! Why segments of a minimum length and a skipped start: a frame contradicts the other
//! demonstrations when the driver *keeps* doing what they would not (a zigzag, driving on at
//! the sign); a driver's timing alone (setting off from rest, where a still image does not
//! say when; the last metre of braking) surprises the policy for 1.5 s at most.

use std::ops::Range;
use std::path::Path;

use serde::{Deserialize, Serialize};

use qbc_schemas::curation::{EpisodeScore, SampleScore, Segment};
use qbc_schemas::{Dataset, Prediction, Progress};
use qbc_train::Run;

use crate::error::{Error, Result};

/// How frames, segments and episodes are flagged; every threshold is a CLI flag. (Options of
/// an older summary that are gone are ignored; missing ones take their defaults.)
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ScoreOptions {
    /// Tsallis q of ρ; `None` takes the run's q.
    pub q: Option<f64>,
    /// Frames per inference batch.
    pub batch_size: usize,
    /// A frame is surprising when its surprise `½·Σ((a − μ)/σ)²` exceeds this (nats).
    pub flag_surprise: f64,
    /// The first seconds of every episode are never flagged: the chair sets off from rest.
    pub skip_start_s: f64,
    /// Surprising frames with at most this many seconds of other frames between them join
    /// one segment.
    pub merge_gap_s: f64,
    /// Segments shorter than this many seconds are not flagged.
    pub min_segment_s: f64,
    /// Thumbnails of the worst moments in the report.
    pub thumbnails: usize,
}

impl ScoreOptions {
    /// Refuses thresholds that are negative or not finite, naming the flag.
    pub fn check(&self) -> Result<()> {
        for (flag, v) in [
            ("--flag-surprise", self.flag_surprise),
            ("--skip-start", self.skip_start_s),
            ("--merge-gap", self.merge_gap_s),
            ("--min-segment", self.min_segment_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::Options(format!(
                    "{flag} must be a finite number ≥ 0, not {v}"
                )));
            }
        }
        Ok(())
    }
}

impl Default for ScoreOptions {
    fn default() -> Self {
        ScoreOptions {
            q: None,
            batch_size: 256,
            flag_surprise: 20.0,
            skip_start_s: 1.0,
            merge_gap_s: 1.0,
            min_segment_s: 2.0,
            thumbnails: 8,
        }
    }
}

/// What the episodes are ranked and flagged by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RankedBy {
    /// The mean weight ρ / mean ρ: what q-BC gave the episode (q < 1).
    #[default]
    MeanWeight,
    /// The mean `logp`: at q = 1 every weight is exactly 1, so the log-likelihood ranks.
    MeanLogp,
}

impl RankedBy {
    /// The rule for q: weights where they differ, log-likelihood at q = 1.
    pub fn for_q(q: f64) -> RankedBy {
        if q < 1.0 {
            RankedBy::MeanWeight
        } else {
            RankedBy::MeanLogp
        }
    }

    /// The episode's value under this rule.
    pub fn of(self, e: &EpisodeScore) -> f64 {
        match self {
            RankedBy::MeanWeight => e.mean_weight as f64,
            RankedBy::MeanLogp => e.mean_logp as f64,
        }
    }

    /// In words, for the report and the console (`mean weight`, `mean logp`).
    pub fn words(self) -> &'static str {
        match self {
            RankedBy::MeanWeight => "mean weight",
            RankedBy::MeanLogp => "mean logp",
        }
    }
}

/// The numbers behind the flags, for the report and `--json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// The dataset folder.
    pub dataset: String,
    /// The run folder.
    pub run: String,
    /// The q of ρ.
    pub q: f64,
    /// Frames per second of the dataset.
    pub fps: u32,
    /// Frames scored.
    pub frames: usize,
    /// Episodes scored.
    pub episodes: usize,
    /// Mean `logp` over the dataset.
    pub mean_logp: f64,
    /// Mean ρ over the dataset (the weight's denominator).
    pub mean_rho: f64,
    /// Median `logp`.
    pub logp_median: f64,
    /// `1.4826 × MAD` of `logp`, the robust standard deviation.
    pub logp_scale: f64,
    /// Median surprise of the frames (ln 2 ≈ 0.69 for a policy that fits them all).
    #[serde(default)]
    pub surprise_median: f64,
    /// Frames above `flag_surprise` after every episode's start (`skip_start_s`), before
    /// segments are formed.
    #[serde(default)]
    pub surprising_frames: usize,
    /// What the episodes are ranked by.
    #[serde(default)]
    pub ranked_by: RankedBy,
    /// Frames in flagged segments.
    pub flagged_frames: usize,
    /// Flagged segments.
    pub segments: usize,
    /// Flagged episodes, worst first.
    pub flagged_episodes: Vec<i64>,
    /// Every episode, lowest `ranked_by` first.
    pub ranking: Vec<i64>,
    /// The options used.
    pub options: ScoreOptions,
    /// The flags against ground truth (`qbc score --truth`), over every episode.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth: Option<crate::truth::Agreement>,
}

/// Everything `qbc score` computes.
#[derive(Debug, Clone)]
pub struct Scores {
    /// Per frame, in dataset order.
    pub samples: Vec<SampleScore>,
    /// Flagged segments, in dataset order.
    pub segments: Vec<Segment>,
    /// Per episode, in episode order.
    pub episodes: Vec<EpisodeScore>,
    /// The statistics and thresholds.
    pub summary: Summary,
}

/// Median and robust scale (`1.4826 × MAD`, the standard deviation for normal data). When
/// more than half the values are equal the MAD is 0; the mean absolute deviation (× 1.2533)
/// takes its place, and 0 means every value is the same.
pub fn robust_location_scale(values: &[f64]) -> (f64, f64) {
    let median = |v: &mut Vec<f64>| -> f64 {
        if v.is_empty() {
            return 0.0;
        }
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            (v[n / 2 - 1] + v[n / 2]) / 2.0
        }
    };
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    let m = median(&mut v);
    let mut dev: Vec<f64> = v.iter().map(|x| (x - m).abs()).collect();
    let mad = median(&mut dev);
    let scale = if mad > 0.0 {
        1.4826 * mad
    } else {
        1.2533 * dev.iter().sum::<f64>() / dev.len().max(1) as f64
    };
    (m, scale)
}

/// The surprise `½·Σ((a − μ)/σ)²` of a prediction's recorded action: `−logp` less the
/// Gaussian's normalising terms `Σ ln σ + (d/2)·ln 2π`.
pub fn surprise(p: &Prediction) -> f64 {
    let log_std: f64 = p.log_std.iter().map(|&l| f64::from(l)).sum();
    let half_log_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln() * p.log_std.len() as f64;
    -f64::from(p.logp) - log_std - half_log_2pi
}

/// `(x − median) / scale`, 0 when the scale is 0.
fn z(x: f64, (median, scale): (f64, f64)) -> f64 {
    if scale > 0.0 {
        (x - median) / scale
    } else {
        0.0
    }
}

/// Runs of `low` frames merged across gaps of at most `gap` frames, kept when at least
/// `min_len` frames long.
pub fn merge_runs(low: &[bool], gap: usize, min_len: usize) -> Vec<Range<usize>> {
    let mut runs: Vec<Range<usize>> = Vec::new();
    for (i, _) in low.iter().enumerate().filter(|(_, l)| **l) {
        match runs.last_mut() {
            Some(r) if i - r.end <= gap => r.end = i + 1,
            _ => runs.push(i..i + 1),
        }
    }
    runs.retain(|r| r.len() >= min_len.max(1));
    runs
}

/// Scores `ds` with the policy of `run`; `progress` counts the frames scored.
pub fn score(ds: &Dataset, run: &Run, o: &ScoreOptions, progress: &dyn Progress) -> Result<Scores> {
    let q = o.q.unwrap_or(run.q());
    qbc_train::check_q(q).map_err(Error::Options)?;
    o.check()?;
    let predictions = qbc_train::predict(ds, run, o.batch_size, progress)?;
    Ok(score_predictions(ds, &run.dir, &predictions, q, o))
}

/// The statistics of [`score`] from the policy's predictions (in dataset order).
pub fn score_predictions(
    ds: &Dataset,
    run: &Path,
    predictions: &[Prediction],
    q: f64,
    o: &ScoreOptions,
) -> Scores {
    let logp: Vec<f64> = predictions.iter().map(|p| p.logp as f64).collect();
    let rho: Vec<f64> = logp.iter().map(|&l| qbc_train::rho_scalar(l, q)).collect();
    let n = predictions.len().max(1) as f64;
    let mean_rho = rho.iter().sum::<f64>() / n;
    let frame_stats = robust_location_scale(&logp);
    let surprise: Vec<f64> = predictions.iter().map(surprise).collect();
    let mut samples: Vec<SampleScore> = (predictions.iter().zip(&rho).zip(&surprise))
        .map(|((p, &r), &surprise)| SampleScore {
            episode_index: p.episode_index,
            frame_index: p.frame_index,
            index: p.index,
            log_time_ns: p.log_time_ns,
            logp: p.logp,
            rho: r as f32,
            weight: if mean_rho > 0.0 {
                (r / mean_rho) as f32
            } else {
                1.0
            },
            surprise: surprise as f32,
            flagged: false,
        })
        .collect();

    let source_file = |e: i64| {
        ds.sources
            .get(e as usize)
            .map(|s| s.file.clone())
            .unwrap_or_default()
    };
    let mut segments = Vec::new();
    let mut episodes = Vec::new();
    let frames_of = |seconds: f64| (seconds * f64::from(ds.info.fps.max(1))).round() as usize;
    let surprising = |s: &SampleScore| s.surprise as f64 > o.flag_surprise;
    let (skip, gap, min_len) = (
        frames_of(o.skip_start_s),
        frames_of(o.merge_gap_s),
        frames_of(o.min_segment_s),
    );
    let (mut start, mut surprising_frames) = (0, 0);
    for e in &ds.episodes {
        let len = e.length as usize;
        let Some(frames) = samples.get_mut(start..(start + len).min(predictions.len())) else {
            break;
        };
        start += len;
        let low: Vec<bool> = (frames.iter().enumerate())
            .map(|(i, s)| i >= skip && surprising(s))
            .collect();
        surprising_frames += low.iter().filter(|l| **l).count();
        let runs = merge_runs(&low, gap, min_len);
        for r in &runs {
            let part = &mut frames[r.clone()];
            part.iter_mut().for_each(|s| s.flagged = true);
            let mean = |f: fn(&SampleScore) -> f32| {
                part.iter().map(|s| f(s) as f64).sum::<f64>() / part.len() as f64
            };
            segments.push(Segment {
                segment_index: segments.len() as i64,
                episode_index: e.episode_index as i64,
                start_frame: r.start as i64,
                end_frame: r.end as i64,
                start_log_time_ns: part[0].log_time_ns,
                end_log_time_ns: part[part.len() - 1].log_time_ns,
                mean_logp: mean(|s| s.logp) as f32,
                min_logp: part.iter().map(|s| s.logp).fold(f32::INFINITY, f32::min),
                mean_weight: mean(|s| s.weight) as f32,
                mean_surprise: mean(|s| s.surprise) as f32,
                source_file: source_file(e.episode_index as i64),
            });
        }
        let k = frames.len().max(1) as f64;
        let mean = |f: fn(&SampleScore) -> f32| frames.iter().map(|s| f(s) as f64).sum::<f64>() / k;
        let flagged = frames.iter().filter(|s| s.flagged).count();
        episodes.push(EpisodeScore {
            episode_index: e.episode_index as i64,
            source_file: source_file(e.episode_index as i64),
            start_log_time_ns: frames.first().map_or(0, |s| s.log_time_ns),
            end_log_time_ns: frames.last().map_or(0, |s| s.log_time_ns),
            dataset_from_index: e.dataset_from_index as i64,
            dataset_to_index: e.dataset_to_index as i64,
            frames: frames.len() as i64,
            mean_logp: mean(|s| s.logp) as f32,
            mean_rho: mean(|s| s.rho) as f32,
            mean_weight: mean(|s| s.weight) as f32,
            flagged_fraction: (flagged as f64 / k) as f32,
            segments: runs.len() as i64,
            rank: 0,
            robust_z: 0.0,
            flagged: false,
            reason: String::new(),
        });
    }

    // Rank by mean weight; at q = 1 every weight is 1 and the mean logp ranks instead.
    let by = RankedBy::for_q(q);
    let mut order: Vec<usize> = (0..episodes.len()).collect();
    order.sort_by(|&a, &b| {
        let (a, b) = (&episodes[a], &episodes[b]);
        by.of(a)
            .total_cmp(&by.of(b))
            .then(a.mean_logp.total_cmp(&b.mean_logp))
    });
    let values: Vec<f64> = episodes.iter().map(|e| by.of(e)).collect();
    let episode_stats = robust_location_scale(&values);
    for (rank, &i) in order.iter().enumerate() {
        let e = &mut episodes[i];
        e.rank = rank as i64 + 1;
        e.robust_z = z(by.of(e), episode_stats) as f32;
        // An episode is flagged by its segments alone: a low mean weight without one is an
        // unfamiliar drive (a held-out one, a rare start), not a contradiction. (A robust
        // z-score of the mean weight below −3.5 also flagged a clean drive in two of three
        // demo runs, BENCHMARKS.)
        e.flagged = e.segments > 0;
        e.reason = if e.flagged {
            format!(
                "{} flagged segment{} ({:.0} % of its frames); {} {:.3}, robust z-score {:.1} \
                 among the episodes",
                e.segments,
                if e.segments == 1 { "" } else { "s" },
                100.0 * e.flagged_fraction,
                by.words(),
                by.of(e),
                e.robust_z,
            )
        } else {
            String::new()
        };
    }
    let ranking: Vec<i64> = order.iter().map(|&i| episodes[i].episode_index).collect();
    let summary = Summary {
        dataset: ds.root.display().to_string(),
        run: run.display().to_string(),
        q,
        fps: ds.info.fps,
        frames: samples.len(),
        episodes: episodes.len(),
        mean_logp: logp.iter().sum::<f64>() / n,
        mean_rho,
        logp_median: frame_stats.0,
        logp_scale: frame_stats.1,
        surprise_median: robust_location_scale(&surprise).0,
        surprising_frames,
        ranked_by: by,
        flagged_frames: samples.iter().filter(|s| s.flagged).count(),
        segments: segments.len(),
        flagged_episodes: ranking
            .iter()
            .copied()
            .filter(|&i| episodes.iter().any(|e| e.episode_index == i && e.flagged))
            .collect(),
        ranking,
        options: o.clone(),
        truth: None,
    };
    Scores {
        samples,
        segments,
        episodes,
        summary,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robust_scale_ignores_the_outliers_it_should_find() {
        let mut v: Vec<f64> = (0..100).map(|i| (i % 10) as f64 * 0.1).collect();
        let clean = robust_location_scale(&v);
        v.extend([-1000.0; 10]);
        let dirty = robust_location_scale(&v);
        assert!((clean.0 - dirty.0).abs() < 0.11 && dirty.1 < 2.0 * clean.1);
        assert!(z(-1000.0, dirty) < -100.0);
        // More than half equal: the MAD is 0 and the mean absolute deviation stands in.
        let (m, s) = robust_location_scale(&[1.0, 1.0, 1.0, 5.0]);
        assert_eq!(m, 1.0);
        assert!(s > 0.0);
        assert_eq!(robust_location_scale(&[2.0, 2.0]), (2.0, 0.0));
        assert_eq!(z(5.0, (2.0, 0.0)), 0.0);
    }

    #[test]
    fn surprise_is_half_the_squared_distance_in_sigmas() {
        // a = (1, −2) under μ = 0, σ = (1, 2): z = (1, −1), so ½·Σz² = 1; logp adds
        // −Σ ln σ − ln 2π.
        let logp = -1.0 - 2f64.ln() - (2.0 * std::f64::consts::PI).ln();
        let p = Prediction {
            log_std: [0.0, 2f32.ln()],
            logp: logp as f32,
            ..predicted(0, 0, 0, 0.0)
        };
        assert!((surprise(&p) - 1.0).abs() < 1e-6, "{}", surprise(&p));
    }

    /// A prediction of `surprise` nats at σ = 1 (so `logp = −surprise − ln 2π`).
    fn predicted(episode: i64, frame: i64, index: i64, surprise: f64) -> Prediction {
        Prediction {
            episode_index: episode,
            frame_index: frame,
            index,
            log_time_ns: index * 100_000_000,
            mean: [0.0, 0.0],
            log_std: [0.0, 0.0],
            logp: (-surprise - (2.0 * std::f64::consts::PI).ln()) as f32,
        }
    }

    /// Two episodes of 40 frames at 10 fps: the first surprising at its start (frames 0-9,
    /// the skipped second) and over frames 15-37 at 30 nats, the second over frames 10-34 at
    /// 50 nats.
    #[test]
    fn segments_carry_their_surprise_and_the_skipped_start_is_not_counted() {
        let meta = |e: u64| qbc_schemas::EpisodeMeta {
            episode_index: e,
            tasks: vec!["drive".into()],
            length: 40,
            dataset_from_index: 40 * e,
            dataset_to_index: 40 * e + 40,
            data_chunk_index: 0,
            data_file_index: 0,
            stats: Default::default(),
        };
        let ds = Dataset {
            root: "ds".into(),
            info: qbc_schemas::Info::new(10, (96, 96), false, 100, 2, 80, 1),
            episodes: vec![meta(0), meta(1)],
            sources: Vec::new(),
            tasks: vec!["drive".into()],
        };
        let predictions: Vec<Prediction> = (0..80)
            .map(|i| {
                let (e, f) = (i / 40, i % 40);
                let nats = match (e, f) {
                    (0, 0..10) => 100.0,
                    (0, 15..38) => 30.0,
                    (1, 10..35) => 50.0,
                    _ => 0.5,
                };
                predicted(e, f, i, nats)
            })
            .collect();
        let scores = score_predictions(
            &ds,
            "run".as_ref(),
            &predictions,
            0.8,
            &ScoreOptions::default(),
        );
        let found: Vec<(i64, i64, i64, f32)> = (scores.segments.iter())
            .map(|g| (g.episode_index, g.start_frame, g.end_frame, g.mean_surprise))
            .collect();
        assert_eq!(found.len(), 2, "{found:?}");
        for ((e, start, end, mean), want) in
            found.iter().zip([(0, 15, 38, 30.0), (1, 10, 35, 50.0)])
        {
            assert_eq!((*e, *start, *end), (want.0, want.1, want.2));
            assert!((*mean - want.3).abs() < 1e-3, "{mean} vs {}", want.3);
        }
        // The 10 frames of the first second are surprising but neither flagged nor counted.
        assert_eq!(scores.summary.surprising_frames, 23 + 25);
        assert_eq!(scores.summary.flagged_frames, 23 + 25);
        assert_eq!(
            scores.summary.flagged_episodes,
            vec![0, 1],
            "worst (lowest mean weight) first"
        );
    }

    #[test]
    fn runs_merge_across_small_gaps_and_short_ones_drop() {
        let low: Vec<bool> = "..xx.x..........xxxxx...x."
            .chars()
            .map(|c| c == 'x')
            .collect();
        assert_eq!(merge_runs(&low, 1, 3), vec![2..6, 16..21]);
        assert_eq!(merge_runs(&low, 3, 3), vec![2..6, 16..25]);
        assert_eq!(merge_runs(&low, 0, 2), vec![2..4, 16..21]);
        assert!(merge_runs(&[false; 4], 2, 1).is_empty());
    }
}
