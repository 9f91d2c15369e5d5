//! `qbc viz`: the `.rrd` it writes, read back by Rerun's own loader, holds one recording per
//! episode with every entity on the three timelines, and a blueprint.

use std::collections::BTreeMap;

use qbc_schemas::curation::SampleScore;

use crate::util::{Dir, interrupt_when, json, qbc, qbc_ok};

/// One recording of an `.rrd`: rows per entity (temporal data only) and its timelines.
type Recording = (BTreeMap<String, usize>, Vec<String>);

/// The recordings of an `.rrd` and its number of blueprints.
pub fn read_rrd(path: &std::path::Path) -> (Vec<Recording>, usize) {
    let stores = stores(path);
    let blueprints = stores.keys().filter(|id| !id.is_recording()).count();
    let recordings = stores
        .iter()
        .filter(|(id, _)| id.is_recording())
        .map(|(_, store)| {
            let (mut rows, mut timelines) = (BTreeMap::new(), std::collections::BTreeSet::new());
            for chunk in store.iter_physical_chunks().filter(|c| !c.is_static()) {
                // Entity paths print with a leading `/`; the test names them as logged.
                let path = chunk.entity_path().to_string();
                let path = path.trim_start_matches('/').to_string();
                *rows.entry(path).or_default() += chunk.num_rows();
                timelines.extend(chunk.timelines().keys().map(|t| t.to_string()));
            }
            (rows, timelines.into_iter().collect())
        })
        .collect();
    (recordings, blueprints)
}

/// The stores (recordings and blueprints) of an `.rrd`, as Rerun's own loader reads them.
fn stores(path: &std::path::Path) -> BTreeMap<rerun::StoreId, rerun::ChunkStore> {
    let mut file = std::fs::File::open(path).expect("open rrd");
    rerun::ChunkStore::from_rrd_reader(&rerun::ChunkStoreConfig::DEFAULT, &mut file)
        .expect("Rerun reads the rrd back")
}

/// The scalars logged at `entity` in every recording of an `.rrd`, by log time (each
/// episode's own, so one map holds them all).
fn scalars(path: &std::path::Path, entity: &str) -> BTreeMap<i64, Vec<f64>> {
    let component = rerun::Scalars::descriptor_scalars().component;
    let mut out = BTreeMap::new();
    for store in stores(path).values() {
        for chunk in store.iter_physical_chunks() {
            if chunk.entity_path().to_string().trim_start_matches('/') != entity {
                continue;
            }
            // The rows that hold the component, as `iter_slices` yields them.
            let times = (chunk.iter_component_indices("log_time".into(), component))
                .map(|(t, _)| t.as_i64());
            for (t, v) in times.zip(chunk.iter_slices::<f64>(component)) {
                assert!(
                    out.insert(t, v.to_vec()).is_none(),
                    "{entity}: two rows at {t}"
                );
            }
        }
    }
    out
}

