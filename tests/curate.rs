//! Curation end to end: bad drives injected among clean ones are found by a q = 0.8 policy,
//! the report renders in a real browser, and the curated export is a valid dataset.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

use qbc_schemas::Dataset;
use qbc_schemas::curation::{read_samples, read_segments};
use qbc_sim::example::{DEMO_DRIVES, Drive, ExampleLog, ExampleOptions, write_example_with};

use crate::python::check_with_python;
use crate::util::{Dir, json, qbc, qbc_ok, text};

/// The demo's drives: two injected bad ones among four clean ones.
const DRIVES: [Drive; 6] = DEMO_DRIVES;

/// Generates the drives, ingests them at 5 fps and trains a small q = 0.8 policy on all of
/// them (no held-out episodes: curation scores the data the policy learned from).
fn scored_drives(tmp: &Dir) -> (ExampleLog, PathBuf, PathBuf) {
    let log = tmp.path("drives.mcap");
    let truth = write_example_with(&log, &DRIVES, ExampleOptions::default()).expect("log");
    let ds = tmp.path("ds");
    qbc_ok(&[&"ingest", &log, &"-o", &ds, &"--fps", &"5"]);
    let run = tmp.path("run");
    let train: [&dyn AsRef<std::ffi::OsStr>; 15] = [
        &"train",
        &ds,
        &"-o",
        &run,
        &"--q",
        &"0.8",
        &"--epochs",
        &"8",
        &"--lr",
        &"3e-4",
        &"--batch-size",
        &"32",
        &"--test-fraction",
        &"0",
        &"--json",
    ];
    qbc_ok(&train);
    (truth, ds, run)
}

