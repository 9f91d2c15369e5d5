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
//!
//! Why episodes by mean `logp` and not by mean weight: a drive can contradict the others all
//! along without a run long or surprising enough for a segment (a no-stop drive half learned),
//! and its mean `logp` says so; the mean of ρ = π^(1−q) is lifted by the few frames a policy
//! fits sharply. Over 18 simulated runs no clean trained drive came below −2.7 robust SDs
//! (BENCHMARKS, "Episodes by mean logp").

use std::ops::Range;
use std::path::Path;

use serde::{Deserialize, Serialize};

use qbc_schemas::curation::{EpisodeScore, SampleScore, Segment};
use qbc_schemas::{Dataset, Prediction, Progress};
use qbc_train::Run;

use crate::contradiction::{MIN_NEIGHBOURS, Thumbnails, contradictions, contradictions_of};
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
    /// Other episodes each frame is compared with, by their nearest frame each
    /// ([`crate::contradiction`]); 0 compares none, and fewer than
    /// [`crate::contradiction::MIN_NEIGHBOURS`] are refused (no majority).
    pub neighbours: usize,
    /// The least spread of the neighbours' actions, per dimension (action units).
    pub neighbour_floor: f64,
    /// A frame is also surprising when its action's contradiction of its neighbours
    /// `½·Σ((a − m)/s)²` (median `m`, robust spread `s`) exceeds this (nats).
    pub flag_contradiction: f64,
    /// The first seconds of every episode are never flagged: the chair sets off from rest.
    pub skip_start_s: f64,
    /// Surprising frames with at most this many seconds of other frames between them join
    /// one segment.
    pub merge_gap_s: f64,
    /// Segments shorter than this many seconds are not flagged.
    pub min_segment_s: f64,
    /// A trained episode whose mean `logp` lies more than this many robust SDs below the
    /// trained episodes' median is flagged, segments or not.
    pub flag_episode_z: f64,
    /// Thumbnails of the worst moments in the report.
    pub thumbnails: usize,
}

impl ScoreOptions {
    /// How far a frame's (or a segment's mean) surprise and contradiction lie past their
    /// thresholds, the larger of the two ratios: what orders the report's worst moments.
    pub fn strength(&self, surprise: f32, contradiction: f32) -> f64 {
        let past = |x: f32, threshold: f64| f64::from(x) / threshold.max(f64::MIN_POSITIVE);
        past(surprise, self.flag_surprise).max(past(contradiction, self.flag_contradiction))
    }

    /// Refuses thresholds that are negative or not finite, naming the flag.
    pub fn check(&self) -> Result<()> {
        for (flag, v) in [
            ("--flag-surprise", self.flag_surprise),
            ("--flag-contradiction", self.flag_contradiction),
            ("--skip-start", self.skip_start_s),
            ("--merge-gap", self.merge_gap_s),
            ("--min-segment", self.min_segment_s),
            ("--flag-episode-z", self.flag_episode_z),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::Options(format!(
                    "{flag} must be a finite number ≥ 0, not {v}"
                )));
            }
        }
        if (1..MIN_NEIGHBOURS).contains(&self.neighbours) {
            return Err(Error::Options(format!(
                "--neighbours must be 0 (no comparison) or at least {MIN_NEIGHBOURS}, not {}: \
                 fewer other episodes are no majority",
                self.neighbours
            )));
        }
        // Neighbours that agree exactly would divide by a spread of 0 (or, squared, of an
        // underflow).
        let floor = self.neighbour_floor;
        if self.neighbours > 0 && !(floor.is_finite() && floor >= MIN_NEIGHBOUR_FLOOR) {
            return Err(Error::Options(format!(
                "--neighbour-floor must be a finite number ≥ {MIN_NEIGHBOUR_FLOOR}, not {floor}"
            )));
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
            neighbours: 16,
            neighbour_floor: 0.05,
            flag_contradiction: 20.0,
            skip_start_s: 1.0,
            merge_gap_s: 1.0,
            min_segment_s: 2.0,
            flag_episode_z: 3.5,
            thumbnails: 8,
        }
    }
}

/// The least `--neighbour-floor` (action units): far below the stick's own noise, far above
/// a square that underflows.
pub const MIN_NEIGHBOUR_FLOOR: f64 = 1e-6;

/// What the episodes are ranked by, in `summary.json`.
pub const RANKED_BY: &str = "mean_logp";

