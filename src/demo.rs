//! `qbc demo`: the paper's experiment on a laptop. Simulate a personal dataset on the corridor
//! course with a few bad drives, ingest it, train ordinary BC (q = 1) and q-BC (q = 0.8) on the
//! same split with several seeds, score every run against the simulator's truth, write the
//! curation report and `demo.rrd`, drive every policy in closed loop from every start, and put
//! it all in one table side by side.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use serde::Serialize;

use qbc_curate::truth::{Agreement, Counts, DatasetTruth, agreement};
use qbc_schemas::truth::DriveKind;
use qbc_schemas::{Dataset, DatasetSummary, Progress, Silent};
use qbc_sim::closed_loop::{DriveOptions, DriveSummary, drive_policy};
use qbc_sim::course::Pattern;
use qbc_sim::record::{SimLog, SimOptions, write_logs};

/// The file that marks a folder as the demo's own: only such a folder is ever cleared.
const MARKER: &str = ".qbc-demo";

/// How big a demo to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Scale {
    /// A smoke run of under a minute (the CI test's).
    Quick,
    /// The default: a few minutes on two cores.
    Default,
    /// The paper's scale: about 21 000 frames, its optimiser settings, 100 epochs.
    Paper,
}

/// What to run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DemoOptions {
    /// Output folder: logs, dataset, runs, scores, `demo.rrd`, `demo.md`.
    pub out: PathBuf,
    /// How big.
    pub scale: Scale,
}

impl Default for DemoOptions {
    fn default() -> Self {
        DemoOptions {
            out: "qbc-demo".into(),
            scale: Scale::Default,
        }
    }
}

/// The settings of one scale.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Plan {
    /// Drives simulated.
    pub drives: usize,
    /// Wrong operations among them.
    pub bad: Vec<(DriveKind, usize)>,
    /// Clean drives held out for the test NLL.
    pub held_out: usize,
    /// Training seeds per q.
    pub seeds: Vec<u64>,
    /// Epochs per run.
    pub epochs: usize,
    /// Adam's learning rate.
    pub lr: f64,
    /// Batch size.
    pub batch_size: usize,
    /// Start patterns of the simulated drives and of the closed-loop trials.
    pub patterns: Vec<String>,
}

impl Plan {
    /// The plan of `scale`.
    pub fn of(scale: Scale) -> Plan {
        let all: Vec<String> = Pattern::all().iter().map(Pattern::name).collect();
        match scale {
            Scale::Quick => Plan {
                drives: 8,
                bad: vec![(DriveKind::Zigzag, 1), (DriveKind::NoStop, 1)],
                held_out: 1,
                seeds: vec![0],
                epochs: 6,
                lr: 3e-4,
                batch_size: 32,
                patterns: vec!["ccw-1".into(), "cw-2".into()],
            },
            // Six drives from each start, a quarter of them bad (the paper scale's share), and
            // a few gentle epochs, to stay within minutes on 2 cores (287-435 s measured, README).
            Scale::Default => Plan {
                drives: 48,
                bad: vec![(DriveKind::Zigzag, 3), (DriveKind::NoStop, 9)],
                held_out: 4,
                seeds: vec![0, 1, 2],
                epochs: 4,
                lr: 1e-4,
                batch_size: 64,
                patterns: all,
            },
            Scale::Paper => Plan {
                drives: 72,
                bad: vec![(DriveKind::Zigzag, 6), (DriveKind::NoStop, 12)],
                held_out: 6,
                seeds: vec![0, 1, 2],
                epochs: 100,
                lr: 1e-5,
                batch_size: 512,
                patterns: all,
            },
        }
    }
}

/// One trained policy and what became of it.
#[derive(Debug, Clone, Serialize)]
pub struct SeedResult {
    /// The training seed.
    pub seed: u64,
    /// Its run folder.
    pub run: String,
    /// Its scores folder (with `report.html`).
    pub scores: String,
    /// Held-out NLL of the clean held-out drives after the last epoch.
    pub test_nll: Option<f64>,
    /// The training episodes, lowest mean logp first.
    pub ranking: Vec<i64>,
    /// Flags against the truth, over the training episodes.
    pub agreement: Agreement,
    /// Closed-loop driving.
    pub drive: DriveSummary,
}

