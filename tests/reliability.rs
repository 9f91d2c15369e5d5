//! Reliability: inputs that once crashed or misled a whole run (issue 12), each with the run
//! that now ends in a clear error or does the right thing once.

use qbc_schemas::{Dataset, DatasetSpec, DatasetWriter};
use qbc_sim::example::Drive;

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

/// Two copies of one log (the same resume key) converting at once: each writes its own
/// temporary part, and the dataset holds the log once.
#[test]
fn two_copies_of_one_log_convert_at_once_into_one_entry() {
    let tmp = Dir::new();
    let logs = tmp.path("logs");
    std::fs::create_dir(&logs).expect("mkdir");
    example(&logs.join("a.mcap"), &[Drive::Clean, Drive::Clean]);
    std::fs::copy(logs.join("a.mcap"), logs.join("copy.mcap")).expect("copy");
    let ds = tmp.path("ds");
    qbc_ok(&[&"ingest", &logs, &"-o", &ds]);
    let once = tmp.path("once");
    qbc_ok(&[&"ingest", &logs.join("a.mcap"), &"-o", &once]);
    let (both, one) = (
        Dataset::open(&ds).expect("open"),
        Dataset::open(&once).expect("open"),
    );
    both.validate().expect("valid");
    assert_eq!(both.info.total_frames, one.info.total_frames);
    assert_eq!(both.episodes.len(), one.episodes.len());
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

/// `info.json` claiming 4 294 967 295 × 4 294 967 295 frames, or `config.json` a network of a
/// billion channels: training, prediction and driving end in an error naming the problem, not
/// in an abort from a wrapped size or a huge reservation.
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
    // Frames that would need more memory than allowed: refused before they are decoded.
    let out = qbc(&[
        &"train",
        &ds,
        &"-o",
        &tmp.path("run1"),
        &"--batch-size",
        &"8",
        &"--max-memory-gb",
        &"0.000001",
    ]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out.stderr));
    assert!(
        text(&out.stderr).contains("memory"),
        "{}",
        text(&out.stderr)
    );
    let info = ds.join("meta/info.json");
    let mut meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&info).expect("read")).expect("json");
    meta["features"]["observation.image"]["shape"] = serde_json::json!([u32::MAX, u32::MAX, 3]);
    std::fs::write(&info, serde_json::to_vec(&meta).expect("json")).expect("write");
    let out = qbc(&[
        &"train",
        &ds,
        &"-o",
        &tmp.path("run2"),
        &"--epochs",
        &"1",
        &"--batch-size",
        &"8",
    ]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out.stderr));
    assert!(
        text(&out.stderr).contains("holds frames of 4294967295x4294967295"),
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
    // Frames of another size than the network takes: named, not a shape mismatch.
    meta["features"]["observation.image"]["shape"] = serde_json::json!([48, 48, 3]);
    std::fs::write(&info, serde_json::to_vec(&meta).expect("json")).expect("write");
    for args in [["train", "-o", "run3"], ["predict", "-o", "p.parquet"]] {
        let mut cmd = vec![args[0].to_string(), ds.display().to_string()];
        if args[0] == "predict" {
            cmd.extend(["--model".into(), run.display().to_string()]);
        }
        cmd.extend([args[1].into(), tmp.path(args[2]).display().to_string()]);
        let refs: Vec<&dyn AsRef<std::ffi::OsStr>> = cmd
            .iter()
            .map(|a| a as &dyn AsRef<std::ffi::OsStr>)
            .collect();
        let out = qbc(&refs);
        assert_eq!(
            out.status.code(),
            Some(1),
            "{args:?}: {}",
            text(&out.stderr)
        );
        assert!(
            text(&out.stderr).contains("holds frames of 48x48, the policy takes 96x96"),
            "{args:?}: {}",
            text(&out.stderr)
        );
    }
    // A run whose config.json declares a network of 10^9 channels: refused before a weight is
    // allocated, by the checkpoint's size.
    let config = run.join("config.json");
    let mut c: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&config).expect("read")).expect("json");
    c["options"]["policy"]["convs"][0]["out"] = serde_json::json!(1_000_000_000u64);
    std::fs::write(&config, serde_json::to_vec(&c).expect("json")).expect("write");
    let drive = qbc(&[&"drive", &"--model", &run, &"--patterns", &"cw-0"]);
    assert_eq!(drive.status.code(), Some(1), "{}", text(&drive.stderr));
    assert!(
        text(&drive.stderr).contains("declares a network of"),
        "{}",
        text(&drive.stderr)
    );
}

