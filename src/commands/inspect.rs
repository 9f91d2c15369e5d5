//! `qbc inspect LOG...`.

use std::io::Write;

use anyhow::Context;

use crate::cli::InspectArgs;
use crate::commands::output::{Outcome, print_json, secs};

pub fn run(a: &InspectArgs) -> anyhow::Result<Outcome> {
    let o = qbc_ingest::IngestOptions::default()
        .image_topic(a.topics.image_topic.clone())
        .action_topic(a.topics.action_topic.clone());
    let mut reports = Vec::new();
    let mut failed = 0;
    for path in &a.logs {
        match qbc_ingest::inspect(path, &o) {
            Ok(r) => reports.push(r),
            Err(e) => {
                failed += 1;
                eprintln!("qbc: {e}");
            }
        }
    }
    if a.json {
        print_json(&reports)?;
    } else {
        let mut out = std::io::stdout().lock();
        for r in &reports {
            let formats: Vec<String> = r
                .formats
                .iter()
                .map(|f| format!("{f:?}").to_lowercase())
                .collect();
            writeln!(out, "{} ({})", r.file, formats.join(", "))?;
            if let Some((a, b)) = r.time_range_ns {
                writeln!(
                    out,
                    "  time      {} .. {} s ({:.2} s)",
                    secs(a),
                    secs(b),
                    b.saturating_sub(a) as f64 / 1e9
                )?;
            }
            for t in &r.topics {
                let mark = if t.supported { " " } else { "?" };
                writeln!(
                    out,
                    "  {mark} {:<45} {:<36} {:>7} msgs {:>8.2} Hz",
                    t.name, t.msg_type, t.count, t.rate_hz
                )?;
            }
            let show = |c: &Result<(String, String), String>| match c {
                Ok((t, why)) => format!("{t} ({why})"),
                Err(e) => format!("none: {e}"),
            };
            writeln!(out, "  image  -> {}", show(&r.image_topic))?;
            writeln!(out, "  action -> {}", show(&r.action_topic))?;
            for f in &r.faults {
                writeln!(
                    out,
                    "  warning: {}{}",
                    f.message,
                    f.offset
                        .map(|o| format!(" (offset {o})"))
                        .unwrap_or_default()
                )?;
            }
        }
    }
    if failed == a.logs.len() {
        return Err(anyhow::anyhow!("no log could be read"))
            .context(format!("{failed} of {} logs failed", a.logs.len()));
    }
    Ok(if failed > 0 {
        Outcome::Partial
    } else {
        Outcome::Success
    })
}
