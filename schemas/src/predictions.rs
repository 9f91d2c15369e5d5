//! The per-frame policy output table (`qbc predict`): mean, log-std and the log-likelihood of
//! the recorded action, keyed by episode and frame.

use std::path::Path;
use std::sync::Arc;

use arrow::array::{ArrayRef, AsArray, FixedSizeListArray, Float32Array, Int64Array, RecordBatch};
use arrow::datatypes::{DataType, Field, Float32Type, Int64Type, Schema};

use crate::error::{Error, Result};
use crate::io;

/// Column names of a predictions file.
pub mod pred {
    /// `int64`.
    pub const EPISODE_INDEX: &str = "episode_index";
    /// `int64`.
    pub const FRAME_INDEX: &str = "frame_index";
    /// `int64`, the dataset's global row.
    pub const INDEX: &str = "index";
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
    /// Policy mean.
    pub mean: [f32; 2],
    /// Policy log standard deviation.
    pub log_std: [f32; 2],
    /// Log-likelihood of the recorded action.
    pub logp: f32,
}

fn pair_field() -> Arc<Field> {
    Arc::new(Field::new("item", DataType::Float32, true))
}

fn pairs(v: impl Iterator<Item = [f32; 2]>) -> Result<ArrayRef> {
    let values = Float32Array::from_iter_values(v.flatten());
    Ok(Arc::new(FixedSizeListArray::try_new(
        pair_field(),
        2,
        Arc::new(values),
        None,
    )?))
}

/// Writes predictions to `path` atomically.
pub fn write_predictions(path: &Path, rows: &[Prediction]) -> Result<()> {
    let ints = |f: fn(&Prediction) -> i64| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(rows.iter().map(f)))
    };
    let pair_type = DataType::FixedSizeList(pair_field(), 2);
    let schema = Schema::new(vec![
        Field::new(pred::EPISODE_INDEX, DataType::Int64, false),
        Field::new(pred::FRAME_INDEX, DataType::Int64, false),
        Field::new(pred::INDEX, DataType::Int64, false),
        Field::new(pred::MEAN, pair_type.clone(), false),
        Field::new(pred::LOG_STD, pair_type, false),
        Field::new(pred::LOGP, DataType::Float32, false),
    ]);
    let columns = vec![
        ints(|p| p.episode_index),
        ints(|p| p.frame_index),
        ints(|p| p.index),
        pairs(rows.iter().map(|p| p.mean))?,
        pairs(rows.iter().map(|p| p.log_std))?,
        Arc::new(Float32Array::from_iter_values(rows.iter().map(|p| p.logp))) as ArrayRef,
    ];
    io::write_parquet(path, &[RecordBatch::try_new(Arc::new(schema), columns)?])
}

/// Reads a predictions file.
pub fn read_predictions(path: &Path) -> Result<Vec<Prediction>> {
    let bad = |name: &str| Error::layout(path, format!("column {name} missing or of another type"));
    let mut out = Vec::new();
    for b in io::read_parquet(path, None)? {
        let int = |name: &str| {
            b.column_by_name(name)
                .and_then(|c| c.as_primitive_opt::<Int64Type>().cloned())
                .ok_or_else(|| bad(name))
        };
        let pair = |name: &str| {
            b.column_by_name(name)
                .and_then(|c| c.as_fixed_size_list_opt().map(|l| l.values().clone()))
                .and_then(|v| v.as_primitive_opt::<Float32Type>().cloned())
                .filter(|v| v.len() == 2 * b.num_rows())
                .ok_or_else(|| bad(name))
        };
        let (e, f, i) = (
            int(pred::EPISODE_INDEX)?,
            int(pred::FRAME_INDEX)?,
            int(pred::INDEX)?,
        );
        let (m, s) = (pair(pred::MEAN)?, pair(pred::LOG_STD)?);
        let lp = b
            .column_by_name(pred::LOGP)
            .and_then(|c| c.as_primitive_opt::<Float32Type>().cloned())
            .ok_or_else(|| bad(pred::LOGP))?;
        for r in 0..b.num_rows() {
            out.push(Prediction {
                episode_index: e.value(r),
                frame_index: f.value(r),
                index: i.value(r),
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
                mean: [0.5, -0.1],
                log_std: [-1.0, -2.0],
                logp: 1.25,
            },
            Prediction {
                episode_index: 1,
                frame_index: 3,
                index: 9,
                mean: [0.0, 0.2],
                log_std: [0.0, -5.0],
                logp: -3.5,
            },
        ];
        write_predictions(&path, &rows).expect("write");
        assert_eq!(read_predictions(&path).expect("read"), rows);
    }
}