/// Runs `qbc` with `args` and kills it (SIGKILL) after `delay_ms`, finished or not.
fn kill_after<I: IntoIterator<Item = S>, S: AsRef<std::ffi::OsStr>>(args: I, delay_ms: u64) {
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_qbc"))
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawn");
    std::thread::sleep(std::time::Duration::from_millis(delay_ms));
    let _ = child.kill();
    child.wait().expect("wait");
}

/// Every file under `root`, by relative path, with its bytes.
fn tree(root: &std::path::Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    let mut out = std::collections::BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).expect("read dir").flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p
                    .strip_prefix(root)
                    .expect("under root")
                    .display()
                    .to_string();
                out.insert(rel, std::fs::read(&p).expect("read"));
            }
        }
    }
    out
}

/// `qbc ingest` of a batch killed (SIGKILL) at several moments: the dataset the batch extends
/// stays readable every time, and the rerun ends in byte for byte the dataset an uninterrupted
/// run writes.
#[test]
fn a_killed_ingest_leaves_a_readable_dataset_and_resumes_to_the_same_bytes() {
    let tmp = Dir::new();
    let logs = tmp.path("logs");
    std::fs::create_dir(&logs).expect("mkdir");
    for (k, drive) in [Drive::Clean, Drive::Zigzag, Drive::NoStop, Drive::Clean]
        .into_iter()
        .enumerate()
    {
        example(&logs.join(format!("log{k}.mcap")), &[drive, Drive::Clean]);
    }
    let first = logs.join("log0.mcap");
    let (killed, clean) = (tmp.path("killed"), tmp.path("clean"));
    for ds in [&killed, &clean] {
        qbc_ok(&[&"ingest", &first, &"-o", ds]);
    }
    let before = Dataset::open(&killed).expect("open").episodes.len();
    for delay_ms in [30, 120, 300, 600] {
        kill_after(
            [
                std::ffi::OsStr::new("ingest"),
                logs.as_os_str(),
                "-o".as_ref(),
                killed.as_os_str(),
            ],
            delay_ms,
        );
        let ds = Dataset::open(&killed).expect("readable after a kill");
        ds.validate().expect("valid after a kill");
        assert!(ds.episodes.len() >= before);
    }
    qbc_ok(&[&"ingest", &logs, &"-o", &killed]);
    qbc_ok(&[&"ingest", &logs, &"-o", &clean]);
    let (a, b) = (tree(&killed), tree(&clean));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (name, bytes) in &a {
        assert!(bytes == &b[name], "{name} differs after the kills");
    }
    assert!(!qbc_schemas::layout::staging_dir(&killed).exists());
}

/// `qbc train` killed (SIGKILL) at several moments and resumed each time ends with the weights
/// of an uninterrupted run, bit for bit.
#[test]
fn a_killed_training_resumes_to_bit_identical_weights() {
    let tmp = Dir::new();
    let ds = tmp.path("bars");
    crate::train::bar_dataset(&ds, 8, 24);
    let args = |run: &std::path::Path, resume: bool| {
        let mut a: Vec<std::ffi::OsString> = [
            "train",
            "--epochs",
            "8",
            "--lr",
            "1e-3",
            "--batch-size",
            "8",
            "-o",
        ]
        .map(Into::into)
        .to_vec();
        a.push(run.into());
        a.push(ds.clone().into());
        if resume {
            a.push("--resume".into());
        }
        a
    };
    let (full, killed) = (tmp.path("full"), tmp.path("killed"));
    let out = qbc(&args(&full, false)
        .iter()
        .map(|a| a as &dyn AsRef<std::ffi::OsStr>)
        .collect::<Vec<_>>());
    assert!(out.status.success(), "{}", text(&out.stderr));
    for delay_ms in [400, 900, 1500, 2500] {
        kill_after(args(&killed, true), delay_ms);
    }
    let resume = args(&killed, true);
    let out = qbc(&resume
        .iter()
        .map(|a| a as &dyn AsRef<std::ffi::OsStr>)
        .collect::<Vec<_>>());
    assert!(out.status.success(), "{}", text(&out.stderr));
    for file in ["model.safetensors", "metrics.csv"] {
        let a = std::fs::read(full.join(file)).expect("full");
        let b = std::fs::read(killed.join(file)).expect("killed");
        if file == "metrics.csv" {
            // Seconds per epoch differ; every other column must not.
            let strip = |b: &[u8]| -> Vec<String> {
                String::from_utf8_lossy(b)
                    .lines()
                    .map(|l| l.rsplit_once(',').map_or(l, |(a, _)| a).to_string())
                    .collect()
            };
            assert_eq!(strip(&a), strip(&b));
        } else {
            assert!(a == b, "{file} differs from the uninterrupted run");
        }
    }
}

