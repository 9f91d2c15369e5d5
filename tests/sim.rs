//! `qbc sim`: logs like the real chair's that `qbc ingest` reads with the episodes their truth
//! states, every dataset frame known to the truth.

use std::collections::HashMap;
use std::path::PathBuf;

use qbc_schemas::Dataset;
use qbc_schemas::truth::{DriveKind, LogTruth, truth_path};

use crate::util::{Dir, interrupt_when, json, qbc, qbc_ok};

/// Four simulated drives (one zigzag, one no-stop) in `tmp/logs`, ingested into `tmp/ds`;
/// with what `qbc sim --json` said of them.
fn four_drives(tmp: &Dir) -> (PathBuf, PathBuf, serde_json::Value) {
    let (logs, ds) = (tmp.path("logs"), tmp.path("ds"));
    let written = json(&qbc_ok(&[
        &"sim",
        &"-o",
        &logs,
        &"--drives",
        &"4",
        &"--bad",
        &"zigzag:1,no-stop:1",
        &"--seed",
        &"3",
        &"--json",
    ]));
    qbc_ok(&[&"ingest", &logs, &"-o", &ds]);
    (logs, ds, written)
}

#[test]
fn simulated_logs_ingest_into_the_episodes_their_truth_states() {
    let tmp = Dir::new();
    let (_, ds, written) = four_drives(&tmp);
    let written = written.as_array().expect("logs");
    assert_eq!(written.len(), 4);
    let ds = Dataset::open(&ds).expect("dataset");
    assert_eq!(ds.episodes.len(), 4, "one episode per drive");

    let mut kinds = HashMap::new();
    for (e, source) in ds.episodes.iter().zip(&ds.sources) {
        let log = std::path::Path::new(&source.file);
        let truth = LogTruth::read(&truth_path(log)).expect("truth beside the log");
        assert_eq!(truth.drives.len(), 1);
        *kinds.entry(truth.drives[0].kind).or_insert(0) += 1;
        let frames: HashMap<i64, bool> = truth
            .frames
            .iter()
            .map(|f| (f.log_time_ns, f.departs))
            .collect();
        let rows = ds.frames(e.episode_index).expect("frames");
        let departing = rows
            .iter()
            .map(|r| {
                *frames
                    .get(&r.log_time_ns)
                    .expect("every frame is in the truth")
            })
            .filter(|d| *d)
            .count();
        // Where the departing frames lie: none in a clean drive, in the middle of a zigzag
        // drive, towards the end of a no-stop drive (from where the clean driver brakes).
        let flags: Vec<bool> = rows.iter().map(|r| frames[&r.log_time_ns]).collect();
        let first = (flags.iter().position(|d| *d)).map(|i| i as f64 / flags.len() as f64);
        let file = &source.file;
        match truth.drives[0].kind {
            DriveKind::Clean => assert_eq!(departing, 0, "{file}"),
            DriveKind::Zigzag => {
                assert!(departing >= 10, "{file}: {departing} departing frames");
                assert!(
                    first.is_some_and(|f| f > 0.02 && f < 0.5),
                    "{file}: {first:?}"
                );
                let end = &flags[flags.len() - 20..];
                assert!(!end.iter().any(|d| *d), "{file}: stops cleanly");
            }
            DriveKind::NoStop => {
                assert!(departing >= 10, "{file}: {departing} departing frames");
                assert!(first.is_some_and(|f| f > 0.4), "{file}: {first:?}");
            }
        }
        assert_eq!(truth.image_size, (320, 240));
        // The sign is in view towards the end of every drive, its box inside the image.
        let boxes: Vec<[u32; 4]> = truth.frames.iter().filter_map(|f| f.sign_box).collect();
        assert!(
            boxes.len() > 20,
            "{file}: {} frames show the sign",
            boxes.len()
        );
        let inside = |b: &[u32; 4]| b[0] < b[2] && b[2] <= 320 && b[1] < b[3] && b[3] <= 240;
        assert!(boxes.iter().all(inside), "{file}");
        // Stopped on the line for 3 s: the episode ends on that stop.
        assert_eq!(
            source.split_reason,
            qbc_schemas::SplitReason::Stop,
            "{}",
            source.file
        );
    }
    assert_eq!(kinds[&DriveKind::Clean], 2);
    assert_eq!(kinds[&DriveKind::Zigzag], 1);
    assert_eq!(kinds[&DriveKind::NoStop], 1);
}

