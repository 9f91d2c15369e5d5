//! `qbc sim`: logs like the real chair's that `qbc ingest` reads with the episodes their truth
//! states, every dataset frame known to the truth.

use std::collections::HashMap;

use qbc_schemas::Dataset;
use qbc_schemas::truth::{DriveKind, LogTruth, truth_path};

use crate::util::{Dir, json, qbc, qbc_ok};

#[test]
fn simulated_logs_ingest_into_the_episodes_their_truth_states() {
    let tmp = Dir::new();
    let logs = tmp.path("logs");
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
    let written = written.as_array().expect("logs");
    assert_eq!(written.len(), 4);
    let ds = tmp.path("ds");
    qbc_ok(&[&"ingest", &logs, &"-o", &ds]);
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
        match truth.drives[0].kind {
            DriveKind::Clean => assert_eq!(departing, 0, "{}", source.file),
            _ => assert!(
                departing >= 10,
                "{}: {departing} departing frames",
                source.file
            ),
        }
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
}
