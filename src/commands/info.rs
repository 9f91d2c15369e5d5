//! `qbc info DATASET`.

use std::collections::BTreeMap;
use std::io::Write;

use anyhow::Context;
use serde::Serialize;

use qbc_schemas::{Dataset, layout::col, stats::FeatureStats};

use crate::cli::InfoArgs;
use crate::commands::{Outcome, print_json};

/// What `qbc info` reports.
#[derive(Serialize)]
pub struct Summary {
    pub root: String,
    pub fps: u32,
    pub episodes: u64,
    pub frames: u64,
    pub image_size: Option<(u32, u32)>,
    pub tasks: Vec<String>,
    /// Source file -> episodes from it.
    pub sources: BTreeMap<String, u64>,
    /// Episode lengths.
    pub lengths: Vec<u64>,
    pub action: Option<FeatureStats>,
}

/// Opens, validates and summarises a dataset.
pub fn summarise(root: &std::path::Path) -> anyhow::Result<Summary> {
    let ds = Dataset::open(root)
        .with_context(|| format!("{} is not a valid dataset", root.display()))?;
    ds.validate()?;
    let mut sources = BTreeMap::new();
    for s in &ds.sources {
        *sources.entry(s.file.clone()).or_default() += 1;
    }
    Ok(Summary {
        root: root.display().to_string(),
        fps: ds.info.fps,
        episodes: ds.info.total_episodes,
        frames: ds.info.total_frames,
        image_size: ds.info.image_size(),
        tasks: ds.tasks.clone(),
        sources,
        lengths: ds.episodes.iter().map(|e| e.length).collect(),
        action: ds.stats()?.remove(col::ACTION),
    })
}

pub fn run(a: &InfoArgs) -> anyhow::Result<Outcome> {
    let s = summarise(&a.dataset)?;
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
