//! # qbc-schemas: the dataset contract
//!
//! It also holds the contracts between stages that may not depend on each other: the
//! simulator's truth ([`truth`], from `sim` to `curate`) and a closed-loop trial's frames
//! ([`trial`], from `sim` to `viz`) with the attention planes they carry ([`Map`]).
//!
//! Every qbc stage reads and writes episodes through this crate, and it is the only place that
//! knows file and column names. The format is LeRobot v3.0 (loadable by
//! `lerobot.datasets.LeRobotDataset` and HF `datasets`):
//!
//! ```text
//! DATASET/meta/info.json, stats.json, tasks.parquet, episodes/chunk-000/file-000.parquet
//! DATASET/data/chunk-000/file-000.parquet     frames, one row group per episode, PNG images
//! DATASET/meta/qbc/sources.parquet            per episode: source log, topics, times, split reason
//! ```
//!
//! Writing goes through [`DatasetWriter`]: each converted log is *staged* as a part file (so an
//! interrupted ingest resumes), then [`DatasetWriter::finish`] assembles the dataset beside the
//! target and renames it into place, so no reader ever sees a half-written dataset.
//!
//! ```no_run
//! use qbc_schemas::Dataset;
//! let ds = Dataset::open("dataset".as_ref())?;
//! for row in ds.frames(0)? {
//!     let (rgb, (w, h)) = qbc_schemas::decode_png(&row.png)?;
//!     println!("{} {:?} {w}x{h} {} bytes", row.frame_index, row.action, rgb.len());
//! }
//! # Ok::<(), qbc_schemas::Error>(())
//! ```
#![warn(missing_docs)]
#![forbid(unsafe_code)]

mod columns;
pub mod curation;
mod episode;
mod error;
mod io;
pub mod layout;
mod map;
mod meta;
mod predictions;
mod progress;
mod reader;
pub mod stats;
mod tables;
pub mod trial;
pub mod truth;
mod writer;

pub use episode::{
    EncodedFrame, Episode, EpisodeBuilder, FrameImage, decode_frame, decode_png, encode_png,
};
pub use error::{Error, Result};
pub use io::{
    TempFile, create_parent, read_json, recover_replaced, replace_dir, temporary, write_atomic,
    write_atomic_with, write_json,
};
pub use map::Map;
pub use meta::{
    EpisodeMeta, Feature, Info, RawAction, Source, SplitReason, features, stats_from_json,
    stats_to_json,
};
pub use predictions::{Prediction, pred, read_predictions, write_predictions};
pub use progress::{Progress, Silent};
pub use reader::{Dataset, DatasetSummary};
pub use tables::{FrameRow, frame_schema};
pub use writer::{DatasetSpec, DatasetWriter, PartWriter, StagedLog, WriteSummary};