#[test]
fn injected_bad_drives_rank_lowest_and_surprise_the_policy_where_they_go_wrong() {
    let tmp = Dir::new();
    let (truth, ds, run) = scored_drives(&tmp);
    let dataset = Dataset::open(&ds).expect("dataset");
    assert_eq!(
        dataset.episodes.len(),
        DRIVES.len(),
        "one episode per drive"
    );
    let scores = tmp.path("scores");
    let summary = json(&qbc_ok(&[
        &"score", &ds, &"--model", &run, &"-o", &scores, &"--json",
    ]));
    let ids = |key: &str| -> Vec<u64> {
        let list = summary[key].as_array();
        list.expect(key).iter().filter_map(|v| v.as_u64()).collect()
    };
    let ranking = ids("ranking");
    let bad: BTreeSet<u64> = DRIVES
        .iter()
        .enumerate()
        .filter(|(_, d)| **d != Drive::Clean)
        .map(|(i, _)| i as u64)
        .collect();
    let lowest: BTreeSet<u64> = ranking[..bad.len()].iter().copied().collect();
    assert_eq!(lowest, bad, "the injected drives rank lowest: {summary}");
    let flagged: BTreeSet<u64> = ids("flagged_episodes").into_iter().collect();
    assert!(
        !flagged.is_empty() && flagged.is_subset(&bad),
        "flagged episodes {flagged:?}, injected {bad:?}"
    );

    // The zigzag's wrong part surprises the policy and little of the clean drives is flagged.
    // The no-stop drive is only checked by its rank above: its wrong part (driving on past the
    // stop line) shows a sign larger than any clean frame does, so no clean drive contradicts
    // it and how much of it a short training flags varies from run to run (the generator's
    // limit; the notes say more).
    let samples = read_samples(&scores.join("samples.parquet")).expect("samples");
    let segments = read_segments(&scores.join("segments.parquet")).expect("segments");
    assert!(!segments.is_empty());
    for (i, wrong) in truth.wrong.iter().enumerate() {
        let frames: Vec<_> = samples
            .iter()
            .filter(|s| s.episode_index == i as i64)
            .collect();
        let flagged_share = |pick: &dyn Fn(i64) -> bool| {
            let part: Vec<_> = frames.iter().filter(|s| pick(s.log_time_ns)).collect();
            part.iter().filter(|s| s.flagged).count() as f64 / part.len().max(1) as f64
        };
        match wrong {
            Some(_) if DRIVES[i] == Drive::NoStop => {}
            Some((from, to)) => {
                // The wrong part's frames surprise the policy more than any clean drive's and
                // more than a fitted frame (median ln 2): measured 1.08 against 0.67 at most
                // (2026-12-19). Whether they also cross `--flag-surprise` hangs on this short
                // training; the rule's precision and recall are measured on the simulator's
                // corridor (BENCHMARKS, and the quick demo's test).
                let median = |pick: &dyn Fn(&&qbc_schemas::curation::SampleScore) -> bool| {
                    let mut x: Vec<f32> = samples.iter().filter(pick).map(|s| s.surprise).collect();
                    x.sort_by(f32::total_cmp);
                    x.get(x.len() / 2).copied().unwrap_or(f32::NAN)
                };
                let inside = median(&|s| {
                    s.episode_index == i as i64 && (*from..=*to).contains(&s.log_time_ns)
                });
                let clean = (truth.wrong.iter().enumerate())
                    .filter(|(_, w)| w.is_none())
                    .map(|(j, _)| median(&|s| s.episode_index == j as i64))
                    .fold(f32::NEG_INFINITY, f32::max);
                assert!(
                    inside > clean.max(std::f32::consts::LN_2),
                    "drive {i}: the wrong part's median surprise {inside:.2}, the highest clean drive's {clean:.2}"
                );
            }
            None => {
                // Starts from rest are never flagged, and a moment of surprise alone does not
                // make a segment: bounded loosely over the whole drive, tightly over its
                // driving between its first and last 4 s.
                let share = flagged_share(&|_| true);
                assert!(share <= 0.3, "clean drive {i}: {share:.2} flagged");
                let (first, last) = (frames[0].log_time_ns, frames[frames.len() - 1].log_time_ns);
                let edge = 4_000_000_000;
                let driving = flagged_share(&|t| t > first + edge && t < last - edge);
                assert!(
                    driving <= 0.05,
                    "clean drive {i}: {driving:.2} of its driving flagged"
                );
            }
        }
    }

    // Every frame was compared with the other drives' nearest images; in a zigzag some
    // frames turn against all of them.
    let zigzag = DRIVES
        .iter()
        .position(|d| *d == Drive::Zigzag)
        .expect("a zigzag") as i64;
    let most = |e: i64| {
        (samples.iter().filter(|s| s.episode_index == e))
            .map(|s| s.contradiction)
            .fold(0.0, f32::max)
    };
    assert!(most(zigzag) > 1.0, "{}", most(zigzag));
    assert!(
        samples
            .iter()
            .all(|s| s.contradiction.is_finite() && s.contradiction >= 0.0)
    );
    // A floor of 0 would divide by the spread of neighbours that agree exactly.
    let refused = qbc(&[
        &"score",
        &ds,
        &"--model",
        &run,
        &"-o",
        &tmp.path("s0"),
        &"--neighbour-floor",
        &"0",
    ]);
    assert!(!refused.status.success());
    assert!(
        text(&refused.stderr).contains("--neighbour-floor"),
        "{refused:?}"
    );

    let html = scores.join("report.html");
    let md = std::fs::read_to_string(scores.join("report.md")).expect("report.md");
    assert!(
        md.contains("surprise") && md.contains("--flag-surprise") && md.contains("--skip-start"),
        "{md}"
    );
    assert!(
        md.contains("--flag-contradiction") && md.contains("mean contradiction"),
        "{md}"
    );
    assert!(scores.join("plots/episodes.png").is_file());
    // Each worst moment shows the frame and where the policy looked, original and modified.
    let thumbnails: Vec<String> = std::fs::read_dir(scores.join("thumbnails"))
        .expect("thumbnails")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    let count = |suffix: &str| thumbnails.iter().filter(|f| f.ends_with(suffix)).count();
    let frames = thumbnails.len() - count("-original.png") - count("-modified.png");
    assert!(frames > 0, "{thumbnails:?}");
    assert_eq!(count("-original.png"), frames, "{thumbnails:?}");
    assert_eq!(count("-modified.png"), frames, "{thumbnails:?}");
    assert!(md.contains("modified VisualBackProp"), "{md}");
    render_in_chromium(&html, &tmp.path("report.png"));

    // Export without the flagged segments, then without the flagged episodes.
    let clean = tmp.path("clean");
    let export = json(&qbc_ok(&[
        &"export",
        &ds,
        &"--scores",
        &scores,
        &"-o",
        &clean,
        &"--json",
    ]));
    let kept = Dataset::open(&clean).expect("exported dataset");
    kept.validate().expect("export passes the layout checks");
    // The recorded commands follow their frames into the export.
    let original = raw_actions(&dataset);
    for (frame, raw) in raw_actions(&kept) {
        assert_eq!(original.get(&frame), Some(&raw), "raw action of {frame:?}");
    }
    let flagged_frames = samples.iter().filter(|s| s.flagged).count() as u64;
    assert!(kept.info.total_frames <= dataset.info.total_frames - flagged_frames);
    assert_eq!(
        export["frames"]["after"].as_u64(),
        Some(kept.info.total_frames)
    );
    let curation: serde_json::Value = json(
        &std::fs::read_to_string(clean.join("meta/qbc/curation.json")).expect("curation.json"),
    );
    assert!(
        curation["removed"]
            .as_array()
            .is_some_and(|r| r.iter().any(|r| r["reason"] == "flagged segment")),
        "{curation}"
    );
    check_with_python(&clean, &tmp.path("scratch"));
    let without = tmp.path("without-episodes");
    qbc_ok(&[
        &"export",
        &ds,
        &"--scores",
        &scores,
        &"-o",
        &without,
        &"--drop",
        &"episodes",
    ]);
    let kept = Dataset::open(&without).expect("exported dataset");
    kept.validate().expect("valid");
    assert_eq!(
        kept.episodes.len(),
        DRIVES.len() - flagged.len(),
        "flagged episodes dropped whole"
    );
    // Nothing dropped, every frame weighted: the weights are the scores' and LeRobot's
    // readers see a declared feature.
    let weighted = tmp.path("weighted");
    qbc_ok(&[
        &"export",
        &ds,
        &"--scores",
        &scores,
        &"-o",
        &weighted,
        &"--drop",
        &"nothing",
        &"--weights",
    ]);
    let kept = Dataset::open(&weighted).expect("weighted dataset");
    kept.validate().expect("valid");
    assert!(kept.info.weighted() && kept.info.total_frames == dataset.info.total_frames);
    let stored: Vec<f32> = (0..kept.info.total_episodes)
        .flat_map(|e| kept.frames(e).expect("frames"))
        .map(|r| r.weight.expect("weight column"))
        .collect();
    let scored: Vec<f32> = samples.iter().map(|s| s.weight).collect();
    assert_eq!(stored, scored);
    check_with_python(&weighted, &tmp.path("scratch"));
    // A second export to the same place is refused rather than mixed in.
    let again = qbc(&[&"export", &ds, &"--scores", &scores, &"-o", &without]);
    assert_eq!(again.status.code(), Some(1));
    assert!(text(&again.stderr).contains("exists"));
    // The same drives ingested at another rate are another dataset: the run's trained
    // episodes are not its episodes, and these scores are not its frames.
    let other = tmp.path("ds-2fps");
    let log = tmp.path("drives.mcap");
    qbc_ok(&[&"ingest", &log, &"-o", &other, &"--fps", &"2"]);
    let wrong = qbc(&[
        &"score",
        &other,
        &"--model",
        &run,
        &"-o",
        &tmp.path("scores-2fps"),
    ]);
    assert_eq!(wrong.status.code(), Some(1));
    assert!(
        text(&wrong.stderr).contains("score the dataset the run trained on"),
        "{}",
        text(&wrong.stderr)
    );
}

