//! # qbc-curate: which demonstrations the q-BC policy refused to imitate, and why
//!
//! In: a [`qbc_schemas`] dataset and a run folder of [`qbc_train`]. Out: a scores folder.
//! - [`score`]: every frame's `logp`, `ρ = exp((1−q)·logp)` and `weight = ρ / mean ρ`;
//!   runs of surprising frames (`½·Σ((a − μ)/σ)²` kept high) as segments; episodes ranked by
//!   mean `logp`, and flagged by their segments or, when trained on, by a mean `logp` far
//!   below the others';
//! - [`write_scores`]: `samples.parquet`, `segments.parquet`, `episodes.parquet`,
//!   `summary.json`, `report.md` (plots beside it) and a self-contained `report.html`;
//! - [`truth`]: the flags against ground truth (the simulator's `*.truth.json`): precision
//!   and recall of flagged episodes, frames and segments;
//! - [`export`]: a curated LeRobot v3.0 dataset without the flagged parts, or with a
//!   per-frame `weight` column.
//!
//! ```no_run
//! use qbc_curate::{ScoreOptions, score, write_scores};
//! let ds = qbc_schemas::Dataset::open("dataset".as_ref())?;
//! let run = qbc_train::Run::open("run".as_ref())?;
//! let scores = score(&ds, &run, &ScoreOptions::default(), &qbc_schemas::Silent)?;
//! write_scores("scores".as_ref(), &scores, &ds, Some(&run.policy))?;
//! println!("flagged episodes: {:?}", scores.summary.flagged_episodes);
//! # Ok::<(), qbc_curate::Error>(())
//! ```
#![warn(missing_docs)]
#![forbid(unsafe_code)]

pub mod contradiction;
mod error;
mod export;
pub mod report;
mod score;
pub mod truth;

use std::path::Path;

use qbc_schemas::curation::{self, files};
use qbc_schemas::{Dataset, recover_replaced, replace_dir, write_atomic, write_json};
use qbc_train::Policy;

pub use error::{Error, Result};
pub use export::{Drop, ExportOptions, ExportSummary, Kept, export};
pub use score::{
    ScoreOptions, Scores, Summary, merge_runs, neighbour_contradictions, robust_location_scale,
    score, score_predictions, score_with, surprise,
};

/// `report.md`.
pub const REPORT_MD: &str = "report.md";
/// `report.html`.
pub const REPORT_HTML: &str = "report.html";

/// Writes the scores of `ds`, the summary and the report into `dir`; the tables first, the
/// report (which reads frames of the dataset) last. With the `policy` that was scored, the
/// report shows its attention maps at the worst moments.
///
/// All or nothing: the files are written into a sibling folder that then replaces `dir` in
/// one exchange, so a killed `qbc score` leaves the previous scores or the new ones, never a
/// mixture. A `dir` that holds something other than scores is refused, not replaced.
pub fn write_scores(
    dir: &Path,
    scores: &Scores,
    ds: &Dataset,
    policy: Option<&Policy>,
) -> Result<()> {
    // The folder is replaced by a rename, so it must have a name of its own: `.` or `..`
    // are resolved, and the folder this process stands in is refused.
    let dir = match dir.canonicalize() {
        Ok(d) => d,
        Err(_) => std::path::absolute(dir).map_err(qbc_schemas::Error::io(dir))?,
    };
    let refuse = |why: &str| Err(Error::Options(format!("{}: {why}", dir.display())));
    if dir.exists() && !dir.is_dir() {
        return refuse("exists and is not a folder");
    }
    if dir.file_name().is_none() || std::env::current_dir().is_ok_and(|cwd| cwd == dir) {
        return refuse("scores are written into a folder of their own, not this one");
    }
    recover_replaced(&dir, files::SUMMARY)?;
    let occupied = dir.is_dir()
        && std::fs::read_dir(&dir)
            .map_err(qbc_schemas::Error::io(&dir))?
            .next()
            .is_some();
    if occupied && !dir.join(files::SUMMARY).exists() {
        return refuse(&format!(
            "exists, is not empty and holds no {}: not a scores folder to replace",
            files::SUMMARY
        ));
    }
    let mut name = dir.file_name().unwrap_or_default().to_os_string();
    name.push(".qbc-scoring");
    let staging = dir.with_file_name(name);
    if staging.exists() {
        std::fs::remove_dir_all(&staging).map_err(qbc_schemas::Error::io(&staging))?;
    }
    let written = (|| -> Result<()> {
        curation::write_samples(&staging.join(files::SAMPLES), &scores.samples)?;
        curation::write_segments(&staging.join(files::SEGMENTS), &scores.segments)?;
        curation::write_episode_scores(&staging.join(files::EPISODES), &scores.episodes)?;
        write_json(&staging.join(files::SUMMARY), &scores.summary)?;
        let report = report::build(scores, ds, policy)?;
        for p in report.pictures() {
            write_atomic(&staging.join(&p.file), &p.png)?;
        }
        write_atomic(&staging.join(REPORT_MD), report.markdown().as_bytes())?;
        write_atomic(&staging.join(REPORT_HTML), report.html().as_bytes())?;
        Ok(replace_dir(&staging, &dir)?)
    })();
    if written.is_err() {
        let _ = std::fs::remove_dir_all(&staging);
    }
    written
}