#[test]
fn sim_refuses_more_bad_drives_than_drives_and_unknown_kinds() {
    let tmp = Dir::new();
    let out = tmp.path("logs");
    let too_many = qbc(&[
        &"sim",
        &"-o",
        &out,
        &"--drives",
        &"2",
        &"--bad",
        &"no-stop:3",
    ]);
    assert!(!too_many.status.success());
    let stderr = String::from_utf8_lossy(&too_many.stderr);
    assert!(stderr.contains("3 bad drives"), "{stderr}");
    let unknown = qbc(&[&"sim", &"-o", &out, &"--bad", &"swerve:1"]);
    assert!(!unknown.status.success());
    assert!(String::from_utf8_lossy(&unknown.stderr).contains("swerve"));
    // Logs are never written over, nor beside an earlier run's.
    std::fs::create_dir_all(&out).expect("mkdir");
    std::fs::write(out.join("ride.mcap"), b"mine").expect("write");
    let busy = qbc(&[
        &"sim",
        &"-o",
        &out,
        &"--drives",
        &"1",
        &"--bad",
        &"no-stop:0",
    ]);
    assert!(!busy.status.success());
    assert!(String::from_utf8_lossy(&busy.stderr).contains("not empty"));
    assert_eq!(std::fs::read(out.join("ride.mcap")).expect("kept"), b"mine");
}

#[test]
fn score_checks_its_flags_against_the_simulators_truth() {
    let tmp = Dir::new();
    let (logs, ds, _) = four_drives(&tmp);
    let (run, scores) = (tmp.path("run"), tmp.path("scores"));
    qbc_ok(&[
        &"train",
        &ds,
        &"-o",
        &run,
        &"--epochs",
        &"2",
        &"--lr",
        &"3e-4",
        &"--batch-size",
        &"32",
        &"--test-episodes",
        &"3",
    ]);
    let s = json(&qbc_ok(&[
        &"score", &ds, &"--model", &run, &"-o", &scores, &"--truth", &logs, &"--json",
    ]));
    // The episode held out of training is scored, and the report says it was not trained on.
    assert_eq!(s["held_out"], serde_json::json!([3]), "{s}");
    let t = &s["truth"];
    assert_eq!(t["episodes"]["wrong"], 2, "{t}");
    let n = |part: &str, k: &str| {
        t[part][k]
            .as_u64()
            .unwrap_or_else(|| panic!("{part}.{k}: {t}"))
    };
    assert!(n("frames", "wrong") >= 20, "{t}");
    for part in ["episodes", "frames"] {
        assert!(
            n(part, "both") <= n(part, "flagged").min(n(part, "wrong")),
            "{t}"
        );
    }
    let written = json(&std::fs::read_to_string(scores.join("summary.json")).expect("summary"));
    assert_eq!(written["truth"], s["truth"]);
    let md = std::fs::read_to_string(scores.join("report.md")).expect("report");
    assert!(md.contains("Against the ground truth"), "{md}");
    assert!(md.contains("Episodes \\[3\\] were not trained on"), "{md}");
    // A truth that names no log of the dataset is refused, naming the log it misses.
    let other = tmp.path("other");
    std::fs::create_dir_all(&other).expect("mkdir");
    std::fs::copy(
        logs.join("drive-000.truth.json"),
        other.join("drive-000.truth.json"),
    )
    .expect("copy");
    // Scoring into a fresh folder against the truth folders `truths`: refused, with stderr.
    let refused = |out: &str, truths: &[&PathBuf]| -> String {
        let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![&"score", &ds, &"--model", &run];
        let out = tmp.path(out);
        args.extend([&"-o" as &dyn AsRef<std::ffi::OsStr>, &out, &"--truth"]);
        args.extend(truths.iter().map(|t| *t as &dyn AsRef<std::ffi::OsStr>));
        let r = qbc(&args);
        assert!(!r.status.success());
        String::from_utf8_lossy(&r.stderr).into_owned()
    };
    assert!(refused("s2", &[&other]).contains("drive-001.mcap"));
    // Two folders giving the truth of logs named alike (two simulations): refused, naming
    // both files, rather than judged against whichever came last.
    let stderr = refused("s3", &[&logs, &other]);
    assert!(
        stderr.contains("both give the truth of a log named drive-000.mcap"),
        "{stderr}"
    );
}