/// Renders `html` with headless Chromium into `png` and checks the picture is a page with
/// content: dark text and the red of flagged bars. Skipped when no Chromium is installed,
/// unless QBC_REQUIRE_CHROMIUM is set (CI installs it).
fn render_in_chromium(html: &Path, png: &Path) {
    let chromium = ["chromium", "chromium-browser", "google-chrome"]
        .into_iter()
        .find(|c| Command::new(c).arg("--version").output().is_ok());
    let Some(chromium) = chromium else {
        assert!(
            std::env::var_os("QBC_REQUIRE_CHROMIUM").is_none(),
            "QBC_REQUIRE_CHROMIUM is set but no chromium was found"
        );
        eprintln!("chromium not found: report rendering SKIPPED");
        return;
    };
    let profile = png.with_extension("profile");
    let out = Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",
            "--window-size=1280,2400",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(format!("--screenshot={}", png.display()))
        .arg(format!("file://{}", html.display()))
        .output()
        .expect("run chromium");
    let img = image::open(png)
        .unwrap_or_else(|e| panic!("no screenshot ({e}): {}", text(&out.stderr)))
        .to_rgb8();
    if let Some(keep) = std::env::var_os("QBC_KEEP_REPORT_PNG") {
        std::fs::copy(png, keep).expect("keep screenshot");
    }
    let dark = img.pixels().filter(|p| p.0.iter().all(|&c| c < 90)).count();
    let red = img
        .pixels()
        .filter(|p| p.0[0] > 180 && p.0[1] < 90 && p.0[2] < 90)
        .count();
    assert!(
        dark > 5_000,
        "the page shows text and axes: {dark} dark pixels"
    );
    assert!(
        red > 500,
        "the page shows flagged (red) bars: {red} red pixels"
    );
}