#[test]
fn saved_recordings_hold_every_entity_on_the_three_timelines() {
    let tmp = Dir::new();
    let demo = tmp.path("demo");
    qbc_ok(&[&"demo", &"--quick", &"--out", &demo, &"--json"]);
    let info = json(&qbc_ok(&[&"info", &demo.join("dataset"), &"--json"]));
    let lengths: Vec<usize> = info["lengths"]
        .as_array()
        .expect("lengths")
        .iter()
        .filter_map(|v| v.as_u64().map(|n| n as usize))
        .collect();
    let scores = demo.join("scores/q0.8-seed0");
    let segments =
        qbc_schemas::curation::read_segments(&scores.join("segments.parquet")).expect("segments");
    let episodes = qbc_schemas::curation::read_episode_scores(&scores.join("episodes.parquet"))
        .expect("episode scores");
    // A flagged episode (q = 0.8 flags a bad drive of the quick demo, tests/demo.rs) and an
    // unflagged one.
    let pick = |flagged: bool| {
        (episodes.iter().find(|e| e.flagged == flagged))
            .map(|e| e.episode_index)
            .expect("a flagged and an unflagged episode")
    };
    let shown = [pick(true), pick(false)];
    let lengths = shown.map(|e| lengths[e as usize]);
    let rrd = tmp.path("demo.rrd");
    let summary = json(&qbc_ok(&[
        &"viz",
        &demo.join("dataset"),
        &"--model",
        &demo.join("runs/q0.8-seed0"),
        &"--scores",
        &demo.join("scores/q0.8-seed0"),
        &"--episodes",
        &format!("{},{}", shown[0], shown[1]),
        &"--save",
        &rrd,
        &"--json",
    ]));
    assert_eq!(summary["recordings"], 2);
    assert_eq!(
        summary["frames"].as_u64(),
        Some((lengths[0] + lengths[1]) as u64)
    );
    assert_eq!(
        summary["attention_maps"].as_u64(),
        Some(4 * (lengths[0] + lengths[1]) as u64)
    );
    let (recordings, blueprints) = read_rrd(&rrd);
    assert_eq!(recordings.len(), 2, "one recording per episode");
    assert!(blueprints >= 1, "a blueprint was sent");
    let (mut seen, mut logged_segments) = (Vec::new(), 0);
    for (rows, timelines) in &recordings {
        for t in ["frame_index", "timestamp", "log_time"] {
            assert!(
                timelines.iter().any(|n| n == t),
                "timeline {t} in {timelines:?}"
            );
        }
        let n = rows["observation.image"];
        seen.push(n);
        let per_frame = [
            "action",
            "policy/mean",
            "policy/std",
            "curation/rho",
            "curation/weight",
            "curation/flagged",
            "curation/surprise",
            "curation/contradiction",
            "observation.image/attention/original",
            "observation.image/attention/normalised",
            "observation.image/attention/fully_connected",
            "observation.image/attention/modified",
        ];
        for e in per_frame {
            assert_eq!(rows.get(e), Some(&n), "{e}: {rows:?}");
        }
        logged_segments += rows.get("curation/segments").copied().unwrap_or(0);
    }
    let flagged = segments
        .iter()
        .filter(|s| shown.contains(&s.episode_index))
        .count();
    assert_eq!(
        logged_segments,
        1 + flagged,
        "a text line for the flagged episode and one per flagged segment"
    );
    seen.sort();
    let mut want = vec![lengths[0], lengths[1]];
    want.sort();
    assert_eq!(seen, want);

    // The values, not only the rows: each frame's ρ, surprise and contradiction as `qbc score`
    // wrote them, whatever the batch (`--batch-size 3` splits every episode), and the policy's
    // output the same at either batch size. They are found by the `log_time` timeline, so it
    // holds the source log's clock (Rerun's own wall-clock `log_time` once overwrote it).
    let samples =
        qbc_schemas::curation::read_samples(&scores.join("samples.parquet")).expect("samples");
    let by_time: BTreeMap<i64, _> = samples.iter().map(|s| (s.log_time_ns, s)).collect();
    assert_eq!(by_time.len(), samples.len(), "a log time per frame");
    let small = tmp.path("small.rrd");
    qbc_ok(&[
        &"viz",
        &demo.join("dataset"),
        &"--model",
        &demo.join("runs/q0.8-seed0"),
        &"--scores",
        &scores,
        &"--episodes",
        &format!("{},{}", shown[0], shown[1]),
        &"--attention",
        &"none",
        &"--batch-size",
        &"3",
        &"--save",
        &small,
    ]);
    for (entity, of) in [
        (
            "curation/rho",
            (|s: &SampleScore| s.rho) as fn(&SampleScore) -> f32,
        ),
        ("curation/surprise", |s| s.surprise),
        ("curation/contradiction", |s| s.contradiction),
    ] {
        let logged = scalars(&rrd, entity);
        assert_eq!(logged.len(), lengths[0] + lengths[1], "{entity}");
        for (t, v) in &logged {
            let s = by_time
                .get(t)
                .unwrap_or_else(|| panic!("{entity}: no frame at log time {t}"));
            assert_eq!(v, &[f64::from(of(s))], "{entity} at log time {t}");
        }
        assert_eq!(scalars(&small, entity), logged, "{entity} at batch size 3");
    }
    let (mean, mean_small) = (scalars(&rrd, "policy/mean"), scalars(&small, "policy/mean"));
    assert_eq!(mean.len(), lengths[0] + lengths[1]);
    assert!(mean.keys().eq(mean_small.keys()));
    for ((t, a), b) in mean.iter().zip(mean_small.values()) {
        let close = a.len() == 2 && b.len() == 2;
        let close = close && a.iter().zip(b).all(|(a, b)| (a - b).abs() < 1e-5);
        assert!(
            close,
            "policy mean at log time {t}: {a:?} at batch 64, {b:?} at 3"
        );
    }

    // Stopped by Ctrl-C once the file is being written: exit 130, and neither the `.rrd` nor
    // its temporary file is left.
    let stopped = tmp.path("stopped.rrd");
    let writing = || {
        std::fs::read_dir(tmp.path("."))
            .expect("list")
            .flatten()
            .any(|e| {
                e.file_name()
                    .to_string_lossy()
                    .starts_with("stopped.rrd.tmp")
            })
    };
    let out = interrupt_when(
        &[
            &"viz",
            &demo.join("dataset"),
            &"--model",
            &demo.join("runs/q0.8-seed0"),
            &"--save",
            &stopped,
        ],
        writing,
    );
    let stderr = crate::util::text(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("stopped.rrd not written"), "{stderr}");
    assert!(!stopped.exists() && !writing());
}

