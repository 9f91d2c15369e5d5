//! `qbc predict DATASET --model RUN -o FILE.parquet`.

use std::io::Write;

use crate::cli::PredictArgs;
use crate::commands::Outcome;

pub fn run(a: &PredictArgs) -> anyhow::Result<Outcome> {
    let bar = crate::commands::frames_bar(&a.dataset, "predicting", false)?;
    let rows = qbc_train::predict(&a.dataset, &a.model, a.batch_size, &|n| bar.inc(n))?;
    bar.finish_and_clear();
    qbc_schemas::write_predictions(&a.out, &rows)?;
    let mean_logp = rows.iter().map(|r| r.logp as f64).sum::<f64>() / rows.len().max(1) as f64;
    writeln!(
        std::io::stdout(),
        "{}: {} frames, mean logp {mean_logp:.4}",
        a.out.display(),
        rows.len()
    )?;
    Ok(Outcome::Success)
}
