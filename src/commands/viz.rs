//! `qbc viz DATASET [--model RUN] [--scores DIR] (--save F.rrd | --connect [URL] | --spawn)`.

use std::io::Write;

use qbc_viz::attention::Variant;
use qbc_viz::timeline::{Curation, VizOptions, log_dataset};

use crate::cli::{AttentionArg, VizArgs};
use crate::commands::output::{Bar, Outcome, print_json, stop_on_ctrl_c};

pub fn run(a: &VizArgs) -> anyhow::Result<Outcome> {
    let ds = qbc_schemas::Dataset::open(&a.dataset)?;
    let run = a.model.as_deref().map(qbc_train::Run::open).transpose()?;
    let curation = a
        .scores
        .as_deref()
        .map(|dir| Curation::read(dir, &ds))
        .transpose()?;
    let sink = a
        .sink
        .sink()
        .ok_or_else(|| anyhow::anyhow!("qbc viz needs --save, --connect or --spawn"))?;
    let o = VizOptions {
        episodes: a.episodes.clone(),
        attention: match a.attention {
            AttentionArg::None => Vec::new(),
            AttentionArg::Original => vec![Variant::Original],
            AttentionArg::Modified => vec![Variant::Modified],
            AttentionArg::All => Variant::ALL.to_vec(),
        },
        batch_size: a.batch_size,
    };
    let s = log_dataset(
        &ds,
        run.as_ref(),
        curation.as_ref(),
        &o,
        &sink,
        &Bar::new(a.json),
        stop_on_ctrl_c()?,
    )?;
    if a.json {
        print_json(&s)?;
        return Ok(Outcome::Success);
    }
    let mut w = std::io::stdout().lock();
    writeln!(
        w,
        "{} recordings (one per episode), {} frames, {} attention maps",
        s.recordings, s.frames, s.attention_maps
    )?;
    if let Some((path, bytes)) = &s.saved {
        writeln!(
            w,
            "wrote {path} ({:.1} MiB); open it with `rerun {path}`",
            *bytes as f64 / (1u64 << 20) as f64
        )?;
    }
    Ok(Outcome::Success)
}
