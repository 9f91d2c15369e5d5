//! `qbc predict DATASET --model RUN -o FILE.parquet`.

use std::io::Write;

use serde::Serialize;

use crate::cli::PredictArgs;
use crate::commands::output::{Bar, Outcome, print_json};

/// What `qbc predict --json` prints.
#[derive(Serialize)]
struct Summary {
    out: String,
    frames: usize,
    mean_logp: f64,
}

pub fn run(a: &PredictArgs) -> anyhow::Result<Outcome> {
    let ds = qbc_schemas::Dataset::open(&a.dataset)?;
    let run = qbc_train::Run::open(&a.model)?;
    let rows = qbc_train::predict(&ds, &run, a.batch_size, &Bar::new(a.json))?;
    qbc_schemas::write_predictions(&a.out, &rows)?;
    let s = Summary {
        out: a.out.display().to_string(),
        frames: rows.len(),
        mean_logp: rows.iter().map(|r| r.logp as f64).sum::<f64>() / rows.len().max(1) as f64,
    };
    if a.json {
        print_json(&s)?;
    } else {
        writeln!(
            std::io::stdout(),
            "{}: {} frames, mean logp {:.4}",
            s.out,
            s.frames,
            s.mean_logp
        )?;
    }
    Ok(Outcome::Success)
}