/// `qbc sweep --truth`: every run is also scored on the clean frames of its held-out episodes,
/// and that figure is the mean −logp `qbc predict` gives those frames.
#[test]
fn a_sweep_with_truth_scores_the_clean_held_out_frames() {
    let tmp = Dir::new();
    let (logs, ds, _) = four_drives(&tmp);
    let dataset = Dataset::open(&ds).expect("dataset");
    let mut departs = HashMap::new();
    let mut kinds = Vec::new();
    for source in &dataset.sources {
        let truth = LogTruth::read(&truth_path(std::path::Path::new(&source.file))).expect("truth");
        kinds.push(truth.drives[0].kind);
        for f in truth.frames {
            departs.insert((source.file.clone(), f.log_time_ns), f.departs);
        }
    }
    // Held out: a clean drive and a bad one, whose departing frames the figure leaves out.
    let clean = kinds
        .iter()
        .position(|k| *k == DriveKind::Clean)
        .expect("a clean drive");
    let bad = kinds
        .iter()
        .position(|k| *k != DriveKind::Clean)
        .expect("a bad drive");
    let held_out = [clean as i64, bad as i64];
    let sweep = tmp.path("sweep");
    let test_episodes = format!("{clean},{bad}");
    let s = json(&qbc_ok(&[
        &"sweep",
        &ds,
        &"-o",
        &sweep,
        &"--q",
        &"1,0.8",
        &"--seeds",
        &"1",
        &"--epochs",
        &"1",
        &"--lr",
        &"3e-4",
        &"--batch-size",
        &"32",
        &"--test-episodes",
        &test_episodes,
        &"--truth",
        &logs,
        &"--json",
    ]));
    let runs = s["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 2);
    for r in runs {
        let clean_nll = r["clean_test_nll"].as_f64().expect("clean held-out NLL");
        let run = r["run"].as_str().expect("run");
        let preds = tmp.path("preds.parquet");
        qbc_ok(&[&"predict", &ds, &"--model", &run, &"-o", &preds]);
        let predictions = qbc_schemas::read_predictions(&preds).expect("predictions");
        let held: Vec<_> = (predictions.iter())
            .filter(|p| held_out.contains(&p.episode_index))
            .collect();
        let departing = |p: &qbc_schemas::Prediction| {
            departs[&(
                dataset.sources[p.episode_index as usize].file.clone(),
                p.log_time_ns,
            )]
        };
        assert!(held.iter().any(|p| departing(p)), "the bad drive departs");
        let logp: Vec<f64> = (held.iter())
            .filter(|p| !departing(p))
            .map(|p| p.logp as f64)
            .collect();
        let expected = -logp.iter().sum::<f64>() / logp.len() as f64;
        assert!(
            (clean_nll - expected).abs() < 1e-4,
            "{clean_nll} vs {expected}"
        );
        let all = r["test_nll"].as_f64().expect("test NLL");
        assert!(
            (clean_nll - all).abs() > 1e-4,
            "{clean_nll} is the NLL of every held-out frame"
        );
    }
    assert!(s["scores"][0]["clean_median"].is_f64(), "{s}");
    let md = std::fs::read_to_string(sweep.join("sweep.md")).expect("sweep.md");
    assert!(md.contains("clean held-out NLL"), "{md}");
    let csv = std::fs::read_to_string(sweep.join("sweep.csv")).expect("sweep.csv");
    assert!(
        csv.starts_with("q,seed,test_nll,clean_test_nll,run"),
        "{csv}"
    );
}

/// A simulation stopped by Ctrl-C ends with exit 130 and leaves no folder (neither the one
/// asked for nor the hidden staging folder inside it), so the same command can simply run
/// again.
#[test]
fn ctrl_c_during_sim_leaves_no_folder_behind() {
    let tmp = Dir::new();
    let out = tmp.path("logs");
    // Interrupted once the first drive is being written (into the hidden staging folder).
    let drive_started = || {
        std::fs::read_dir(&out)
            .into_iter()
            .flatten()
            .flatten()
            .any(|e| {
                e.file_name().to_string_lossy().starts_with(".qbc-sim-")
                    && std::fs::read_dir(e.path()).is_ok_and(|mut d| d.next().is_some())
            })
    };
    let done = interrupt_when(
        &[
            &"sim",
            &"--drives",
            &"200",
            &"--bad",
            &"no-stop:0",
            &"-o",
            &out,
        ],
        drive_started,
    );
    let stderr = crate::util::text(&done.stderr);
    assert_eq!(done.status.code(), Some(130), "{stderr}");
    assert!(
        stderr.contains("interrupted (Ctrl-C) while simulating"),
        "{stderr}"
    );
    let left: Vec<_> = std::fs::read_dir(tmp.path("."))
        .expect("list")
        .flatten()
        .collect();
    assert!(left.is_empty(), "{left:?}");
}