#[test]
fn viz_needs_a_sink_and_names_a_bad_episode() {
    let tmp = Dir::new();
    let (logs, ds) = (tmp.path("logs"), tmp.path("ds"));
    qbc_ok(&[
        &"sim",
        &"-o",
        &logs,
        &"--drives",
        &"2",
        &"--bad",
        &"no-stop:1",
    ]);
    qbc_ok(&[&"ingest", &logs, &"-o", &ds]);
    let none = qbc(&[&"viz", &ds]);
    assert!(!none.status.success());
    let bad = qbc(&[
        &"viz",
        &ds,
        &"--episodes",
        &"9",
        &"--save",
        &tmp.path("x.rrd"),
    ]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(crate::util::text(&bad.stderr).contains("episode 9"));
    assert!(
        !tmp.path("x.rrd").exists(),
        "nothing written for a failed run"
    );
    // Scores of as many frames that are not this dataset's: refused, not shown on its frames.
    // The first episode's fit, so the failure comes after one recording went to the file.
    let dataset = qbc_schemas::Dataset::open(&ds).expect("dataset");
    let frames = dataset.info.total_frames;
    let first: Vec<i64> = (dataset.frames(0).expect("frames").iter())
        .map(|r| r.log_time_ns)
        .collect();
    let sample = |index: i64| qbc_schemas::curation::SampleScore {
        episode_index: 0,
        frame_index: index,
        index,
        log_time_ns: first.get(index as usize).copied().unwrap_or(7),
        logp: -1.0,
        rho: 0.8,
        weight: 1.0,
        surprise: 0.5,
        contradiction: 0.0,
        flagged: false,
    };
    let scores = tmp.path("scores");
    std::fs::create_dir_all(&scores).expect("scores folder");
    qbc_schemas::curation::write_segments(&scores.join("segments.parquet"), &[]).expect("write");
    qbc_schemas::curation::write_episode_scores(&scores.join("episodes.parquet"), &[])
        .expect("write");
    for (rows, says) in [
        (
            (0..frames as i64).map(sample).collect::<Vec<_>>(),
            "episode 1 frame 0 are of another frame",
        ),
        (
            (0..frames as i64).rev().map(sample).collect(),
            "scores dataset row",
        ),
    ] {
        qbc_schemas::curation::write_samples(&scores.join("samples.parquet"), &rows)
            .expect("write");
        let other = qbc(&[
            &"viz",
            &ds,
            &"--scores",
            &scores,
            &"--save",
            &tmp.path("x.rrd"),
        ]);
        let err = crate::util::text(&other.stderr);
        assert!(!other.status.success() && err.contains(says), "{err}");
        let left: Vec<_> = (std::fs::read_dir(tmp.path(".")).expect("read the folder"))
            .filter_map(|f| f.ok())
            .filter(|f| f.file_name().to_string_lossy().starts_with("x.rrd"))
            .collect();
        assert!(left.is_empty(), "nothing left of the file: {left:?}");
    }
}

#[test]
fn train_streams_its_learning_curves_to_an_rrd() {
    let tmp = Dir::new();
    let ds = tmp.path("bars");
    crate::train::bar_dataset(&ds, 4, 8);
    let rrd = tmp.path("curves/run.rrd");
    let run = tmp.path("run");
    let train = |extra: &[&dyn AsRef<std::ffi::OsStr>]| {
        let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![
            &"train",
            &ds,
            &"-o",
            &run,
            &"--epochs",
            &"3",
            &"--batch-size",
            &"8",
            &"--test-episodes=0",
        ];
        args.extend_from_slice(extra);
        qbc(&args)
    };
    let save_alone = train(&[&"--save", &rrd]);
    assert!(!save_alone.status.success(), "--save without --rerun");
    let rerun_alone = train(&[&"--rerun"]);
    assert!(!rerun_alone.status.success(), "--rerun without a sink");
    let streamed = train(&[&"--rerun", &"--save", &rrd]);
    assert!(
        streamed.status.success(),
        "{}",
        String::from_utf8_lossy(&streamed.stderr)
    );
    let (recordings, blueprints) = read_rrd(&rrd);
    assert_eq!(recordings.len(), 1);
    assert!(blueprints >= 1, "a blueprint was sent");
    let (rows, timelines) = &recordings[0];
    // 3 training episodes of 8 frames at batch 8: 3 steps per epoch.
    for (entity, n) in [
        ("train/step/loss", 9),
        ("train/step/nll", 9),
        ("train/step/mean_rho", 9),
        ("train/epoch/loss", 3),
        ("train/epoch/nll", 3),
        ("train/epoch/mean_rho", 3),
        ("test/nll", 3),
    ] {
        assert_eq!(rows.get(entity), Some(&n), "{entity}: {rows:?}");
    }
    for t in ["step", "epoch"] {
        assert!(timelines.iter().any(|n| n == t), "{t} in {timelines:?}");
    }
    let leftovers: Vec<_> = std::fs::read_dir(tmp.path("curves"))
        .expect("curves")
        .map(|e| e.expect("entry").file_name())
        .collect();
    assert_eq!(leftovers.len(), 1, "no temporary file left: {leftovers:?}");
}