/// Fewer trained episodes than this are not flagged by their mean `logp` alone: the median
/// and spread of the episodes need a majority of at least three to describe the driver.
pub const MIN_EPISODES_FOR_Z: usize = 5;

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
    /// Frames above `flag_surprise` or `flag_contradiction` after every episode's start
    /// (`skip_start_s`), before segments are formed.
    #[serde(default)]
    pub surprising_frames: usize,
    /// Of those, frames whose action contradicts their neighbours' (above
    /// `flag_contradiction`).
    #[serde(default)]
    pub contradicting_frames: usize,
    /// What the episodes are ranked by: [`RANKED_BY`] (summaries of an older qbc may say
    /// `mean_weight`).
    #[serde(default)]
    pub ranked_by: String,
    /// The episodes the policy did not train on (held out, or added to the dataset after
    /// training): scored and ranked, flagged by their segments only.
    #[serde(default)]
    pub held_out: Vec<i64>,
    /// Whether enough trained episodes ([`MIN_EPISODES_FOR_Z`]) had a mean `logp` for the
    /// robust z to judge episodes (false in summaries of an older qbc).
    #[serde(default)]
    pub judged_by_z: bool,
    /// Frames in flagged segments.
    pub flagged_frames: usize,
    /// Flagged segments.
    pub segments: usize,
    /// Flagged episodes, worst first.
    pub flagged_episodes: Vec<i64>,
    /// Every episode, lowest mean `logp` first.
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

/// Scores `ds` with the policy of `run`; `progress` counts the frames scored, then the frames
/// compared. Each frame is decoded once, for the policy and for its thumbnail.
pub fn score(ds: &Dataset, run: &Run, o: &ScoreOptions, progress: &dyn Progress) -> Result<Scores> {
    let q = check_scoring(ds, run, o)?;
    let mut thumbnails = Thumbnails::default();
    let predictions =
        qbc_train::predict_each(ds, &ds.episodes, run, o.batch_size, progress, |f| {
            if o.neighbours > 0 {
                thumbnails.push(f);
            }
        })?;
    let contradiction = if o.neighbours > 0 {
        contradictions_of(&thumbnails, o.neighbours, o.neighbour_floor, progress)?
    } else {
        Vec::new()
    };
    Ok(score_predictions(
        ds,
        &run.dir,
        &predictions,
        &contradiction,
        &run.config.train_episodes,
        q,
        o,
    ))
}

/// Every frame's contradiction of the nearest images of its `o.neighbours` nearest other
/// episodes (none when that is 0). It depends on the dataset alone: scoring several runs of
/// one dataset (`qbc demo`) computes it once and passes it to [`score_with`].
pub fn neighbour_contradictions(
    ds: &Dataset,
    o: &ScoreOptions,
    progress: &dyn Progress,
) -> Result<Vec<f64>> {
    o.check()?;
    if o.neighbours == 0 {
        return Ok(Vec::new());
    }
    contradictions(ds, o.neighbours, o.neighbour_floor, progress)
}

/// [`score`] with the frames' contradictions already computed by
/// [`neighbour_contradictions`] for `ds` and `o`.
pub fn score_with(
    ds: &Dataset,
    run: &Run,
    o: &ScoreOptions,
    contradiction: &[f64],
    progress: &dyn Progress,
) -> Result<Scores> {
    let q = check_scoring(ds, run, o)?;
    check_contradictions(contradiction, ds, o)?;
    let predictions = qbc_train::predict(ds, run, o.batch_size, progress)?;
    let trained = &run.config.train_episodes;
    Ok(score_predictions(
        ds,
        &run.dir,
        &predictions,
        contradiction,
        trained,
        q,
        o,
    ))
}

/// Refuses contradictions that are not one per frame of `ds` (none at `--neighbours 0`), before
/// any prediction: they were computed for another dataset or other options.
fn check_contradictions(contradiction: &[f64], ds: &Dataset, o: &ScoreOptions) -> Result<()> {
    let frames = ds.info.total_frames;
    let wanted = if o.neighbours > 0 { frames } else { 0 };
    if contradiction.len() as u64 != wanted {
        return Err(Error::Options(format!(
            "{} contradictions for the {frames} frames of {} at --neighbours {}: compute them \
             with `neighbour_contradictions` for this dataset and these options",
            contradiction.len(),
            ds.root.display(),
            o.neighbours
        )));
    }
    Ok(())
}

/// The q that `o` scores `run` at, when it and the other options are valid and `run` was
/// trained on `ds`.
fn check_scoring(ds: &Dataset, run: &Run, o: &ScoreOptions) -> Result<f64> {
    let q = o.q.unwrap_or(run.q());
    qbc_train::check_q(q).map_err(Error::Options)?;
    o.check()?;
    check_trained_on(ds, run)?;
    Ok(q)
}

