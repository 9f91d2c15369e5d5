//! Reliability: inputs that once crashed or misled a whole run (issue 12), each with the run
//! that now ends in a clear error or does the right thing once.

use qbc_ingest::example::Drive;
use qbc_schemas::{Dataset, DatasetSpec, DatasetWriter};

use crate::util::{Dir, example, json, qbc, qbc_ok, text};

/// A folder holding one log and a link to itself: the log converts once, nothing is said to be
/// resumed, and the link is reported as skipped.
#[test]
fn a_folder_linked_into_itself_is_searched_once() {
    let tmp = Dir::new();
    let logs = tmp.path("logs");
    std::fs::create_dir(&logs).expect("mkdir");
    example(&logs.join("a.mcap"), &[Drive::Clean]);
    std::os::unix::fs::symlink(&logs, logs.join("again")).expect("link");
    std::os::unix::fs::symlink(logs.join("a.mcap"), logs.join("b.mcap")).expect("link");
    let out = qbc_ok(&[&"ingest", &logs, &"-o", &tmp.path("ds")]);
    assert_eq!(out.matches("converted ").count(), 1, "{out}");
    assert!(!out.contains("resumed"), "{out}");
    assert_eq!(out.matches("not visited twice").count(), 2, "{out}");
    assert!(out.contains("again leads to"), "{out}");
    let report = json(&qbc_ok(&[
        &"ingest",
        &logs,
        &"-o",
        &tmp.path("ds2"),
        &"--json",
    ]));
    assert_eq!(report["logs"].as_array().expect("logs").len(), 1);
    assert_eq!(report["skipped"].as_array().expect("skipped").len(), 2);
}

/// While one writer holds a dataset, `qbc ingest` into it fails at once, naming the dataset,
/// and the first writer's staged parts survive.
#[test]
fn a_second_ingest_into_a_dataset_being_written_is_refused() {
    let tmp = Dir::new();
    let (log, ds) = (tmp.path("a.mcap"), tmp.path("ds"));
    example(&log, &[Drive::Clean]);
    let first = DatasetWriter::open(&ds, DatasetSpec::new((96, 96), "t")).expect("first writer");
    let out = qbc(&[&"ingest", &log, &"-o", &ds]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out.stdout));
    let err = text(&out.stderr);
    assert!(
        err.contains("another qbc run is writing this dataset"),
        "{err}"
    );
    assert!(err.contains(&ds.display().to_string()), "{err}");
    first.close_unchanged().expect("close");
    qbc_ok(&[&"ingest", &log, &"-o", &ds]);
    assert_eq!(Dataset::open(&ds).expect("open").episodes.len(), 1);
}

/// `info.json` claiming 4 294 967 295 × 4 294 967 295 frames: training and prediction end in
/// an error naming the problem, not in an abort from a wrapped size or a huge reservation.
#[test]
fn a_forged_image_size_is_an_error_not_an_abort() {
    let tmp = Dir::new();
    let (ds, run) = (tmp.path("bars"), tmp.path("run"));
    crate::train::bar_dataset(&ds, 2, 8);
    qbc_ok(&[
        &"train",
        &ds,
        &"-o",
        &run,
        &"--epochs",
        &"1",
        &"--batch-size",
        &"8",
    ]);
    let info = ds.join("meta/info.json");
    let mut meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&info).expect("read")).expect("json");
    meta["features"]["observation.image"]["shape"] = serde_json::json!([u32::MAX, u32::MAX, 3]);
    std::fs::write(&info, serde_json::to_vec(&meta).expect("json")).expect("write");
    let out = qbc(&[&"train", &ds, &"-o", &tmp.path("run2"), &"--epochs", &"1"]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out.stderr));
    assert!(
        text(&out.stderr).contains("memory"),
        "{}",
        text(&out.stderr)
    );
    let pred = qbc(&[
        &"predict",
        &ds,
        &"--model",
        &run,
        &"-o",
        &tmp.path("p.parquet"),
    ]);
    assert_eq!(pred.status.code(), Some(1), "{}", text(&pred.stderr));
    assert!(!tmp.path("p.parquet").exists());
}
