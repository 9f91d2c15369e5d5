//! `qbc demo --quick`: the whole job on the simulator, its table and what it leaves behind.

use crate::util::{Dir, json, qbc, qbc_ok};

#[test]
fn quick_demo_compares_both_q_and_ranks_a_bad_drive_lowest() {
    let tmp = Dir::new();
    let out = tmp.path("demo");
    let r = json(&qbc_ok(&[&"demo", &"--quick", &"--out", &out, &"--json"]));
    let bad: Vec<i64> = r["bad_episodes"]
        .as_array()
        .expect("bad episodes")
        .iter()
        .filter_map(|v| v.as_i64())
        .collect();
    assert_eq!(bad.len(), 2, "one zigzag and one no-stop drive");
    let results = r["results"].as_array().expect("results");
    assert_eq!(results.len(), 2);
    for (q, result) in [1.0, 0.8].iter().zip(results) {
        assert_eq!(result["q"].as_f64(), Some(*q));
        let seed = &result["seeds"][0];
        let nll = seed["test_nll"].as_f64().expect("held-out NLL");
        assert!(nll.is_finite(), "q = {q}: {nll}");
        for part in ["episodes", "frames", "segments"] {
            let c = &seed["agreement"][part];
            let n = |k: &str| c[k].as_u64().unwrap_or_else(|| panic!("{part}.{k}: {c}"));
            assert!(n("both") <= n("flagged"), "q = {q} {part}: {c}");
            // Several flagged segments may cover one run of departing frames.
            if part != "segments" {
                assert!(n("both") <= n("wrong"), "q = {q} {part}: {c}");
            }
        }
        // One zigzag and one no-stop drive among the 7 trained on.
        assert_eq!(seed["agreement"]["episodes"]["wrong"], 2);
        let drive = &seed["drive"];
        let trials = drive["trials"].as_array().expect("trials");
        assert_eq!(trials.len(), 2);
        let mut sign_frames = 0;
        for t in trials {
            sign_frames += t["sign_frames"].as_u64().expect("sign frames");
            let stop = t["stop_error"].as_f64();
            let on_line = stop.is_some_and(|e| e.abs() <= 0.3);
            assert_eq!(t["success"].as_bool(), Some(on_line), "{t}");
        }
        let jitter = drive["jitter"].as_f64().expect("jitter");
        assert!((0.0..=2.0).contains(&jitter), "{jitter}");
        // Attention is measured on every frame with the sign in view (none when a weak policy
        // never got that far).
        let attention = drive["attention_on_sign"].as_object();
        assert_eq!(attention.is_some(), sign_frames > 0, "{drive}");
        for v in attention.into_iter().flat_map(|a| a.values()) {
            assert!(v.as_f64().is_some_and(|x| (0.0..=1.0).contains(&x)), "{v}");
        }
    }
    // q-BC at q = 0.8 ranks an injected bad drive lowest (the zigzag: wrong over most of the
    // drive; a no-stop drive is wrong only past the line, and its mean logp need not be low,
    // see the closing note of 2026-12-16) and flags no clean training drive.
    let ranking: Vec<i64> = results[1]["seeds"][0]["ranking"]
        .as_array()
        .expect("ranking")
        .iter()
        .filter_map(|v| v.as_i64())
        .collect();
    assert!(
        bad.contains(&ranking[0]),
        "ranking {ranking:?}, bad {bad:?}"
    );
    let episodes = &results[1]["seeds"][0]["agreement"]["episodes"];
    assert_eq!(episodes["flagged"], episodes["both"], "{episodes}");
    assert!(episodes["both"].as_u64() >= Some(1), "{episodes}");
    // The flags against the truth, frame by frame: measured precision 0.996 (245 of 246) and
    // recall 0.93 (245 of 263) at bbea680's rule (0.99 and 0.64 with the policy's surprise
    // alone); asserted with margins of 0.096 and 0.13. The full-size figures are in BENCHMARKS
    // ("Curation against the simulator's truth").
    let frames = &results[1]["seeds"][0]["agreement"]["frames"];
    let n = |k: &str| {
        frames[k]
            .as_f64()
            .unwrap_or_else(|| panic!("{k}: {frames}"))
    };
    assert!(n("both") >= 0.9 * n("flagged"), "precision: {frames}");
    assert!(n("both") >= 0.8 * n("wrong"), "recall: {frames}");
    // q = 1 learns the bad drives, but the other drives still contradict them (a comparison
    // that needs no policy): both found, no clean one (measured 2 of 2, frames 207 of 207).
    let episodes = &results[0]["seeds"][0]["agreement"]["episodes"];
    assert_eq!(
        (episodes["flagged"].as_u64(), episodes["both"].as_u64()),
        (Some(2), Some(2)),
        "q = 1: {episodes}"
    );
    let table = r["table"].as_str().expect("table");
    for row in [
        "held-out NLL",
        "precision / recall",
        "stopped on the line",
        "modified VBP",
    ] {
        assert!(table.contains(row), "{row}:\n{table}");
    }
    // Every row of the Markdown table has its three columns: no bar unescaped in a cell.
    for line in table.lines() {
        let bars = line
            .match_indices('|')
            .filter(|(i, _)| !line[..*i].ends_with('\\'));
        assert_eq!(bars.count(), 4, "{line}");
    }
    // One of its policies driven again, into a recording on the dataset's layout (with its
    // attention overlays, though the attention on the sign is not measured).
    let rrd = tmp.path("drive.rrd");
    let driven = json(&qbc_ok(&[
        &"drive",
        &"--model",
        &out.join("runs/q0.8-seed0"),
        &"--patterns",
        &"cw-2",
        &"--save",
        &rrd,
        &"--no-attention",
        &"--json",
    ]));
    assert_eq!(driven["trials"].as_array().map(Vec::len), Some(1));
    assert!(driven["attention_on_sign"].is_null(), "{driven}");
    assert!(
        driven["trials"][0]["attention_on_sign"].is_null(),
        "{driven}"
    );
    let (recordings, _) = crate::viz::read_rrd(&rrd);
    assert_eq!(recordings.len(), 1, "one recording per trial");
    let rows = &recordings[0].0;
    let frames = rows["observation.image"];
    assert!(frames > 20, "{rows:?}");
    for e in [
        "policy/mean",
        "closed_loop/to_line",
        "closed_loop/lateral",
        "observation.image/attention/original",
        "observation.image/attention/modified",
        "observation.image/sign",
    ] {
        assert_eq!(rows.get(e), Some(&frames), "{e}: {rows:?}");
    }
    for f in [
        "demo.md",
        "demo.rrd",
        "runs/q0.8-seed0/model.safetensors",
        "scores/q1.0-seed0/report.html",
        "logs/drive-000.truth.json",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
}

#[test]
fn demo_never_clears_a_folder_it_did_not_make() {
    let tmp = Dir::new();
    let out = tmp.path("mine");
    std::fs::create_dir_all(out.join("dataset")).expect("mkdir");
    std::fs::write(out.join("dataset/keep.txt"), "mine").expect("write");
    let r = qbc(&[&"demo", &"--quick", &"--out", &out]);
    assert!(!r.status.success());
    assert!(crate::util::text(&r.stderr).contains("not a qbc demo folder"));
    assert!(out.join("dataset/keep.txt").is_file());
}
