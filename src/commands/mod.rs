//! One file per command: turn arguments into stage options, call the stage, print.

mod curate;
mod demo;
mod drive;
mod info;
mod ingest;
mod inspect;
mod output;
mod predict;
mod sim;
mod train;
mod viz;

pub use output::Outcome;

use crate::cli::{Cli, Command};

/// Runs the command.
pub fn dispatch(cli: Cli) -> anyhow::Result<Outcome> {
    match cli.command {
        Command::Demo(a) => demo::run(&a),
        Command::Inspect(a) => inspect::run(&a),
        Command::Ingest(a) => ingest::run(&a),
        Command::Info(a) => info::run(&a),
        Command::Train(a) => train::run(&a),
        Command::Sweep(a) => train::sweep(&a),
        Command::Predict(a) => predict::run(&a),
        Command::Score(a) => curate::score(&a),
        Command::Export(a) => curate::export(&a),
        Command::Viz(a) => viz::run(&a),
        Command::Sim(a) => sim::run(&a),
        Command::Drive(a) => drive::run(&a),
    }
}
