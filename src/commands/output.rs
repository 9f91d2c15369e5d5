//! What every command shares: the outcome, JSON output, the progress bar, Ctrl-C, time
//! formatting.

use std::sync::atomic::{AtomicBool, Ordering};

use indicatif::{ProgressBar, ProgressStyle};

/// How a command ended, for the exit code.
pub enum Outcome {
    /// Everything worked.
    Success,
    /// Some inputs failed, the rest were processed.
    Partial,
}

/// Prints `value` as pretty JSON on stdout.
pub fn print_json(value: &impl serde::Serialize) -> anyhow::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    serde_json::to_writer_pretty(&mut out, value)?;
    writeln!(out)?;
    Ok(())
}

/// The stages' progress as a bar on stderr (hidden with `quiet`, e.g. under `--json`); the
/// outcome line of a finished piece (an epoch's metrics) is printed above it.
pub struct Bar {
    bar: ProgressBar,
    /// The running piece's name, which a [`Progress::status`] line follows.
    ///
    /// [`Progress::status`]: qbc_schemas::Progress::status
    what: std::sync::Mutex<String>,
}

impl Bar {
    /// A bar, hidden when `quiet`.
    pub fn new(quiet: bool) -> Bar {
        let bar = match quiet {
            true => ProgressBar::hidden(),
            false => ProgressBar::new(0),
        };
        // Elapsed time moves on while a long piece (one big log) has not advanced.
        bar.enable_steady_tick(std::time::Duration::from_millis(200));
        Bar {
            bar,
            what: Default::default(),
        }
    }
}

impl qbc_schemas::Progress for Bar {
    fn start(&self, what: &str, total: u64, unit: &'static str) {
        let template = format!(
            "{{spinner}} {{msg}} [{{bar:30}}] {{pos}}/{{len}} {unit} {{elapsed_precise}} (eta {{eta}})"
        );
        if let Ok(style) = ProgressStyle::with_template(&template) {
            self.bar.set_style(style);
        }
        self.bar.reset();
        self.bar.set_length(total);
        self.bar.set_message(what.to_string());
        if let Ok(mut w) = self.what.lock() {
            *w = what.to_string();
        }
    }

    fn grow(&self, n: u64) {
        self.bar.inc_length(n);
    }

    fn advance(&self, n: u64) {
        self.bar.inc(n);
    }

    fn status(&self, doing: &str) {
        if let Ok(what) = self.what.lock() {
            self.bar.set_message(format!("{what}: {doing}"));
        }
    }

    fn finish(&self, outcome: &str) {
        if !outcome.is_empty() {
            self.bar.println(outcome);
        }
    }
}

impl Drop for Bar {
    fn drop(&mut self) {
        self.bar.finish_and_clear();
    }
}

/// Set by Ctrl-C: training stops after the current step and keeps its last complete epoch;
/// closed-loop driving stops at its next camera frame, `qbc sim` before its next drive, a
/// Rerun recording before its next batch or trial (nothing of theirs is written).
static STOP: AtomicBool = AtomicBool::new(false);

/// Installs the Ctrl-C handler; a second Ctrl-C exits at once. Checkpoints are replaced
/// atomically, so even that loses no complete epoch; but the temporary files and folders being
/// written (`*.rrd.tmp-*`, `.qbc-sim-*`) stay.
pub fn stop_on_ctrl_c() -> anyhow::Result<&'static AtomicBool> {
    ctrlc::set_handler(|| {
        if STOP.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
    })?;
    Ok(&STOP)
}

/// Formats log-time nanoseconds as seconds.
pub fn secs(ns: i64) -> String {
    format!("{:.3}", ns as f64 / 1e9)
}
