//! `qbc demo`: runs [`qbc::demo`] and prints its table.

use std::io::Write;

use qbc::demo::{DemoOptions, Scale, run as demo};

use crate::cli::DemoArgs;
use crate::commands::output::{Bar, Outcome, print_json, stop_on_ctrl_c};

pub fn run(a: &DemoArgs) -> anyhow::Result<Outcome> {
    let o = DemoOptions {
        out: a.out.clone(),
        scale: match (a.quick, a.paper) {
            (true, _) => Scale::Quick,
            (_, true) => Scale::Paper,
            _ => Scale::Default,
        },
    };
    let r = demo(&o, &Bar::new(a.json), stop_on_ctrl_c()?)?;
    if a.json {
        print_json(&r)?;
        return Ok(Outcome::Success);
    }
    let mut w = std::io::stdout().lock();
    let kinds: Vec<String> = r
        .plan
        .bad
        .iter()
        .map(|(k, n)| format!("{n} {}", k.name()))
        .collect();
    writeln!(
        w,
        "{} simulated drives ({} of them bad: {}), {} frames; clean episodes {:?} held out; \
         bad episodes {:?}",
        r.logs.len(),
        r.bad_episodes.len(),
        kinds.join(", "),
        r.dataset.frames,
        r.held_out,
        r.bad_episodes
    )?;
    writeln!(
        w,
        "q = 1 and q = 0.8, seeds {:?}, {} epochs each; every policy driven from {} starts\n",
        r.plan.seeds,
        r.plan.epochs,
        r.plan.patterns.len()
    )?;
    writeln!(w, "{}", r.table)?;
    for q in &r.results {
        for s in &q.seeds {
            writeln!(
                w,
                "q = {} seed {}: episodes lowest first {:?}; report {}/{}",
                q.q,
                s.seed,
                s.ranking,
                s.scores,
                qbc_curate::REPORT_HTML
            )?;
        }
    }
    writeln!(
        w,
        "Rerun: {} (open with `rerun {}`); table in {}; {:.0} s",
        r.rrd,
        r.rrd,
        o.out.join("demo.md").display(),
        r.seconds
    )?;
    Ok(Outcome::Success)
}
