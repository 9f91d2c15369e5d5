//! Learning curves streamed to Rerun while a run trains (`qbc train --rerun`): every step's
//! `L_q`, NLL and mean ρ on the `step` timeline, every epoch's means and held-out NLL on both
//! the `step` and the `epoch` timelines, so a viewer shows the run live and an `.rrd` keeps it.

use std::path::PathBuf;
use std::sync::Mutex;

use qbc_schemas::{TempFile, create_parent, temporary};
use qbc_train::{Curves, EpochMetrics, StepMetrics};

use crate::error::{Error, Result};
use crate::timeline::{APPLICATION, Sink};

/// Entity paths of the learning curves.
pub mod entity {
    /// `L_q` of each step's batch.
    pub const STEP_LOSS: &str = "train/step/loss";
    /// Mean `−logp` of each step's batch.
    pub const STEP_NLL: &str = "train/step/nll";
    /// Mean ρ of each step's batch.
    pub const STEP_RHO: &str = "train/step/mean_rho";
    /// The epoch's mean `L_q`.
    pub const EPOCH_LOSS: &str = "train/epoch/loss";
    /// The epoch's mean `−logp` of the training frames.
    pub const EPOCH_NLL: &str = "train/epoch/nll";
    /// The held-out NLL after the epoch (the paper's score).
    pub const TEST_NLL: &str = "test/nll";
    /// The epoch's mean ρ.
    pub const EPOCH_RHO: &str = "train/epoch/mean_rho";
}

/// A training run's curves on their way to a viewer or an `.rrd` file.
pub struct LiveCurves {
    rec: rerun::RecordingStream,
    /// For [`Sink::Save`]: the temporary file being written (removed unless renamed: an
    /// error, a panic) and the name it gets.
    saving: Option<(TempFile, PathBuf)>,
    /// The first logging error (the [`Curves`] calls cannot return one).
    failed: Mutex<Option<Error>>,
}

impl LiveCurves {
    /// Opens a recording named `name` (the run folder) on `sink`, with its blueprint. A file is
    /// streamed under a temporary name, so its memory stays bounded, and renamed by
    /// [`LiveCurves::finish`].
    pub fn open(sink: &Sink, name: &str) -> Result<LiveCurves> {
        let builder = rerun::RecordingStreamBuilder::new(APPLICATION).recording_name(name);
        let (rec, saving) = match sink {
            Sink::Save(path) => {
                create_parent(path)?;
                let tmp = TempFile::new(temporary(path));
                (builder.save(tmp.path())?, Some((tmp, path.clone())))
            }
            Sink::Connect(url) => (builder.connect_grpc_opts(url.clone())?, None),
            Sink::Spawn => (builder.spawn()?, None),
        };
        blueprint().send(&rec, rerun::blueprint::BlueprintActivation::default())?;
        // Per-step series thin and pale, their epoch means bold in the same hue.
        let line = |n: &str, [r, g, b]: [u8; 3], width: f32| {
            rerun::SeriesLines::new()
                .with_names([n])
                .with_colors([rerun::Color::from_rgb(r, g, b)])
                .with_widths([width])
        };
        let (loss, nll, test, rho) = (
            [230, 160, 60],
            [90, 150, 230],
            [80, 200, 120],
            [200, 90, 200],
        );
        for (path, name, colour, width) in [
            (entity::STEP_LOSS, "L_q (step)", loss, 1.0),
            (entity::STEP_NLL, "NLL (step)", nll, 1.0),
            (entity::STEP_RHO, "mean ρ (step)", rho, 1.0),
            (entity::EPOCH_LOSS, "L_q (epoch)", loss, 3.0),
            (entity::EPOCH_NLL, "train NLL (epoch)", nll, 3.0),
            (entity::TEST_NLL, "test NLL", test, 3.0),
            (entity::EPOCH_RHO, "mean ρ (epoch)", rho, 3.0),
        ] {
            rec.log_static(path, &line(name, colour, width))?;
        }
        Ok(LiveCurves {
            rec,
            saving,
            failed: Mutex::new(None),
        })
    }

    /// Logs `values` at the step (and epoch) given, keeping the first error.
    fn log(&self, epoch: usize, step: Option<u64>, values: &[(&str, f64)]) {
        self.rec.set_time_sequence("epoch", epoch as i64);
        if let Some(step) = step {
            self.rec.set_time_sequence("step", step as i64);
        }
        for (path, v) in values {
            if let Err(e) = self.rec.log(*path, &rerun::Scalars::single(*v)) {
                let mut failed = self.failed.lock().unwrap_or_else(|p| p.into_inner());
                failed.get_or_insert(e.into());
            }
        }
    }

    /// Flushes the recording; for a file, renames it into place and returns its path and size.
    /// The first error of any logging call is returned here.
    pub fn finish(self) -> Result<Option<(String, u64)>> {
        let flushed = self.rec.flush_blocking();
        let LiveCurves {
            rec,
            saving,
            failed,
        } = self;
        // Dropping the stream closes the file sink.
        drop(rec);
        let failed = failed.into_inner().unwrap_or_else(|p| p.into_inner());
        // A failed flush or logging call leaves no temporary file behind (`saving` dropped).
        if let Some(e) = flushed.err().map(Into::into).or(failed) {
            return Err(e);
        }
        let Some((tmp, path)) = saving else {
            return Ok(None);
        };
        tmp.persist(&path)?;
        let bytes = (std::fs::metadata(&path))
            .map_err(qbc_schemas::Error::io(&path))?
            .len();
        Ok(Some((path.display().to_string(), bytes)))
    }
}

impl Curves for LiveCurves {
    fn step(&self, s: &StepMetrics) {
        self.log(
            s.epoch,
            Some(s.step),
            &[
                (entity::STEP_LOSS, s.loss),
                (entity::STEP_NLL, s.nll),
                (entity::STEP_RHO, s.mean_rho),
            ],
        );
    }

    fn epoch(&self, m: &EpochMetrics) {
        let mut values = vec![
            (entity::EPOCH_LOSS, m.train_loss),
            (entity::EPOCH_NLL, m.train_nll),
            (entity::EPOCH_RHO, m.mean_rho),
        ];
        values.extend(m.test_nll.map(|t| (entity::TEST_NLL, t)));
        // A resumed run replays its epochs before any step: they stand on the epoch timeline.
        self.log(m.epoch, None, &values);
    }
}

/// Losses (per step and per epoch, held-out NLL) above, mean ρ below.
fn blueprint() -> rerun::blueprint::Blueprint {
    use rerun::blueprint::{Blueprint, TimeSeriesView, Vertical};
    let path = |p: &str| format!("/{p}");
    Blueprint::new(Vertical::new([
        TimeSeriesView::new("losses: L_q and NLL (nats per frame)")
            .with_contents([
                path(entity::STEP_LOSS),
                path(entity::STEP_NLL),
                path(entity::EPOCH_LOSS),
                path(entity::EPOCH_NLL),
                path(entity::TEST_NLL),
            ])
            .into(),
        TimeSeriesView::new("mean weight ρ")
            .with_contents([path(entity::STEP_RHO), path(entity::EPOCH_RHO)])
            .into(),
    ]))
    .with_auto_views(false)
}
