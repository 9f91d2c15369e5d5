//! `qbc`: the command-line front of the qbc stages. It only parses arguments, calls a stage
//! and prints; exit codes: 0 success, 1 error, 3 some inputs failed while the rest succeeded,
//! 130 stopped by Ctrl-C (training keeps its last complete epoch; closed-loop driving,
//! simulating and recordings being saved write nothing).

#![forbid(unsafe_code)]

mod cli;
mod commands;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = cli::Cli::parse();
    match commands::dispatch(cli) {
        Ok(commands::Outcome::Success) => ExitCode::SUCCESS,
        Ok(commands::Outcome::Partial) => ExitCode::from(3),
        Err(e) if is_interrupt(&e) => {
            eprintln!("qbc: {e:#}");
            ExitCode::from(130)
        }
        Err(e) => {
            // A closed pipe (`qbc inspect x | head`) is not an error.
            if e.chain().any(|c| {
                c.downcast_ref::<std::io::Error>()
                    .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
            }) {
                return ExitCode::SUCCESS;
            }
            eprintln!("qbc: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Whether training, simulating, closed-loop driving or logging to Rerun was stopped by
/// Ctrl-C (exit 130, as shells report SIGINT).
fn is_interrupt(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        matches!(
            c.downcast_ref::<qbc_train::Error>(),
            Some(qbc_train::Error::Interrupted { .. })
        ) || matches!(
            c.downcast_ref::<qbc_sim::Error>(),
            Some(qbc_sim::Error::Interrupted(_))
        ) || matches!(
            c.downcast_ref::<qbc_viz::Error>(),
            Some(qbc_viz::Error::Interrupted(_))
        ) || c.downcast_ref::<qbc::demo::Interrupted>().is_some()
    })
}