/// At q = 1 every weight is exactly 1: the episodes are ranked by mean logp (as at every q),
/// and the summary and the report say so.
#[test]
fn at_q_one_the_ranking_follows_mean_logp() {
    let tmp = Dir::new();
    let (_, ds, run) = scored_drives(&tmp);
    let scores = tmp.path("scores-q1");
    let summary = json(&qbc_ok(&[
        &"score", &ds, &"--model", &run, &"-o", &scores, &"--q", &"1", &"--json",
    ]));
    assert_eq!(summary["ranked_by"], "mean_logp", "{summary}");
    // The mean logp per episode, from the frames' scores.
    let samples = read_samples(&scores.join("samples.parquet")).expect("samples");
    assert!(samples.iter().all(|s| s.weight == 1.0 && s.rho == 1.0));
    let mut sums = vec![(0.0f64, 0usize); DRIVES.len()];
    for s in &samples {
        let e = &mut sums[s.episode_index as usize];
        (e.0, e.1) = (e.0 + s.logp as f64, e.1 + 1);
    }
    let mut expected: Vec<u64> = (0..DRIVES.len() as u64).collect();
    let mean = |e: &u64| sums[*e as usize].0 / sums[*e as usize].1 as f64;
    expected.sort_by(|a, b| mean(a).total_cmp(&mean(b)));
    let ranking: Vec<u64> = summary["ranking"]
        .as_array()
        .expect("ranking")
        .iter()
        .filter_map(|v| v.as_u64())
        .collect();
    assert_eq!(ranking, expected);
    assert_ne!(
        ranking,
        (0..DRIVES.len() as u64).collect::<Vec<_>>(),
        "not the dataset order"
    );
    let report = std::fs::read_to_string(scores.join("report.md")).expect("report");
    assert!(report.contains("Episodes by mean logp"), "{report}");
    assert!(report.contains("every weight is exactly 1"), "{report}");
}

/// Every frame's raw action, by its source file and log time.
fn raw_actions(d: &Dataset) -> std::collections::HashMap<(String, i64), [f64; 2]> {
    let mut out = std::collections::HashMap::new();
    for (e, source) in d.episodes.iter().zip(&d.sources) {
        let raw = source.raw_action.as_ref().expect("raw actions");
        let rows = d.frames(e.episode_index).expect("frames");
        assert_eq!(rows.len(), raw.values.len());
        for (row, v) in rows.iter().zip(&raw.values) {
            out.insert((source.file.clone(), row.log_time_ns), *v);
        }
    }
    out
}