/// Every run of one q.
#[derive(Debug, Clone, Serialize)]
pub struct QResult {
    /// Tsallis q.
    pub q: f64,
    /// One per seed.
    pub seeds: Vec<SeedResult>,
}

/// Everything the demo did.
#[derive(Debug, Clone, Serialize)]
pub struct DemoReport {
    /// The scale's settings.
    pub plan: Plan,
    /// The simulated logs.
    pub logs: Vec<SimLog>,
    /// The ingest.
    pub ingest: qbc_ingest::IngestReport,
    /// The dataset written.
    pub dataset: DatasetSummary,
    /// Episodes of the injected bad drives.
    pub bad_episodes: Vec<u64>,
    /// The clean episodes held out of training.
    pub held_out: Vec<u64>,
    /// q = 1 and q = 0.8.
    pub results: Vec<QResult>,
    /// The Rerun recording of q = 0.8's first seed.
    pub rrd: String,
    /// The table, as Markdown (also `demo.md`).
    pub table: String,
    /// Wall time (s).
    pub seconds: f64,
}

/// Makes `out` the demo's folder: creates it with its marker, or clears a previous demo's
/// parts; a folder that has other content and no marker is refused, never deleted.
fn prepare(out: &Path) -> anyhow::Result<()> {
    if out.exists() && !out.join(MARKER).exists() {
        let empty = std::fs::read_dir(out)
            .with_context(|| format!("reading {}", out.display()))?
            .next()
            .is_none();
        if !empty {
            anyhow::bail!(
                "{} exists and is not a qbc demo folder (no {MARKER}): choose another --out",
                out.display()
            );
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::write(
        out.join(MARKER),
        "made by qbc demo; removing this folder is safe\n",
    )
    .with_context(|| format!("marking {}", out.display()))?;
    for part in ["logs", "dataset", "runs", "scores"] {
        let path = out.join(part);
        if path.exists() {
            std::fs::remove_dir_all(&path)
                .with_context(|| format!("removing the previous {}", path.display()))?;
        }
    }
    Ok(())
}

/// The demo was stopped by Ctrl-C at the stage named; run again, it starts over.
#[derive(Debug, thiserror::Error)]
#[error("interrupted (Ctrl-C) {0}; run again, the demo starts over")]
pub struct Interrupted(String);

/// Runs the demo into `o.out`. `stop` (Ctrl-C) ends it between stages with [`Interrupted`],
/// or inside one (training, a closed-loop drive, the simulation, the recording) with that
/// stage's interrupt error.
pub fn run(
    o: &DemoOptions,
    progress: &dyn Progress,
    stop: &AtomicBool,
) -> anyhow::Result<DemoReport> {
    let started = std::time::Instant::now();
    let plan = Plan::of(o.scale);
    prepare(&o.out)?;
    let interrupted = |before: &str| -> anyhow::Result<()> {
        match stop.load(Ordering::Relaxed) {
            true => Err(Interrupted(format!("before {before}")).into()),
            false => Ok(()),
        }
    };
    let patterns: Vec<Pattern> = (plan.patterns.iter())
        .map(|p| Pattern::parse(p).ok_or_else(|| anyhow::anyhow!("no start pattern {p:?}")))
        .collect::<anyhow::Result<_>>()?;
    let sim = SimOptions {
        drives: plan.drives,
        bad: plan.bad.clone(),
        patterns: patterns.clone(),
        ..SimOptions::default()
    };
    let logs_dir = o.out.join("logs");
    let logs = write_logs(&logs_dir, &sim, progress, stop)?;
    let dataset = o.out.join("dataset");
    let ingest = qbc_ingest::run(
        std::slice::from_ref(&logs_dir),
        &dataset,
        &qbc_ingest::IngestOptions::default(),
        progress,
    )?;
    if ingest.failed() > 0 {
        anyhow::bail!("ingest of the simulated logs failed: {:?}", ingest.logs);
    }
    let ds = Dataset::open(&dataset)?;
    ds.validate()?;
    let truth = DatasetTruth::beside_sources(&ds)?;
    let bad_episodes: Vec<u64> = (0..truth.episodes.len() as u64)
        .filter(|e| truth.episodes[*e as usize] != DriveKind::Clean)
        .collect();
    // The same clean drives are held out of every run: the test NLL measures how well each q
    // imitates the clean driver.
    let mut clean: Vec<u64> = (0..truth.episodes.len() as u64)
        .filter(|e| !bad_episodes.contains(e))
        .collect();
    clean.shuffle(&mut rand::rngs::StdRng::seed_from_u64(sim.seed));
    let mut held_out: Vec<u64> = clean.into_iter().take(plan.held_out).collect();
    held_out.sort_unstable();
    let trained_on: Vec<u64> = (0..truth.episodes.len() as u64)
        .filter(|e| !held_out.contains(e))
        .collect();
    let scoring = qbc_curate::ScoreOptions::default();
    // Which frames contradict the other drives depends on the dataset alone: once for all runs.
    let contradiction = qbc_curate::neighbour_contradictions(&ds, &scoring, progress)?;
    let mut results = Vec::new();
    for q in [1.0, 0.8] {
        let mut seeds = Vec::new();
        for &seed in &plan.seeds {
            let name = format!("q{q:.1}-seed{seed}");
            let run_dir = o.out.join("runs").join(&name);
            interrupted(&format!("training {name}"))?;
            let options = qbc_train::TrainOptions {
                q,
                lr: plan.lr,
                batch_size: plan.batch_size,
                epochs: plan.epochs,
                seed,
                test_episodes: Some(held_out.clone()),
                max_memory: 8 << 30,
                provenance: crate::provenance(),
                ..qbc_train::TrainOptions::default()
            };
            let trained = qbc_train::train(&ds, &run_dir, &options, progress, &Silent, stop)
                .map_err(|e| match e {
                    // The demo starts over: the run's `--resume` is no advice here.
                    qbc_train::Error::Interrupted { .. } => {
                        Interrupted(format!("while training {name}")).into()
                    }
                    e => anyhow::Error::from(e),
                })?;
            let run = qbc_train::Run::open(&run_dir)?;
            let mut scores = qbc_curate::score_with(&ds, &run, &scoring, &contradiction, progress)?;
            // Judged over the drives trained on, as the table; the report shows the same.
            let against_truth = agreement(&scores, &ds, &truth, &trained_on)?;
            scores.summary.truth = Some(against_truth);
            let scores_dir = o.out.join("scores").join(&name);
            qbc_curate::write_scores(&scores_dir, &scores, &ds, Some(&run.policy))?;
            interrupted(&format!("driving {name}"))?;
            let drive = drive_policy(
                &run,
                &DriveOptions {
                    patterns: patterns.clone(),
                    course_seed: sim.seed,
                    ..DriveOptions::default()
                },
                progress,
                stop,
            )?;
            seeds.push(SeedResult {
                seed,
                run: run_dir.display().to_string(),
                scores: scores_dir.display().to_string(),
                test_nll: trained.metrics.last().and_then(|m| m.test_nll),
                ranking: (scores.summary.ranking.iter().copied())
                    .filter(|e| !held_out.contains(&(*e as u64)))
                    .collect(),
                agreement: against_truth,
                drive,
            });
        }
        results.push(QResult { q, seeds });
    }
    let rrd = o.out.join("demo.rrd");
    // A Ctrl-C during the last drive ends the demo here, not after the whole recording.
    interrupted("the recording")?;
    let first =
        (results.last().and_then(|r| r.seeds.first())).context("the plan trained no q-BC run")?;
    let run = qbc_train::Run::open(Path::new(&first.run))?;
    let curation = qbc_viz::timeline::Curation::read(Path::new(&first.scores), &ds)?;
    qbc_viz::timeline::log_dataset(
        &ds,
        Some(&run),
        Some(&curation),
        &qbc_viz::timeline::VizOptions::default(),
        &qbc_viz::timeline::Sink::Save(rrd.clone()),
        progress,
        stop,
    )?;
    // A Ctrl-C after the recording's last batch: the recording is complete, the table is not
    // written.
    interrupted("the table (demo.rrd is complete)")?;
    let table = table(&results, &plan);
    qbc_schemas::write_atomic(&o.out.join("demo.md"), table.as_bytes())?;
    Ok(DemoReport {
        plan,
        logs,
        ingest,
        dataset: ds.summary()?,
        bad_episodes,
        held_out,
        results,
        rrd: rrd.display().to_string(),
        table,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// The mean of the values present and each seed's, e.g. `0.81 (0.75, 0.90, 0.78)`.
fn per_seed(values: &[Option<f64>], digits: usize) -> String {
    let shown: Vec<String> = values
        .iter()
        .map(|v| v.map_or("-".into(), |v| format!("{v:.digits$}")))
        .collect();
    let present: Vec<f64> = values.iter().flatten().copied().collect();
    let mean = match present.is_empty() {
        true => "-".to_string(),
        false => format!(
            "{:.digits$}",
            present.iter().sum::<f64>() / present.len() as f64
        ),
    };
    match values.len() {
        1 => mean,
        _ => format!("{mean} ({})", shown.join(", ")),
    }
}

/// Totals over seeds, e.g. `13/16 (8, 5)`.
fn counted(values: &[usize], out_of: usize) -> String {
    let total: usize = values.iter().sum();
    let each: Vec<String> = values.iter().map(|v| v.to_string()).collect();
    match values.len() {
        1 => format!("{total}/{out_of}"),
        _ => format!("{total}/{} ({})", out_of * values.len(), each.join(", ")),
    }
}

/// The side-by-side table of q = 1 and q = 0.8 (mean over seeds, each seed in brackets).
pub fn table(results: &[QResult], plan: &Plan) -> String {
    type Row = (&'static str, Box<dyn Fn(&QResult) -> String>);
    let values = |f: fn(&SeedResult) -> Option<f64>, d: usize| {
        move |r: &QResult| per_seed(&r.seeds.iter().map(f).collect::<Vec<_>>(), d)
    };
    let pr = |f: fn(&Agreement) -> Counts| {
        move |r: &QResult| {
            let p: Vec<_> = r
                .seeds
                .iter()
                .map(|s| f(&s.agreement).precision())
                .collect();
            let rc: Vec<_> = r.seeds.iter().map(|s| f(&s.agreement).recall()).collect();
            format!("{} / {}", per_seed(&p, 2), per_seed(&rc, 2))
        }
    };
    let n = plan.patterns.len();
    let trials = |f: fn(&DriveSummary) -> usize| {
        move |r: &QResult| counted(&r.seeds.iter().map(|s| f(&s.drive)).collect::<Vec<_>>(), n)
    };
    let rows: Vec<Row> = vec![
        (
            "held-out NLL, clean drives (lower is better)",
            Box::new(values(|s| s.test_nll, 2)),
        ),
        (
            "bad drives flagged: precision / recall",
            Box::new(pr(|a| a.episodes)),
        ),
        (
            "bad frames flagged: precision / recall",
            Box::new(pr(|a| a.frames)),
        ),
        (
            "closed loop: stopped on the line",
            Box::new(trials(|d| d.successes)),
        ),
        (
            "closed loop: crossed the line",
            Box::new(trials(|d| d.crossed)),
        ),
        (
            "closed loop: turned back",
            Box::new(trials(|d| d.turned_back)),
        ),
        (
            "closed loop: mean stop error (m)",
            Box::new(values(|s| s.drive.mean_abs_stop_error, 2)),
        ),
        (
            "closed loop: wall contacts",
            Box::new(|r: &QResult| {
                let c: Vec<usize> = r.seeds.iter().map(|s| s.drive.contacts as usize).collect();
                let each: Vec<String> = c.iter().map(|v| v.to_string()).collect();
                format!("{} ({})", c.iter().sum::<usize>(), each.join(", "))
            }),
        ),
        (
            "closed loop: lateral RMS from the centre line (m)",
            Box::new(values(|s| Some(s.drive.lateral_rms), 3)),
        ),
        (
            // The bars escaped: the name sits in a Markdown table.
            "closed loop: steering jitter (mean \\|Δturn\\|)",
            Box::new(values(|s| Some(s.drive.jitter), 3)),
        ),
        (
            "attention on the sign: original VBP",
            Box::new(values(|s| s.drive.attention_on_sign.map(|a| a.original), 3)),
        ),
        (
            "attention on the sign: modified VBP",
            Box::new(values(|s| s.drive.attention_on_sign.map(|a| a.modified), 3)),
        ),
    ];
    let mut md = String::from("| | q = 1 (BC) | q = 0.8 (q-BC) |\n|---|---|---|\n");
    for (name, cell) in rows {
        let cells: Vec<String> = results.iter().map(&cell).collect();
        md.push_str(&format!("| {name} | {} |\n", cells.join(" | ")));
    }
    md
}
