//! `qbc viz`: the `.rrd` it writes, read back by Rerun's own loader, holds one recording per
//! episode with every entity on the three timelines, and a blueprint.

use std::collections::BTreeMap;

use crate::util::{Dir, json, qbc, qbc_ok};

/// One recording of an `.rrd`: rows per entity (temporal data only) and its timelines.
type Recording = (BTreeMap<String, usize>, Vec<String>);

/// The recordings of an `.rrd` and its number of blueprints.
fn read_rrd(path: &std::path::Path) -> (Vec<Recording>, usize) {
    let mut file = std::fs::File::open(path).expect("open rrd");
    let stores = rerun::ChunkStore::from_rrd_reader(&rerun::ChunkStoreConfig::DEFAULT, &mut file)
        .expect("Rerun reads the rrd back");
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
    let segments = qbc_schemas::curation::read_segments(&demo.join("scores/segments.parquet"))
        .expect("segments");
    let rrd = tmp.path("demo.rrd");
    let summary = json(&qbc_ok(&[
        &"viz",
        &demo.join("dataset"),
        &"--model",
        &demo.join("run"),
        &"--scores",
        &demo.join("scores"),
        &"--episodes",
        &"0,1",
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
    let flagged = segments.iter().filter(|s| s.episode_index < 2).count();
    assert_eq!(logged_segments, flagged, "a text line per flagged segment");
    seen.sort();
    let mut want = vec![lengths[0], lengths[1]];
    want.sort();
    assert_eq!(seen, want);
}

#[test]
fn viz_needs_a_sink_and_names_a_bad_episode() {
    let tmp = Dir::new();
    let demo = tmp.path("demo");
    qbc_ok(&[&"demo", &"--quick", &"--out", &demo, &"--json"]);
    let none = qbc(&[&"viz", &demo.join("dataset")]);
    assert!(!none.status.success());
    let bad = qbc(&[
        &"viz",
        &demo.join("dataset"),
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
}
