//! The dataset the CLI writes from the project's own generated logs: layout, episodes,
//! resume and append, and the demo.

use qbc_schemas::Dataset;
use qbc_sim::example::Drive;

use crate::util::{Dir, example, json, qbc_ok, text};

#[test]
fn example_drives_become_episodes() {
    let tmp = Dir::new();
    let log = tmp.path("drives.mcap");
    let truth = example(
        &log,
        &[Drive::Clean, Drive::Zigzag, Drive::NoStop, Drive::Clean],
    );
    let ds_path = tmp.path("ds");
    qbc_ok(&[&"ingest", &log, &"-o", &ds_path]);
    let ds = Dataset::open(&ds_path).expect("open");
    ds.validate().expect("layout");
    assert_eq!(ds.info.fps, 10);
    assert_eq!(ds.episodes.len(), truth.drives.len());
    for (s, (_, start, _)) in ds.sources.iter().zip(&truth.drives) {
        // The first frame of each episode is the first camera frame after the drive starts.
        assert!(
            s.start_log_time_ns >= *start && s.start_log_time_ns - start < 100_000_000,
            "{s:?}"
        );
    }
    // Frames are contiguous at 10 fps and the global index runs through.
    let rows = ds.frames(1).expect("frames");
    assert_eq!(rows[0].index as u64, ds.episodes[1].dataset_from_index);
    assert!((rows[10].timestamp - 1.0).abs() < 1e-6);
    // The stats file covers every feature, images in [0, 1].
    let stats = ds.stats().expect("stats");
    assert_eq!(stats.len(), ds.info.features.len());
    let img = &stats["observation.image"];
    assert!(img.min.iter().all(|v| *v >= 0.0) && img.max.iter().all(|v| *v <= 1.0));
    assert_eq!(stats["action"].count, ds.info.total_frames);
}

#[test]
fn rerun_skips_converted_logs_and_appends_new_ones() {
    let tmp = Dir::new();
    let (a, b) = (tmp.path("a.mcap"), tmp.path("b.mcap"));
    example(&a, &[Drive::Clean]);
    example(&b, &[Drive::Clean, Drive::Clean]);
    let ds_path = tmp.path("ds");
    let first = json(&qbc_ok(&[&"ingest", &a, &"-o", &ds_path, &"--json"]));
    assert_eq!(first["dataset"]["total_episodes"], 1);
    let second = json(&qbc_ok(&[&"ingest", &a, &b, &"-o", &ds_path, &"--json"]));
    assert_eq!(second["logs"][0]["status"], "already_present");
    assert_eq!(second["logs"][1]["status"], "converted");
    assert_eq!(second["dataset"]["total_episodes"], 3);
    let ds = Dataset::open(&ds_path).expect("open");
    ds.validate().expect("layout after append");
    assert_eq!(ds.sources[0].file, a.display().to_string());
    assert_eq!(ds.sources[2].file, b.display().to_string());
    // Nothing new: the dataset is left as it is.
    let third = json(&qbc_ok(&[
        &"ingest",
        &tmp.path(""),
        &"-o",
        &ds_path,
        &"--json",
    ]));
    assert!(third["dataset"].is_null(), "{third}");
    assert!(!tmp.path("ds.qbc-partial").exists());
}

#[test]
fn no_split_keeps_one_episode_per_log_and_fps_subsamples() {
    let tmp = Dir::new();
    let log = tmp.path("x.mcap");
    example(&log, &[Drive::Clean, Drive::Clean]);
    let out = json(&qbc_ok(&[
        &"ingest",
        &log,
        &"-o",
        &tmp.path("one"),
        &"--no-split",
        &"--json",
    ]));
    assert_eq!(out["dataset"]["total_episodes"], 1);
    let out = json(&qbc_ok(&[
        &"ingest",
        &log,
        &"-o",
        &tmp.path("five"),
        &"--fps",
        &"5",
        &"--json",
    ]));
    assert_eq!(out["dataset"]["fps"], 5);
    assert!(out["logs"][0]["drops"]["subsampled"].as_u64().expect("n") > 100);
    Dataset::open(&tmp.path("five"))
        .expect("open")
        .validate()
        .expect("layout");
}

#[test]
fn data_files_roll_over_and_read_back_in_order() {
    let tmp = Dir::new();
    let log = tmp.path("big.mcap");
    example(&log, &[Drive::Clean; 8]);
    let ds_path = tmp.path("ds");
    qbc_ok(&[&"ingest", &log, &"-o", &ds_path, &"--data-file-mb", &"1"]);
    let ds = Dataset::open(&ds_path).expect("open");
    ds.validate().expect("layout");
    let files: std::collections::BTreeSet<_> = ds
        .episodes
        .iter()
        .map(|e| (e.data_chunk_index, e.data_file_index))
        .collect();
    assert!(
        files.len() > 1,
        "expected several data files, got {files:?}"
    );
    assert_eq!(ds.info.data_files_size_in_mb, 1);
    let last = ds.episodes.len() as u64 - 1;
    let rows = ds.frames(last).expect("last episode");
    assert_eq!(
        rows.last().map(|r| r.index as u64 + 1),
        Some(ds.info.total_frames)
    );
}

#[test]
fn rosbag2_folder_with_mcap_storage() {
    let tmp = Dir::new();
    let bag = tmp.path("ride");
    std::fs::create_dir_all(&bag).expect("mkdir");
    example(&bag.join("ride_0.mcap"), &[Drive::Clean]);
    let meta = "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n  relative_file_paths:\n  - ride_0.mcap\n  compression_format: ''\n  compression_mode: ''\n";
    std::fs::write(bag.join("metadata.yaml"), meta).expect("metadata");
    // The folder is found inside a parent folder, and read once (not also as a loose .mcap).
    let out = json(&qbc_ok(&[
        &"ingest",
        &tmp.path(""),
        &"-o",
        &tmp.path("ds"),
        &"--json",
    ]));
    assert_eq!(out["logs"].as_array().map(Vec::len), Some(1), "{out}");
    assert_eq!(out["logs"][0]["formats"][0], "mcap");
    assert_eq!(out["dataset"]["total_episodes"], 1);
}

/// A log given by a relative path is recorded by its absolute path (the truth file beside it is
/// then found from any folder); the report keeps the path as given.
#[test]
fn sources_name_their_log_absolutely() {
    let tmp = Dir::new();
    std::fs::create_dir(tmp.path("logs")).expect("mkdir");
    example(&tmp.path("logs/a.mcap"), &[Drive::Clean]);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_qbc"))
        .args(["ingest", "logs/a.mcap", "-o", "ds", "--json"])
        .current_dir(tmp.path(""))
        .output()
        .expect("run qbc");
    assert!(out.status.success(), "{}", text(&out.stderr));
    let report = json(&text(&out.stdout));
    assert_eq!(report["logs"][0]["file"], "logs/a.mcap");
    let ds = Dataset::open(&tmp.path("ds")).expect("open");
    assert_eq!(
        std::path::Path::new(&ds.sources[0].file),
        tmp.path("logs/a.mcap")
    );
}