/// `args` as `qbc` takes them.
fn as_args(a: &[std::ffi::OsString]) -> Vec<&dyn AsRef<std::ffi::OsStr>> {
    a.iter().map(|a| a as &dyn AsRef<std::ffi::OsStr>).collect()
}

/// Runs `qbc` with `args` to the end and returns how long it took.
fn timed(args: &[&dyn AsRef<std::ffi::OsStr>]) -> std::time::Duration {
    let start = std::time::Instant::now();
    qbc_ok(args);
    start.elapsed()
}

/// `qbc score` and `qbc export` killed (SIGKILL) at moments spread over an uninterrupted run:
/// their output is either absent or complete (the same files, the same tables), and a rerun
/// after a kill ends like an uninterrupted run.
#[test]
fn a_killed_score_or_export_leaves_nothing_or_a_complete_output() {
    let tmp = Dir::new();
    let (ds, run) = (tmp.path("bars"), tmp.path("run"));
    crate::train::bar_dataset(&ds, 8, 24);
    qbc_ok(&[
        &"train",
        &ds,
        &"-o",
        &run,
        &"--epochs",
        &"2",
        &"--lr",
        &"1e-3",
        &"--batch-size",
        &"8",
    ]);
    let full = tmp.path("full");
    let score_time = timed(&[&"score", &ds, &"--model", &run, &"-o", &full]);
    let complete = tree(&full);
    let tables = ["samples.parquet", "segments.parquet", "episodes.parquet"];
    let scores = tmp.path("scores");
    for tenth in [1, 3, 5, 7, 9] {
        let args = [
            "score".as_ref(),
            ds.as_os_str(),
            "--model".as_ref(),
            run.as_os_str(),
            "-o".as_ref(),
            scores.as_os_str(),
        ];
        kill_after(args, score_time.as_millis() as u64 * tenth / 10);
        if scores.exists() {
            let got = tree(&scores);
            assert_eq!(
                got.keys().collect::<Vec<_>>(),
                complete.keys().collect::<Vec<_>>()
            );
            for t in tables {
                assert!(got[t] == complete[t], "{t} differs after a kill");
            }
        }
    }
    qbc_ok(&[&"score", &ds, &"--model", &run, &"-o", &scores]);
    assert_eq!(
        tree(&scores).keys().collect::<Vec<_>>(),
        complete.keys().collect::<Vec<_>>()
    );
    assert!(!tmp.path("scores.qbc-scoring").exists());

    let export = |out: &std::path::Path| -> Vec<std::ffi::OsString> {
        vec![
            "export".into(),
            ds.clone().into(),
            "--scores".into(),
            full.clone().into(),
            "-o".into(),
            out.into(),
        ]
    };
    let exported = tmp.path("exported");
    let export_time = timed(&as_args(&export(&exported)));
    let reference = tree(&exported);
    assert!(reference.contains_key(qbc_schemas::layout::CURATION));
    for tenth in [1, 3, 5, 7, 9] {
        let out = tmp.path(&format!("killed-{tenth}"));
        kill_after(export(&out), export_time.as_millis() as u64 * tenth / 10);
        if out.exists() {
            assert_eq!(
                tree(&out),
                reference,
                "a killed export left an incomplete dataset"
            );
            continue;
        }
        qbc_ok(&as_args(&export(&out)));
        assert_eq!(tree(&out), reference, "the rerun after a kill differs");
        assert!(!qbc_schemas::layout::staging_dir(&out).exists());
    }
}
