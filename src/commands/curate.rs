//! `qbc score` and `qbc export`.

use std::io::Write;

use qbc_curate::truth::{DatasetTruth, agreement};

use crate::cli::{ExportArgs, ScoreArgs};
use crate::commands::output::{Bar, Outcome, print_json};

/// `qbc score`: the weights and flags of every frame, with the truth when given.
pub fn score(a: &ScoreArgs) -> anyhow::Result<Outcome> {
    let o = qbc_curate::ScoreOptions {
        q: a.q,
        batch_size: a.batch_size,
        flag_surprise: a.flag_surprise,
        neighbours: a.neighbours,
        neighbour_floor: a.neighbour_floor,
        flag_contradiction: a.flag_contradiction,
        skip_start_s: a.skip_start,
        merge_gap_s: a.merge_gap,
        min_segment_s: a.min_segment,
        flag_episode_z: a.flag_episode_z,
        thumbnails: a.thumbnails,
    };
    let ds = qbc_schemas::Dataset::open(&a.dataset)?;
    let run = qbc_train::Run::open(&a.model)?;
    // Read before the policy runs over every frame: a wrong path fails at once.
    let truth = (!a.truth.is_empty())
        .then(|| DatasetTruth::from_files(&ds, &a.truth))
        .transpose()?;
    let mut scores = qbc_curate::score(&ds, &run, &o, &Bar::new(a.json))?;
    if let Some(truth) = &truth {
        let every: Vec<u64> = (0..ds.episodes.len() as u64).collect();
        scores.summary.truth = Some(agreement(&scores, &ds, truth, &every)?);
    }
    qbc_curate::write_scores(&a.out, &scores, &ds, Some(&run.policy))?;
    let s = &scores.summary;
    if a.json {
        return print_json(s).map(|_| Outcome::Success);
    }
    let mut w = std::io::stdout().lock();
    writeln!(
        w,
        "{}: {} frames, {} episodes scored at q = {} (mean ρ {:.4})",
        a.out.display(),
        s.frames,
        s.episodes,
        s.q,
        s.mean_rho
    )?;
    let contradiction = if s.options.neighbours > 0 {
        format!(
            " or contradiction > {}; {} above the contradiction threshold",
            s.options.flag_contradiction, s.contradicting_frames
        )
    } else {
        String::new()
    };
    writeln!(
        w,
        "flagged: {} frames in {} segments ({} frames after the starts of surprise > {}{}); \
         episodes {:?}",
        s.flagged_frames,
        s.segments,
        s.surprising_frames,
        s.options.flag_surprise,
        contradiction,
        s.flagged_episodes
    )?;
    if let Some(t) = &s.truth {
        let pr = |c: &qbc_curate::truth::Counts| {
            let f = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.2}"));
            format!("precision {} recall {}", f(c.precision()), f(c.recall()))
        };
        writeln!(
            w,
            "against the truth: episodes {}; frames {}; segments {}",
            pr(&t.episodes),
            pr(&t.frames),
            pr(&t.segments)
        )?;
    }
    writeln!(w, "episodes, lowest mean logp first: {:?}", s.ranking)?;
    writeln!(
        w,
        "report: {}",
        a.out.join(qbc_curate::REPORT_HTML).display()
    )?;
    Ok(Outcome::Success)
}

/// `qbc export`: a new dataset without what the scores flagged.
pub fn export(a: &ExportArgs) -> anyhow::Result<Outcome> {
    let o = qbc_curate::ExportOptions {
        drop: a.drop.into(),
        min_frames: a.min_frames,
        weights: a.weights,
    };
    let ds = qbc_schemas::Dataset::open(&a.dataset)?;
    let s = qbc_curate::export(&ds, &a.scores, &a.out, &o)?;
    if a.json {
        return print_json(&s).map(|_| Outcome::Success);
    }
    writeln!(
        std::io::stdout(),
        "{}: {} of {} episodes, {} of {} frames kept; {} ranges removed (see meta/qbc/curation.json)",
        a.out.display(),
        s.episodes.after,
        s.episodes.before,
        s.frames.after,
        s.frames.before,
        s.removed.len()
    )?;
    Ok(Outcome::Success)
}
