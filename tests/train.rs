//! `qbc train` on a small dataset where the action is a known function of the image.

use qbc_schemas::{DatasetSpec, DatasetWriter, EpisodeBuilder, Source, SplitReason, StagedLog};

use crate::util::{Dir, json, qbc_ok};

/// A 96x96 frame with a bright vertical bar at column `x`.
fn bar_frame(x: usize) -> Vec<u8> {
    let mut px = vec![40u8; 96 * 96 * 3];
    for y in 0..96 {
        for dx in 0..6 {
            let c = (x + dx).min(95);
            px[(y * 96 + c) * 3..(y * 96 + c) * 3 + 3].copy_from_slice(&[230, 230, 230]);
        }
    }
    px
}

/// `episodes` episodes of `frames` frames; turn = where the bar is, forward constant.
pub fn bar_dataset(root: &std::path::Path, episodes: usize, frames: usize) {
    let w = DatasetWriter::open(root, DatasetSpec::new((96, 96), "follow the bar")).expect("open");
    let mut keys = Vec::new();
    for e in 0..episodes {
        let mut b = EpisodeBuilder::new((96, 96));
        for k in 0..frames {
            let x = (e * 37 + k * 11) % 90;
            let turn = (x as f32 - 45.0) / 45.0;
            b.push(&bar_frame(x), [0.5, turn], (e * 1000 + k) as i64)
                .expect("push");
        }
        let key = format!("bars{e}");
        let source = Source {
            file: format!("{key}.mcap"),
            key: key.clone(),
            image_topic: "/camera".into(),
            image_type: "sensor_msgs/msg/Image".into(),
            action_topic: "/joy".into(),
            action_type: "sensor_msgs/msg/Joy".into(),
            start_log_time_ns: 0,
            end_log_time_ns: frames as i64,
            split_reason: SplitReason::Stop,
            options_json: "{}".into(),
            raw_action: None,
        };
        w.stage(&StagedLog {
            key: key.clone(),
            file: source.file.clone(),
            rate_hz: 10.0,
            episodes: vec![b.finish(source)],
        })
        .expect("stage");
        keys.push(key);
    }
    w.finish(&keys, None).expect("finish");
}

#[test]
fn learning_works_for_q_one_and_q_point_eight() {
    let tmp = Dir::new();
    let ds = tmp.path("bars");
    bar_dataset(&ds, 8, 16);
    for q in ["1.0", "0.8"] {
        let run = tmp.path(&format!("run-q{q}"));
        let args: [&dyn AsRef<std::ffi::OsStr>; 14] = [
            &"train",
            &ds,
            &"-o",
            &run,
            &"--q",
            &q,
            &"--epochs",
            &"12",
            &"--lr",
            &"1e-3",
            &"--batch-size",
            &"16",
            &"--json",
            &"--test-episodes=0,1",
        ];
        let report = json(&qbc_ok(&args));
        let start = report["initial_test_nll"].as_f64().expect("initial");
        let end = report["metrics"][11]["test_nll"].as_f64().expect("final");
        assert!(end < start - 1.0, "q={q}: test NLL {start:.3} -> {end:.3}");
        for f in ["model.safetensors", "config.json", "metrics.csv"] {
            assert!(run.join(f).is_file(), "{f}");
        }
        let csv = std::fs::read_to_string(run.join("metrics.csv")).expect("metrics.csv");
        assert_eq!(csv.lines().count(), 13, "header + 12 epochs:\n{csv}");
        assert_png(&run.join("learning_curve.png"), (1100, 420));
        // The tests run in a git checkout, so the run names the commit it was trained with.
        let config = json(&std::fs::read_to_string(run.join("config.json")).expect("config"));
        let commit = config["git_commit"].as_str().unwrap_or_default();
        assert!(
            commit.len() == 40 && commit.chars().all(|c| c.is_ascii_hexdigit()),
            "git_commit {commit:?}"
        );
    }
}

