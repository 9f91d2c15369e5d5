//! The per-frame policy output table (`qbc predict`): mean, log-std and the log-likelihood of
//! the recorded action, keyed by episode and frame.

use std::path::Path;

use crate::columns::{BatchBuilder, Columns};
use crate::error::Result;
use crate::io;

/// Column names of a predictions file.
pub mod pred {
    /// `int64`.
    pub const EPISODE_INDEX: &str = "episode_index";
    /// `int64`.
    pub const FRAME_INDEX: &str = "frame_index";
    /// `int64`, the dataset's global row.
    pub const INDEX: &str = "index";
    /// `int64`, log time of the frame's image message in its source log.
    pub const LOG_TIME_NS: &str = "log_time_ns";
    /// `fixed_size_list<float32>[2]`, policy mean of `[forward, turn]`.
    pub const MEAN: &str = "mean";
    /// `fixed_size_list<float32>[2]`, policy log standard deviation.
    pub const LOG_STD: &str = "log_std";
    /// `float32`, `log π(a|s)` of the recorded action.
    pub const LOGP: &str = "logp";
}

/// One frame's policy output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// The episode.
    pub episode_index: i64,
    /// Position in the episode.
    pub frame_index: i64,
    /// Global row of the dataset.
    pub index: i64,
    /// Log time of the image in its source log.
    pub log_time_ns: i64,
    /// Policy mean.
    pub mean: [f32; 2],
    /// Policy log standard deviation.
    pub log_std: [f32; 2],
    /// Log-likelihood of the recorded action.
    pub logp: f32,
}

/// Writes predictions to `path` atomically.
pub fn write_predictions(path: &Path, rows: &[Prediction]) -> Result<()> {
    let batch = BatchBuilder::new(rows)
        .i64(pred::EPISODE_INDEX, |p| p.episode_index)
        .i64(pred::FRAME_INDEX, |p| p.frame_index)
        .i64(pred::INDEX, |p| p.index)
        .i64(pred::LOG_TIME_NS, |p| p.log_time_ns)
        .pair(pred::MEAN, |p| p.mean)?
        .pair(pred::LOG_STD, |p| p.log_std)?
        .f32(pred::LOGP, |p| p.logp)
        .finish()?;
    io::write_parquet(path, &[batch])
}

/// Reads a predictions file.
pub fn read_predictions(path: &Path) -> Result<Vec<Prediction>> {
    let mut out = Vec::new();
    for b in io::read_parquet(path, None)? {
        let c = Columns::new(&b, path);
        let (e, f, i, t) = (
            c.i64(pred::EPISODE_INDEX)?,
            c.i64(pred::FRAME_INDEX)?,
            c.i64(pred::INDEX)?,
            c.i64(pred::LOG_TIME_NS)?,
        );
        let (m, s, lp) = (
            c.pair(pred::MEAN)?,
            c.pair(pred::LOG_STD)?,
            c.f32(pred::LOGP)?,
        );
        for r in 0..b.num_rows() {
            out.push(Prediction {
                episode_index: e.value(r),
                frame_index: f.value(r),
                index: i.value(r),
                log_time_ns: t.value(r),
                mean: [m.value(2 * r), m.value(2 * r + 1)],
                log_std: [s.value(2 * r), s.value(2 * r + 1)],
                logp: lp.value(r),
            });
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn predictions_round_trip() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("p.parquet");
        let rows = vec![
            Prediction {
                episode_index: 0,
                frame_index: 0,
                index: 0,
                log_time_ns: 5,
                mean: [0.5, -0.1],
                log_std: [-1.0, -2.0],
                logp: 1.25,
            },
            Prediction {
                episode_index: 1,
                frame_index: 3,
                index: 9,
                log_time_ns: 7,
                mean: [0.0, 0.2],
                log_std: [0.0, -5.0],
                logp: -3.5,
            },
        ];
        write_predictions(&path, &rows).expect("write");
        assert_eq!(read_predictions(&path).expect("read"), rows);
    }
}
