//! Writes the seed corpora of the fuzz targets: `seeds FIXTURES CORPUS`. Logs come from the
//! shared fixtures (written by an independent ROS tool) and the MCAP conformance suite;
//! message payloads are cut out of those logs; the `.db3` seed is the fixture bag cut down to
//! a few messages per topic (the fuzzer is faster on small inputs).

use std::path::{Path, PathBuf};

use qbc_fuzz::{DATASET_FILES, seed_dataset, selector};

/// Payloads kept per topic for the message corpus.
const PER_TOPIC: usize = 8;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    let [fixtures, corpus] = args.as_slice() else {
        return Err("usage: seeds FIXTURES CORPUS".into());
    };
    let put = |target: &str, name: &str, bytes: &[u8]| -> std::io::Result<()> {
        let dir = corpus.join(target);
        std::fs::create_dir_all(&dir)?;
        std::fs::write(dir.join(name), bytes)
    };
    let files = |dir: &Path, ext: &str| -> std::io::Result<Vec<PathBuf>> {
        let mut out: Vec<PathBuf> = std::fs::read_dir(dir)?
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|e| e == ext))
            .collect();
        out.sort();
        Ok(out)
    };
    let name = |p: &Path| {
        p.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    };

    let mut mcaps = files(fixtures, "mcap")?;
    for group in std::fs::read_dir(fixtures.join("mcap-conformance"))?.flatten() {
        if group.path().is_dir() {
            mcaps.extend(files(&group.path(), "mcap")?);
        }
    }
    for p in &mcaps {
        put("mcap", &name(p), &std::fs::read(p)?)?;
    }
    for p in files(fixtures, "bag")? {
        put("bag", &name(&p), &std::fs::read(&p)?)?;
    }

    let db3 = fixtures.join("ros2_rgb8_twist/ros2_rgb8_twist.db3");
    let logs = [
        fixtures.join("ros2_jpeg.mcap"),
        fixtures.join("ros1_bgr8.bag"),
        fixtures.join("ros2_rgb8_twist"),
    ];
    for log in &logs {
        let opened = qbc_ingest::open(log)?;
        let mut per_topic = std::collections::HashMap::<String, usize>::new();
        let mut seeds = Vec::new();
        qbc_ingest::scan(&opened, &|t| t.kind().is_some(), &mut |t, _, data| {
            let n = per_topic.entry(t.name.clone()).or_default();
            if let (Some(kind), Some(wire), true) = (t.kind(), t.wire, *n < PER_TOPIC) {
                *n += 1;
                seeds.push([&[selector(kind, wire)], data].concat());
            }
            Ok(())
        })?;
        for (k, s) in seeds.iter().enumerate() {
            put("message", &format!("{}-{k}", name(log)), s)?;
        }
    }

    let metadata = std::fs::read_to_string(fixtures.join("ros2_rgb8_twist/metadata.yaml"))?;
    put("rosbag2_metadata", "plain.yaml", metadata.as_bytes())?;
    for mode in ["FILE", "MESSAGE"] {
        let compressed = metadata
            .replace("compression_format: ''", "compression_format: zstd")
            .replace("compression_mode: ''", &format!("compression_mode: {mode}"));
        put(
            "rosbag2_metadata",
            &format!("{mode}.yaml"),
            compressed.as_bytes(),
        )?;
    }

    let small = corpus.join("db3-small.db3");
    cut_down(&db3, &small)?;
    put("db3", "ros2_rgb8_twist.db3", &std::fs::read(&small)?)?;
    std::fs::remove_file(&small)?;

    for (k, file) in DATASET_FILES.iter().enumerate() {
        let bytes = std::fs::read(seed_dataset().join(file))?;
        put(
            "dataset",
            &format!("{k}-{}", name(Path::new(file))),
            &[&[k as u8], &bytes[..]].concat(),
        )?;
    }
    Ok(())
}

/// Copies the schema of the `.db3` at `from` and its first messages of each topic to `to`.
fn cut_down(from: &Path, to: &Path) -> rusqlite::Result<()> {
    let src =
        rusqlite::Connection::open_with_flags(from, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)?;
    let dst = rusqlite::Connection::open(to)?;
    let schema: Vec<String> = src
        .prepare("SELECT sql FROM sqlite_master WHERE type = 'table' AND sql IS NOT NULL")?
        .query_map([], |r| r.get(0))?
        .collect::<rusqlite::Result<_>>()?;
    for sql in &schema {
        dst.execute(sql, [])?;
    }
    dst.execute("ATTACH DATABASE ?1 AS src", [from.to_string_lossy()])?;
    dst.execute("INSERT INTO topics SELECT * FROM src.topics", [])?;
    dst.execute(
        &format!(
            "INSERT INTO messages SELECT * FROM src.messages m WHERE \
             (SELECT COUNT(*) FROM src.messages o WHERE o.topic_id = m.topic_id AND o.id < m.id) < {}",
            PER_TOPIC / 2
        ),
        [],
    )?;
    Ok(())
}