#[test]
fn resume_continues_to_the_same_weights() {
    let tmp = Dir::new();
    let ds = tmp.path("bars");
    bar_dataset(&ds, 4, 8);
    let common = |run: &std::path::PathBuf, epochs: &&str, resume: bool| {
        let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![
            &"train",
            &ds,
            &"-o",
            run,
            &"--epochs",
            epochs,
            &"--lr",
            &"1e-3",
            &"--batch-size",
            &"8",
            &"--json",
        ];
        if resume {
            args.push(&"--resume");
        }
        json(&qbc_ok(&args))
    };
    let full = common(&tmp.path("full"), &"3", false);
    common(&tmp.path("split"), &"2", false);
    let resumed = common(&tmp.path("split"), &"3", true);
    for key in ["train_loss", "train_nll", "test_nll", "mean_rho"] {
        assert_eq!(
            full["metrics"][2][key], resumed["metrics"][2][key],
            "{key} of epoch 3 after resume"
        );
    }
    let a = std::fs::read(tmp.path("full/model.safetensors")).expect("a");
    let b = std::fs::read(tmp.path("split/model.safetensors")).expect("b");
    assert!(a == b, "resumed weights differ from the uninterrupted run");
}

/// The Python to check PyTorch interop with: `QBC_TORCH_PYTHON`, else `python3` if it has torch.
fn torch_python() -> Option<String> {
    let python = std::env::var("QBC_TORCH_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok = std::process::Command::new(&python)
        .args(["-c", "import torch, safetensors, pyarrow, PIL"])
        .output()
        .is_ok_and(|o| o.status.success());
    ok.then_some(python)
}

#[test]
fn predict_writes_every_frame_and_pytorch_reproduces_it() {
    let tmp = Dir::new();
    let ds = tmp.path("bars");
    bar_dataset(&ds, 3, 6);
    let run = tmp.path("run");
    qbc_ok(&[
        &"train",
        &ds,
        &"-o",
        &run,
        &"--epochs",
        &"1",
        &"--batch-size",
        &"8",
        &"--lr",
        &"1e-3",
    ]);
    let out = tmp.path("pred.parquet");
    qbc_ok(&[&"predict", &ds, &"--model", &run, &"-o", &out]);
    let rows = qbc_schemas::read_predictions(&out).expect("predictions");
    assert_eq!(rows.len(), 18);
    assert!(
        rows.iter()
            .enumerate()
            .all(|(i, r)| r.index == i as i64 && r.logp.is_finite())
    );
    let Some(python) = torch_python() else {
        eprintln!("no Python with torch (set QBC_TORCH_PYTHON): PyTorch interop check SKIPPED");
        return;
    };
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/torch_reference.py");
    let check = std::process::Command::new(python)
        .arg(script)
        .arg(&ds)
        .arg(&run)
        .arg(&out)
        .output()
        .expect("python");
    let text = crate::util::text(&check.stdout) + &crate::util::text(&check.stderr);
    assert!(
        check.status.success(),
        "PyTorch disagrees with qbc predict:\n{text}"
    );
}

#[test]
fn sweep_scores_every_q_and_names_the_best() {
    let tmp = Dir::new();
    let ds = tmp.path("bars");
    bar_dataset(&ds, 4, 6);
    let out = tmp.path("sweep");
    let args: [&dyn AsRef<std::ffi::OsStr>; 14] = [
        &"sweep",
        &ds,
        &"-o",
        &out,
        &"--q",
        &"1.0,0.5",
        &"--seeds",
        &"2",
        &"--epochs",
        &"2",
        &"--batch-size",
        &"8",
        &"--lr",
        &"1e-3",
    ];
    let mut args = args.to_vec();
    args.push(&"--json");
    let summary = json(&qbc_ok(&args));
    assert_eq!(
        summary["runs"].as_array().map(Vec::len),
        Some(4),
        "{summary}"
    );
    assert_eq!(summary["scores"].as_array().map(Vec::len), Some(2));
    let best = summary["best_q"].as_f64().expect("best q");
    let scores = summary["scores"].as_array().expect("scores");
    let median = |q: f64| {
        let s = scores.iter().find(|s| s["q"] == q).expect("q");
        assert_eq!(s["per_seed"].as_array().map(Vec::len), Some(2), "{s}");
        s["median"].as_f64().expect("median")
    };
    let other = if best == 1.0 { 0.5 } else { 1.0 };
    assert!(
        median(best) <= median(other),
        "best q by the median: {summary}"
    );
    let md = std::fs::read_to_string(out.join("sweep.md")).expect("sweep.md");
    assert!(md.contains("**best**") && md.lines().count() == 4, "{md}");
    assert!(out.join("q0.50-seed1/model.safetensors").is_file());
    assert_png(&out.join("sweep.png"), (720, 480));
    assert_png(&out.join("q1.00-seed0/learning_curve.png"), (1100, 420));
}

/// The file is a PNG of that size with drawn content (not a blank canvas).
fn assert_png(path: &std::path::Path, size: (u32, u32)) {
    let img = image::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_rgb8();
    assert_eq!(img.dimensions(), size, "{}", path.display());
    let ink = img.pixels().filter(|p| p.0 != [255, 255, 255]).count();
    assert!(ink > 2000, "{}: only {ink} drawn pixels", path.display());
}

/// A learning rate that blows the weights up ends training with an error naming the step,
/// before a NaN reaches a checkpoint (serde_json would write it as `null`, and the run could
/// not be reopened).
#[test]
fn a_loss_that_is_not_a_number_ends_training_with_a_clear_error() {
    let tmp = Dir::new();
    let ds = tmp.path("bars");
    bar_dataset(&ds, 2, 8);
    let run = tmp.path("run");
    let out = crate::util::qbc(&[
        &"train",
        &ds,
        &"-o",
        &run,
        &"--lr",
        &"1e30",
        &"--epochs",
        &"3",
        &"--batch-size",
        &"4",
        &"--json",
    ]);
    let stderr = crate::util::text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("the q-log loss is") && stderr.contains("a smaller --lr"),
        "{stderr}"
    );
    for f in ["state.json", "metrics.csv"] {
        let text = std::fs::read_to_string(run.join(f)).unwrap_or_default();
        assert!(
            !text.contains("null") && !text.contains("NaN"),
            "{f}: {text}"
        );
    }
    // In a sweep a diverged run is a finding: the sweep goes on, names it, and exits 3.
    let out = crate::util::qbc(&[
        &"sweep",
        &ds,
        &"-o",
        &tmp.path("sweep"),
        &"--q",
        &"1.0,0.8",
        &"--seeds",
        &"1",
        &"--epochs",
        &"2",
        &"--batch-size",
        &"4",
        &"--lr",
        &"1e30",
        &"--json",
    ]);
    assert_eq!(
        out.status.code(),
        Some(3),
        "{}",
        crate::util::text(&out.stderr)
    );
    let summary = json(&crate::util::text(&out.stdout));
    let runs = summary["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 2, "{summary}");
    for r in runs {
        assert!(
            r["diverged"]
                .as_str()
                .is_some_and(|d| d.contains("smaller --lr")),
            "{r}"
        );
    }
    let md = std::fs::read_to_string(tmp.path("sweep").join("sweep.md")).expect("sweep.md");
    assert!(md.contains("q = 0.8 seed 0 diverged"), "{md}");
}

#[test]
fn ctrl_c_keeps_the_last_complete_epoch_and_resume_goes_on() {
    let tmp = Dir::new();
    let ds = tmp.path("bars");
    bar_dataset(&ds, 4, 8);
    let run = tmp.path("run");
    // Interrupted once the first epoch is complete.
    let metrics = run.join("metrics.csv");
    let out = crate::util::interrupt_when(
        &[
            &"train",
            &"--epochs",
            &"1000",
            &"--batch-size",
            &"8",
            &"--lr",
            &"1e-3",
            &"--json",
            &"-o",
            &run,
            &ds,
        ],
        || metrics.exists(),
    );
    assert_eq!(
        out.status.code(),
        Some(130),
        "{}",
        crate::util::text(&out.stderr)
    );
    assert!(crate::util::text(&out.stderr).contains("--resume"));
    let done = std::fs::read_to_string(&metrics)
        .expect("metrics")
        .lines()
        .count()
        - 1;
    assert!((1..1000).contains(&done), "{done} epochs recorded");
    // Resume to one more epoch than was complete.
    let more = (done + 1).to_string();
    let report = json(&qbc_ok(&[
        &"train",
        &ds,
        &"-o",
        &run,
        &"--epochs",
        &more,
        &"--batch-size",
        &"8",
        &"--lr",
        &"1e-3",
        &"--resume",
        &"--json",
    ]));
    assert_eq!(
        report["metrics"].as_array().map(Vec::len),
        Some(done + 1),
        "{report}"
    );
}