/// The run's trained episodes are numbers into the dataset it trained on: `ds` must be that
/// dataset or one it grew into, else another dataset's drives would be judged as trained on.
fn check_trained_on(ds: &Dataset, run: &Run) -> Result<()> {
    let c = &run.config;
    if c.trained_on(ds) {
        return Ok(());
    }
    Err(Error::Options(format!(
        "{} was trained on {} ({} episodes, {} frames), but the first {} episodes of {} are \
         not those: score the dataset the run trained on",
        run.dir.display(),
        c.dataset,
        c.dataset_episodes,
        c.dataset_frames,
        c.dataset_episodes,
        ds.root.display()
    )))
}

/// The statistics of [`score`] from the policy's predictions and each frame's contradiction
/// of its neighbours (both in dataset order; no contradiction is 0); `trained` are the
/// episodes the policy trained on.
pub fn score_predictions(
    ds: &Dataset,
    run: &Path,
    predictions: &[Prediction],
    contradiction: &[f64],
    trained: &[u64],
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
        .enumerate()
        .map(|(i, ((p, &r), &surprise))| SampleScore {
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
            contradiction: contradiction.get(i).copied().unwrap_or(0.0) as f32,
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
    let contradicts = |s: &SampleScore| f64::from(s.contradiction) > o.flag_contradiction;
    let surprising = |s: &SampleScore| f64::from(s.surprise) > o.flag_surprise || contradicts(s);
    let (skip, gap, min_len) = (
        frames_of(o.skip_start_s),
        frames_of(o.merge_gap_s),
        frames_of(o.min_segment_s),
    );
    let (mut start, mut surprising_frames, mut contradicting_frames) = (0, 0, 0);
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
        contradicting_frames += (frames.iter().skip(skip))
            .filter(|s| contradicts(s))
            .count();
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
                mean_contradiction: mean(|s| s.contradiction) as f32,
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

    // Rank by mean logp, for every q: it orders the episodes as their mean ln ρ =
    // (1 − q)·logp does, while the mean of ρ itself is lifted by a few sharply fitted frames
    // (densities far above 1) and ranked no-stop drives 14th to 43rd of 48 (BENCHMARKS).
    let mut order: Vec<usize> = (0..episodes.len()).collect();
    order.sort_by(|&a, &b| episodes[a].mean_logp.total_cmp(&episodes[b].mean_logp));
    let trained_on = |e: &EpisodeScore| trained.contains(&(e.episode_index as u64));
    let trained_logp: Vec<f64> = (episodes.iter().filter(|e| trained_on(e)))
        .map(|e| e.mean_logp as f64)
        .filter(|l| l.is_finite())
        .collect();
    let episode_stats = robust_location_scale(&trained_logp);
    let judge_by_z = trained_logp.len() >= MIN_EPISODES_FOR_Z;
    for (rank, &i) in order.iter().enumerate() {
        let e = &mut episodes[i];
        e.rank = rank as i64 + 1;
        e.robust_z = z(e.mean_logp as f64, episode_stats) as f32;
        // A drive the policy trained on and still finds far less likely than the others
        // contradicts them as a whole, even where no segment is kept up for long enough.
        // Drives it did not train on are unfamiliar rather than wrong: their z is shown, never
        // judged.
        let far_below = judge_by_z && trained_on(e) && f64::from(e.robust_z) < -o.flag_episode_z;
        e.flagged = e.segments > 0 || far_below;
        let segments = (e.segments > 0).then(|| {
            format!(
                "{} flagged segment{} ({:.0} % of its frames)",
                e.segments,
                if e.segments == 1 { "" } else { "s" },
                100.0 * e.flagged_fraction,
            )
        });
        let z_words = format!(
            "mean logp {:.2}, {:.1} robust SDs from the trained episodes' median",
            e.mean_logp, e.robust_z
        );
        let beyond = format!("{z_words} (beyond −{})", o.flag_episode_z);
        e.reason = match (segments, far_below) {
            (Some(s), true) => format!("{s}; {beyond}"),
            // Beside too few trained episodes a z says nothing: left out.
            (Some(s), false) if judge_by_z => format!("{s}; {z_words}"),
            (Some(s), false) => s,
            (None, true) => beyond,
            (None, false) => String::new(),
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
        contradicting_frames,
        ranked_by: RANKED_BY.into(),
        held_out: (episodes.iter())
            .filter(|e| !trained_on(e))
            .map(|e| e.episode_index)
            .collect(),
        judged_by_z: judge_by_z,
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

    /// A dataset of `lengths.len()` episodes at 10 fps.
    fn dataset(lengths: &[u64]) -> Dataset {
        let starts: Vec<u64> = (lengths.iter())
            .scan(0, |at, &n| {
                *at += n;
                Some(*at - n)
            })
            .collect();
        let total = lengths.iter().sum();
        Dataset {
            root: "ds".into(),
            info: qbc_schemas::Info::new(10, (96, 96), false, 100, lengths.len() as u64, total, 1),
            episodes: (lengths.iter().zip(&starts).enumerate())
                .map(|(e, (&length, &from))| qbc_schemas::EpisodeMeta {
                    episode_index: e as u64,
                    tasks: vec!["drive".into()],
                    length,
                    dataset_from_index: from,
                    dataset_to_index: from + length,
                    data_chunk_index: 0,
                    data_file_index: 0,
                    stats: Default::default(),
                })
                .collect(),
            sources: Vec::new(),
            tasks: vec!["drive".into()],
        }
    }

    /// Episodes of 40 frames, each at its own surprise (nats, σ = 1) throughout.
    fn uniform_episodes(nats: &[f64]) -> (Dataset, Vec<Prediction>) {
        let predictions = (0..nats.len() * 40)
            .map(|i| predicted((i / 40) as i64, (i % 40) as i64, i as i64, nats[i / 40]))
            .collect();
        (dataset(&vec![40; nats.len()]), predictions)
    }

    /// Six drives whose frames all sit below `--flag-surprise`, one of them at 15 nats against
    /// the others' 0.4-0.9: no segment anywhere, and that drive lies 48 robust SDs below the
    /// median (the median drive is at 0.7 nats, the MAD 0.2 nats, so the SD 0.30).
    #[test]
    fn a_trained_drive_far_below_the_others_is_flagged_by_its_mean_logp_alone() {
        let nats = [0.5, 0.9, 15.0, 0.4, 0.8, 0.6];
        let (ds, predictions) = uniform_episodes(&nats);
        let o = ScoreOptions::default();
        let every: Vec<u64> = (0..6).collect();
        let scores = score_predictions(&ds, "run".as_ref(), &predictions, &[], &every, 0.8, &o);
        assert_eq!(scores.summary.segments, 0);
        assert_eq!(scores.summary.flagged_episodes, vec![2]);
        let e = &scores.episodes[2];
        assert!(
            e.robust_z < -3.5 && e.reason.contains("robust SDs"),
            "{e:?}"
        );
        assert_eq!(scores.summary.ranking, vec![2, 1, 4, 5, 0, 3]);
        // Not trained on, the same drive is unfamiliar rather than wrong: ranked, never flagged.
        let trained = [0, 1, 3, 4, 5];
        let held = score_predictions(&ds, "run".as_ref(), &predictions, &[], &trained, 0.8, &o);
        assert!(held.summary.flagged_episodes.is_empty());
        assert_eq!(held.summary.held_out, vec![2]);
        assert_eq!(held.summary.ranking[0], 2);
        // Fewer than MIN_EPISODES_FOR_Z trained drives say too little about the driver.
        let (few, few_predictions) = uniform_episodes(&nats[..4]);
        let four = [0, 1, 2, 3];
        let few = score_predictions(&few, "run".as_ref(), &few_predictions, &[], &four, 0.8, &o);
        assert!(few.summary.flagged_episodes.is_empty(), "{:?}", few.summary);
    }

    /// Episode 0 misses most frames by 3 nats at σ = 1 and fits 4 of its 40 sharply (σ = e⁻³,
    /// density e⁶/2π); episode 1 misses every frame by 1.5 nats. Episode 0's mean logp is
    /// lower, (36·(−4.84) + 4·4.16)/40 = −3.94 against −3.34, but its sharp frames (ρ = π^0.2
    /// = 2.30 against 0.38) lift its mean ρ to 0.57 against 0.51: the ranking follows mean
    /// logp.
    #[test]
    fn episodes_are_ranked_by_mean_logp_not_by_mean_weight() {
        let sharp = |p: Prediction| Prediction {
            log_std: [-3.0, -3.0],
            logp: p.logp + 6.0,
            ..p
        };
        let predictions: Vec<Prediction> = (0..80)
            .map(|i| match (i / 40, i % 40) {
                (0, f @ 0..4) => sharp(predicted(0, f, i, 0.0)),
                (0, f) => predicted(0, f, i, 3.0),
                (_, f) => predicted(1, f, i, 1.5),
            })
            .collect();
        let (ds, o) = (dataset(&[40, 40]), ScoreOptions::default());
        let scores = score_predictions(&ds, "run".as_ref(), &predictions, &[], &[0, 1], 0.8, &o);
        let [a, b] = &scores.episodes[..] else {
            panic!("two episodes")
        };
        assert!(
            a.mean_logp < b.mean_logp && a.mean_weight > b.mean_weight,
            "{a:?} {b:?}"
        );
        assert!((a.mean_logp + 3.94).abs() < 0.01, "{}", a.mean_logp);
        assert_eq!(scores.summary.ranking, vec![0, 1]);
        assert_eq!(scores.summary.ranked_by, RANKED_BY);
    }

    /// Two episodes of 40 frames at 10 fps: the first surprising at its start (frames 0-9,
    /// the skipped second) and over frames 15-37 at 30 nats, the second over frames 10-34 at
    /// 50 nats.
    #[test]
    fn segments_carry_their_surprise_and_the_skipped_start_is_not_counted() {
        let ds = dataset(&[40, 40]);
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
            &[],
            &[0, 1],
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
            "worst (lowest mean logp) first"
        );
    }

    /// A policy that fits every frame (0.5 nats) flags nothing by its surprise; frames 12-35
    /// of episode 1 contradict their neighbours at 25 nats, above the default 20: one segment,
    /// carrying that contradiction, and with no comparison (`&[]`) none.
    #[test]
    fn frames_that_contradict_their_neighbours_form_a_segment_the_policy_fits() {
        let (ds, predictions) = uniform_episodes(&[0.5; 6]);
        let contradiction: Vec<f64> = (0..predictions.len())
            .map(|i| {
                if (40 + 12..40 + 36).contains(&i) {
                    25.0
                } else {
                    1.0
                }
            })
            .collect();
        let (o, every) = (ScoreOptions::default(), [0, 1, 2, 3, 4, 5]);
        let scores = score_predictions(
            &ds,
            "run".as_ref(),
            &predictions,
            &contradiction,
            &every,
            0.8,
            &o,
        );
        let found: Vec<(i64, i64, i64)> = (scores.segments.iter())
            .map(|g| (g.episode_index, g.start_frame, g.end_frame))
            .collect();
        assert_eq!(found, vec![(1, 12, 36)]);
        assert!((scores.segments[0].mean_contradiction - 25.0).abs() < 1e-6);
        assert!(scores.segments[0].mean_surprise < 1.0);
        assert_eq!(scores.summary.contradicting_frames, 24);
        assert_eq!(scores.summary.flagged_episodes, vec![1]);
        assert_eq!(scores.samples[40 + 12].contradiction, 25.0);
        let plain = score_predictions(&ds, "run".as_ref(), &predictions, &[], &every, 0.8, &o);
        assert!(plain.segments.is_empty() && plain.summary.contradicting_frames == 0);
    }

    #[test]
    fn strength_is_the_larger_ratio_to_its_threshold_and_tiny_floors_and_juries_are_refused() {
        let o = ScoreOptions::default();
        // 30 / 20 against 10 / 20; then 50 / 20 wins.
        assert_eq!(o.strength(30.0, 10.0), 1.5);
        assert_eq!(o.strength(1.0, 50.0), 2.5);
        let tiny = ScoreOptions {
            neighbour_floor: 1e-200,
            ..ScoreOptions::default()
        };
        assert!(tiny.check().is_err());
        let off = ScoreOptions {
            neighbours: 0,
            ..tiny
        };
        assert!(off.check().is_ok(), "no comparison, no floor needed");
        for (neighbours, ok) in [(1, false), (2, false), (3, true)] {
            let o = ScoreOptions {
                neighbours,
                ..ScoreOptions::default()
            };
            assert_eq!(o.check().is_ok(), ok, "--neighbours {neighbours}");
        }
    }

    #[test]
    fn contradictions_of_another_dataset_or_options_are_refused() {
        let ds = dataset(&[3, 2]);
        let o = ScoreOptions::default();
        assert!(check_contradictions(&[0.0; 5], &ds, &o).is_ok());
        let short = check_contradictions(&[0.0; 4], &ds, &o)
            .expect_err("4 of 5")
            .to_string();
        assert!(
            short.contains("4 contradictions for the 5 frames")
                && short.contains("--neighbours 16"),
            "{short}"
        );
        let off = ScoreOptions { neighbours: 0, ..o };
        assert!(check_contradictions(&[], &ds, &off).is_ok());
        assert!(check_contradictions(&[0.0; 5], &ds, &off).is_err());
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
