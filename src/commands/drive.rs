//! `qbc drive --model RUN [--patterns all] [--seed S] [--save F.rrd]`.

use std::io::Write;

use qbc_ingest::JpegDecode;
use qbc_sim::closed_loop::{DriveOptions, VARIANTS, dataset_decode, drive_policy};
use qbc_sim::course::Pattern;
use qbc_sim::record::CAMERA_HZ;

use crate::cli::DriveArgs;
use crate::commands::output::{Bar, Outcome, print_json, stop_on_ctrl_c};

pub fn run(a: &DriveArgs) -> anyhow::Result<Outcome> {
    let patterns = if a.patterns.iter().any(|p| p == "all") {
        Pattern::all()
    } else {
        a.patterns
            .iter()
            .map(|p| {
                Pattern::parse(p).ok_or_else(|| {
                    anyhow::anyhow!("--patterns: no pattern {p:?} (ccw-0 … cw-3, all)")
                })
            })
            .collect::<anyhow::Result<_>>()?
    };
    let run = qbc_train::Run::open(&a.model)?;
    let o = DriveOptions {
        patterns,
        course_seed: a.seed,
        attention: !a.no_attention,
        record: a.save.is_some(),
        jpeg_decode: if a.full_jpeg_decode {
            JpegDecode::Full
        } else {
            dataset_decode(&run).unwrap_or_default()
        },
        ..DriveOptions::default()
    };
    let stop = stop_on_ctrl_c()?;
    let s = drive_policy(&run, &o, &Bar::new(a.json), stop)?;
    let saved = match &a.save {
        Some(path) => {
            qbc_viz::drive::log_trials(
                &s.recordings,
                &VARIANTS,
                f64::from(CAMERA_HZ),
                &qbc_viz::timeline::Sink::Save(path.clone()),
                stop,
            )?
            .saved
        }
        None => None,
    };
    if a.json {
        print_json(&s)?;
        return Ok(Outcome::Success);
    }
    let mut w = std::io::stdout().lock();
    writeln!(
        w,
        "| start | result | stop error (m) | contacts | lateral RMS (m) | jitter | sign attention original / modified |"
    )?;
    writeln!(w, "|---|---|---|---|---|---|---|")?;
    for t in &s.trials {
        let result = match (t.success, t.crossed, t.turned_back) {
            (true, ..) => "stopped on the line",
            (false, true, _) => "crossed the line",
            (false, false, true) => "turned back",
            (false, false, false) => "stopped short",
        };
        writeln!(
            w,
            "| {} | {result} | {} | {} | {:.3} | {:.3} | {} |",
            t.pattern,
            t.stop_error.map_or("-".into(), |e| format!("{e:+.2}")),
            t.contacts,
            t.lateral_rms,
            t.jitter,
            t.attention_on_sign.map_or("-".into(), |a| format!(
                "{:.2} / {:.2}",
                a.original, a.modified
            )),
        )?;
    }
    writeln!(
        w,
        "{}: {} of {} stopped on the line, {} crossed, {} turned back, {} wall contacts",
        s.run,
        s.successes,
        s.trials.len(),
        s.crossed,
        s.turned_back,
        s.contacts
    )?;
    if let Some((path, bytes)) = saved {
        writeln!(
            w,
            "wrote {path} ({:.1} MiB); open it with `rerun {path}`",
            bytes as f64 / (1u64 << 20) as f64
        )?;
    }
    Ok(Outcome::Success)
}
