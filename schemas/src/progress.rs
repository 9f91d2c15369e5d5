//! How a long stage tells its front end how far it is. Stages never print: the CLI turns these
//! calls into a progress bar, a library user into whatever it likes.

/// Hears about the progress of a stage: a piece of work starts with a known total, advances,
/// and finishes. One piece follows another (every epoch of training is a piece).
pub trait Progress: Sync {
    /// A piece of work named `what` of `total` units (`unit`: "logs", "frames", "steps") starts.
    fn start(&self, _what: &str, _total: u64, _unit: &'static str) {}
    /// The piece turned out `n` units larger (work found while doing it: the frames of a log
    /// once it is planned).
    fn grow(&self, _n: u64) {}
    /// `n` more units are done.
    fn advance(&self, _n: u64) {}
    /// What the piece is busy with while no unit moves (hashing a log, reading it before its
    /// frames are planned); pieces run in parallel may take turns.
    fn status(&self, _doing: &str) {}
    /// The piece is done; `outcome` is a line worth showing the user, or empty.
    fn finish(&self, _outcome: &str) {}
}

/// A [`Progress`] that ignores everything.
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

impl Progress for Silent {}
