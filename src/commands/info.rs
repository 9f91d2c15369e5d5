//! `qbc info DATASET`.

use std::io::Write;

use anyhow::Context;

use qbc_schemas::{Dataset, layout::col};

use crate::cli::InfoArgs;
use crate::commands::output::{Outcome, print_json};

pub fn run(a: &InfoArgs) -> anyhow::Result<Outcome> {
    let ds = Dataset::open(&a.dataset)
        .with_context(|| format!("{} is not a valid dataset", a.dataset.display()))?;
    ds.validate()?;
    let s = ds.summary()?;
    if a.json {
        print_json(&s)?;
        return Ok(Outcome::Success);
    }
    let mut w = std::io::stdout().lock();
    writeln!(w, "{}: valid LeRobot v3.0 dataset", s.root)?;
    writeln!(
        w,
        "  {} episodes, {} frames, {} fps, images {:?} (h, w)",
        s.episodes,
        s.frames,
        s.fps,
        s.image_size.unwrap_or_default()
    )?;
    let (min, max) = (
        s.lengths.iter().min().copied().unwrap_or(0),
        s.lengths.iter().max().copied().unwrap_or(0),
    );
    writeln!(
        w,
        "  episode length {min}..{max} frames ({:.1}..{:.1} s)",
        min as f64 / s.fps as f64,
        max as f64 / s.fps as f64
    )?;
    for t in &s.tasks {
        writeln!(w, "  task: {t}")?;
    }
    for (file, n) in &s.sources {
        writeln!(w, "  source {file}: {n} episodes")?;
    }
    if let Some(st) = &s.action {
        for (i, name) in col::ACTION_NAMES.iter().enumerate() {
            writeln!(
                w,
                "  action.{name:<8} mean {:+.3} std {:.3} min {:+.3} max {:+.3}",
                st.mean[i], st.std[i], st.min[i], st.max[i]
            )?;
        }
    }
    Ok(Outcome::Success)
}
