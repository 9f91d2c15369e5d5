//! A closed-loop trial's frames: the contract between `sim`, which drives a policy on the
//! simulated course and records what it saw (`qbc drive --save`), and `viz`, which logs them on
//! the Rerun timelines. Neither depends on the other (DESIGN §2).

use crate::Map;

/// One camera frame of a trial.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveFrame {
    /// The frame as the policy saw it (PNG).
    pub png: Vec<u8>,
    /// The policy's mean action, which drove the chair.
    pub action: [f32; 2],
    /// Attention maps, one per variant logged.
    pub maps: Vec<Map>,
    /// The stop sign's box in the frame's pixels `[x0, y0, x1, y1]`.
    pub sign_box: Option<[f32; 4]>,
    /// Distance to the stop line along the route (m).
    pub to_line: f64,
    /// Lateral offset from the centre line (m).
    pub lateral: f64,
}
