//! Closed-loop drives on the Rerun timelines (`qbc drive --save`): one recording per trial,
//! on the dataset layout of [`crate::timeline`] (without `log_time`: a trial has no source
//! log), so a drive reads like an episode: the frame the policy saw with its attention overlays
//! and the sign's box, the action it drove with, and how far the chair was from the stop line
//! and the centre line.

use std::sync::atomic::AtomicBool;

use serde::Serialize;

use qbc_schemas::trial::DriveFrame;

use crate::attention::Variant;
use crate::error::Result;
use crate::timeline::{Layout, Recordings, Sink, entity, log_frame};

/// A drive's layout: the sign's box on the frame; the actions the policy drove with, the
/// distance to the line and the offset from the centre line.
const LAYOUT: Layout = Layout {
    on_frame: &[drive_entity::SIGN],
    series: &[
        (
            "policy actions (what drove the chair)",
            &[entity::POLICY_MEAN],
        ),
        ("distance to the stop line (m)", &[drive_entity::TO_LINE]),
        (
            "offset from the centre line (m, left +)",
            &[drive_entity::LATERAL],
        ),
    ],
    segments: false,
};

/// Entities of a drive besides the dataset's.
pub mod drive_entity {
    /// The stop sign's box in the frame, while it is in view.
    pub const SIGN: &str = "observation.image/sign";
    /// Distance along the route to the stop line (m, negative past it).
    pub const TO_LINE: &str = "closed_loop/to_line";
    /// Lateral offset from the centre line (m, left positive).
    pub const LATERAL: &str = "closed_loop/lateral";
}

/// What was logged.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DriveLogSummary {
    /// Recordings (trials).
    pub recordings: usize,
    /// Frames logged.
    pub frames: usize,
    /// The `.rrd` written, with its size in bytes.
    pub saved: Option<(String, u64)>,
}

/// Logs each `(name, frames)` trial, its frames `1 / fps` s apart, with the attention maps of
/// `variants` (in the order of [`DriveFrame::maps`]), to `sink`. `stop` (Ctrl-C) ends it
/// before the next trial with [`Error::Interrupted`], and a file being saved is then not
/// written.
///
/// [`Error::Interrupted`]: crate::Error::Interrupted
pub fn log_trials(
    trials: &[(String, Vec<DriveFrame>)],
    variants: &[Variant],
    fps: f64,
    sink: &Sink,
    stop: &AtomicBool,
) -> Result<DriveLogSummary> {
    let mut recordings = Recordings::new(sink);
    let mut frames = 0;
    for (name, trial) in trials {
        recordings.check(stop)?;
        let rec = recordings.open(&format!("drive {name}"), variants, &LAYOUT)?;
        for (k, f) in trial.iter().enumerate() {
            rec.set_time_sequence("frame_index", k as i64);
            rec.set_duration_secs("timestamp", k as f64 / fps.max(1e-9));
            log_frame(&rec, &f.png, f.maps.iter().zip(variants))?;
            rec.log(
                entity::POLICY_MEAN,
                &rerun::Scalars::new(f.action.map(f64::from)),
            )?;
            rec.log(drive_entity::TO_LINE, &rerun::Scalars::single(f.to_line))?;
            rec.log(drive_entity::LATERAL, &rerun::Scalars::single(f.lateral))?;
            match f.sign_box {
                Some([x0, y0, x1, y1]) => rec.log(
                    drive_entity::SIGN,
                    &rerun::Boxes2D::from_mins_and_sizes([(x0, y0)], [(x1 - x0, y1 - y0)])
                        .with_labels(["stop sign"])
                        .with_draw_order(2.0),
                )?,
                None => rec.log(drive_entity::SIGN, &rerun::Clear::flat())?,
            }
        }
        rec.flush_blocking()?;
        frames += trial.len();
    }
    Ok(DriveLogSummary {
        recordings: trials.len(),
        frames,
        saved: recordings.finish()?,
    })
}
