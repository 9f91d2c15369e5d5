//! The shared fixtures (logs written by independent ROS tooling) against their truth files:
//! episode boundaries by the ingest rule, every action, and the image content.

use std::collections::HashMap;
use std::os::unix::fs::PermissionsExt;
use std::path::Path;

use qbc_schemas::{Dataset, decode_png};
use serde_json::Value;

use crate::util::{Dir, fixtures, json, qbc, qbc_ok, text, truth};

const SECOND: i64 = 1_000_000_000;

/// Frames of the truth keyed by log time (unique within a file).
fn by_log_time(truth: &Value) -> HashMap<i64, (usize, &Value)> {
    truth["frames"]
        .as_array()
        .expect("frames")
        .iter()
        .enumerate()
        .map(|(i, f)| (f["log_time_ns"].as_i64().expect("t"), (i, f)))
        .collect()
}

/// Expected `[first, last]` truth frame of each episode under the ingest rule: clean drives
/// end 3 s after the chair stopped, bad drives 3 s into the idle gap that follows them.
fn expected_episodes(truth: &Value, last_frame: usize) -> Vec<(usize, usize)> {
    let frames = truth["frames"].as_array().expect("frames");
    truth["episodes"]
        .as_array()
        .expect("episodes")
        .iter()
        .filter(|e| {
            e["first_frame"]
                .as_u64()
                .is_some_and(|f| f as usize <= last_frame)
        })
        .map(|e| {
            let still_from = match e["label"].as_str() {
                Some("clean") => e["stop_log_time_ns"].as_i64().expect("stop"),
                _ => e["end_log_time_ns"].as_i64().expect("end") + 20_000_000,
            };
            let end = still_from + 3 * SECOND;
            let first = e["first_frame"].as_u64().expect("first") as usize;
            let last = frames
                .iter()
                .enumerate()
                .take(last_frame + 1)
                .filter(|(_, f)| {
                    f["action"]["log_time_ns"]
                        .as_i64()
                        .is_some_and(|t| t <= end)
                })
                .map(|(i, _)| i)
                .max()
                .expect("frames");
            (first, last)
        })
        .collect()
}

/// An independent area-average resize: nearest-upsample both axes to a common multiple of
/// source and target size, then average whole blocks (exact for any ratio).
fn box_resize(rgb: &[u8], w: usize, h: usize, ow: usize, oh: usize) -> Vec<u8> {
    fn gcd(a: usize, b: usize) -> usize {
        if b == 0 { a } else { gcd(b, a % b) }
    }
    let (lx, ly) = (w * ow / gcd(w, ow), h * oh / gcd(h, oh));
    let (ux, uy, bx, by) = (lx / w, ly / h, lx / ow, ly / oh);
    let mut out = Vec::with_capacity(ow * oh * 3);
    for oy in 0..oh {
        for ox in 0..ow {
            for c in 0..3 {
                let mut sum = 0u64;
                for sy in oy * by..(oy + 1) * by {
                    for sx in ox * bx..(ox + 1) * bx {
                        sum += rgb[((sy / uy) * w + sx / ux) * 3 + c] as u64;
                    }
                }
                out.push(((sum as f64) / (bx * by) as f64).round() as u8);
            }
        }
    }
    out
}

fn sha256(b: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(b)
        .iter()
        .map(|x| format!("{x:02x}"))
        .collect()
}

/// The source RGB of every camera message, keyed by log time. The bytes come through qbc's
/// reader but are proved against the truth's `data_sha256` before they are used.
fn source_images(log: &Path, truth: &Value) -> HashMap<i64, Vec<u8>> {
    use qbc_ingest::msg::{self, MsgKind};
    let frames = by_log_time(truth);
    let topic = truth["camera"]["topic"]
        .as_str()
        .expect("topic")
        .to_string();
    let mut out = HashMap::new();
    let log = qbc_ingest::open(log).expect("open log");
    qbc_ingest::scan(&log, &|t| t.name == topic, &mut |t, time, data| {
        let wire = t.wire.expect("wire");
        let (bytes, rgb) = match t.kind() {
            Some(MsgKind::Image) => {
                let m = msg::image(data, wire).expect("image");
                let mut rgb = m.data.to_vec();
                if m.encoding == "bgr8" {
                    rgb.chunks_exact_mut(3).for_each(|p| p.swap(0, 2));
                }
                (m.data.to_vec(), rgb)
            }
            _ => {
                let m = msg::compressed_image(data, wire).expect("compressed");
                let rgb = image::load_from_memory(m.data)
                    .expect("jpeg")
                    .into_rgb8()
                    .into_raw();
                (m.data.to_vec(), rgb)
            }
        };
        if let Some((_, f)) = frames.get(&time) {
            assert_eq!(
                sha256(&bytes),
                f["data_sha256"].as_str().expect("sha"),
                "source bytes at {time}"
            );
            if let Some(h) = f["rgb_sha256"].as_str() {
                assert_eq!(sha256(&rgb), h, "source RGB at {time}");
            }
        }
        out.insert(time, rgb);
        Ok(())
    })
    .expect("scan");
    out
}

struct Expect<'a> {
    stem: &'a str,
    twist_scale: Option<(f64, f64)>,
    last_frame: Option<usize>,
    tolerance: Tolerance,
}

/// How far stored frames may be from the exact area mean of their source images (a JPEG
/// decoded by the `image` crate), in levels: the mean over frames of each frame's mean
/// difference, the largest frame mean, and the largest single difference.
#[derive(Debug, Clone, Copy)]
struct Tolerance {
    mean: f64,
    image_mean: f64,
    pixel: u8,
}

/// Raw frames: rounding of the f32 weights may move a value by one level, rarely (measured on
/// both raw fixtures: no value differs); anything more is a resize bug.
const RAW: Tolerance = Tolerance {
    mean: 0.01,
    image_mean: 0.05,
    pixel: 1,
};

/// JPEG frames decoded at full size (`--full-jpeg-decode`): libjpeg-turbo and the `image`
/// crate's decoder differ by rounding in the inverse DCT and the chroma upsampling only
/// (measured on `ros2_jpeg`: 0.038 levels on average, 0.048 at most per frame, 2 at most).
const JPEG_FULL: Tolerance = Tolerance {
    mean: 0.1,
    image_mean: 0.2,
    pixel: 3,
};

/// JPEG frames decoded in the DCT domain at 1/2 scale (the default): measured on `ros2_jpeg`
/// against this test's reference at 0.23 levels on average, 0.68 at most per frame and 40 for
/// single edge values (README, "Images", gives 0.21 / 0.67 / 40 against libjpeg-turbo's own
/// full decode); the bounds leave a margin for another libjpeg-turbo build.
const JPEG_SCALED: Tolerance = Tolerance {
    mean: 0.35,
    image_mean: 1.0,
    pixel: 56,
};

/// Ingests `log` and checks the dataset against the truth file `stem`.
fn check(dir: &Path, log: &Path, x: Expect<'_>, extra: &[&str]) -> Value {
    let t = truth(dir, x.stem);
    let tmp = Dir::new();
    let out = tmp.path("ds");
    let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![&"ingest", &log, &"-o", &out, &"--json"];
    for e in extra {
        args.push(e);
    }
    let report = json(&qbc_ok(&args));
    let ds = Dataset::open(&out).expect("open dataset");
    ds.validate().expect("valid layout");
    let frames = by_log_time(&t);
    let n_frames = t["frames"].as_array().expect("frames").len();
    let expected = expected_episodes(&t, x.last_frame.unwrap_or(n_frames - 1));
    assert_eq!(
        ds.episodes.len(),
        expected.len(),
        "{}: episode count",
        x.stem
    );
    let (w, h) = (
        t["camera"]["width"].as_u64().expect("w") as usize,
        t["camera"]["height"].as_u64().expect("h") as usize,
    );
    let sources = source_images(log, &t);
    let (mut worst, mut image_means) = (0u8, Vec::new());
    for (e, (first, last)) in ds.episodes.iter().zip(&expected) {
        let rows = ds.frames(e.episode_index).expect("frames");
        let index_of = |row: &qbc_schemas::FrameRow| {
            frames
                .get(&row.log_time_ns)
                .map(|(i, _)| *i)
                .expect("frame is a camera message")
        };
        let (got_first, got_last) = (index_of(&rows[0]), index_of(&rows[rows.len() - 1]));
        assert!(
            got_first.abs_diff(*first) <= 1,
            "{} episode {}: first frame {got_first}, expected {first}",
            x.stem,
            e.episode_index
        );
        assert!(
            got_last.abs_diff(*last) <= 1,
            "{} episode {}: last frame {got_last}, expected {last}",
            x.stem,
            e.episode_index
        );
        // The recorded command is kept beside the action, before scaling and clamping.
        let raw = ds.sources[e.episode_index as usize]
            .raw_action
            .as_ref()
            .expect("raw actions in sources.parquet");
        let (lin, ang) = x.twist_scale.unwrap_or((1.0, 1.0));
        assert_eq!(raw.scale, [lin, ang], "{}: action scale", x.stem);
        assert_eq!(raw.values.len(), rows.len(), "{}: raw actions", x.stem);
        for (row, raw) in rows.iter().zip(&raw.values) {
            let (_, f) = frames[&row.log_time_ns];
            let a = &f["action"];
            let recorded = match x.twist_scale {
                None => [
                    a["forward"].as_f64().expect("forward"),
                    a["turn"].as_f64().expect("turn"),
                ],
                Some(_) => [
                    a["linear_x"].as_f64().expect("lx"),
                    a["angular_z"].as_f64().expect("az"),
                ],
            };
            // Joy axes are float32 on the wire, Twist values float64.
            let exact = if x.twist_scale.is_some() { 1e-12 } else { 1e-6 };
            assert!(
                (raw[0] - recorded[0]).abs() <= exact && (raw[1] - recorded[1]).abs() <= exact,
                "{}: raw action {raw:?} vs recorded {recorded:?}",
                x.stem
            );
            let forward = (recorded[0] / lin).clamp(-1.0, 1.0);
            let turn = (recorded[1] / ang).clamp(-1.0, 1.0);
            assert!(
                (row.action[0] as f64 - forward).abs() <= 1e-6,
                "{}: forward {} vs {forward}",
                x.stem,
                row.action[0]
            );
            assert!(
                (row.action[1] as f64 - turn).abs() <= 1e-6,
                "{}: turn {} vs {turn}",
                x.stem,
                row.action[1]
            );
            let (rgb, dims) = decode_png(&row.png).expect("png");
            assert_eq!(dims, (96, 96));
            let want = box_resize(&sources[&row.log_time_ns], w, h, 96, 96);
            let diffs = rgb.iter().zip(&want).map(|(a, b)| a.abs_diff(*b));
            let (sum, max) = diffs.fold((0u64, 0u8), |(s, m), d| (s + u64::from(d), m.max(d)));
            image_means.push(sum as f64 / rgb.len() as f64);
            worst = worst.max(max);
        }
    }
    let mean = image_means.iter().sum::<f64>() / image_means.len().max(1) as f64;
    let image_mean = image_means.iter().copied().fold(0.0, f64::max);
    let tol = x.tolerance;
    assert!(
        worst <= tol.pixel && mean <= tol.mean && image_mean <= tol.image_mean,
        "{}: frames differ from the area resize of their source by {mean:.3} levels on \
         average, {image_mean:.3} at most per image and {worst} at most (allowed {tol:?})",
        x.stem
    );
    report
}

/// `ros2_jpeg.mcap` ingested with `extra`, checked against its truth within `tolerance`.
fn ros2_jpeg(tolerance: Tolerance, extra: &[&str]) {
    let Some(dir) = fixtures() else { return };
    let expect = Expect {
        stem: "ros2_jpeg",
        twist_scale: None,
        last_frame: None,
        tolerance,
    };
    check(&dir, &dir.join("ros2_jpeg.mcap"), expect, extra);
}

#[test]
fn ros2_mcap_jpeg_matches_truth() {
    ros2_jpeg(JPEG_SCALED, &[]);
}

#[test]
fn ros2_mcap_jpeg_decoded_at_full_size_matches_truth() {
    ros2_jpeg(JPEG_FULL, &["--full-jpeg-decode"]);
}

#[test]
fn rosbag2_db3_rgb8_twist_matches_truth() {
    let Some(dir) = fixtures() else { return };
    let log = dir.join("ros2_rgb8_twist");
    let x = Expect {
        stem: "ros2_rgb8_twist",
        twist_scale: Some((0.8, 1.0)),
        last_frame: None,
        tolerance: RAW,
    };
    check(
        &dir,
        &log,
        x,
        &["--max-linear", "0.8", "--max-angular", "1.0"],
    );
}

/// A Twist log whose commands exceed the scales: the actions are clamped to the stick's range
/// and counted, the raw `linear.x` / `angular.z` stay in `sources.parquet` unchanged.
#[test]
fn a_twist_log_beyond_its_scales_keeps_the_raw_command() {
    let Some(dir) = fixtures() else { return };
    let x = Expect {
        stem: "ros2_rgb8_twist",
        twist_scale: Some((0.4, 0.05)),
        last_frame: None,
        tolerance: RAW,
    };
    // Half and a twentieth of the recording's scales, with the still thresholds scaled alike,
    // so the episodes stay those of the truth.
    let args = [
        "--max-linear",
        "0.4",
        "--max-angular",
        "0.05",
        "--still",
        "0.04,2",
    ];
    let report = check(&dir, &dir.join("ros2_rgb8_twist"), x, &args);
    let clamped = report["logs"][0]["fault_counts"]["clamped_action"].as_u64();
    assert!(clamped.is_some_and(|n| n > 0), "clamps counted: {report}");
}

/// rosbag2 folders live wherever users put them: a `.db3` under a folder whose name holds the
/// characters that end or escape a URI path reads like any other.
#[test]
fn a_db3_under_a_folder_named_with_uri_characters_reads() {
    let Some(dir) = fixtures() else { return };
    let tmp = tempfile::tempdir().expect("tmp");
    let odd = tmp.path().join("we#ird?dir %41").join("ros2_rgb8_twist");
    std::fs::create_dir_all(&odd).expect("mkdir");
    for e in std::fs::read_dir(dir.join("ros2_rgb8_twist")).expect("fixture") {
        let e = e.expect("entry");
        std::fs::copy(e.path(), odd.join(e.file_name())).expect("copy");
    }
    let topics = |log: &Path| json(&qbc_ok(&[&"inspect", &log, &"--json"]))[0]["topics"].clone();
    assert_eq!(topics(&odd), topics(&dir.join("ros2_rgb8_twist")));
}

/// rosbag2's two zstd compression modes, made from the plain fixture bag as `ros2 bag record
/// --compression-mode file|message` lays them out: both ingest into the same frames as the
/// plain bag.
#[test]
fn rosbag2_file_and_message_compression_read_like_the_plain_bag() {
    let Some(dir) = fixtures() else { return };
    let plain = dir.join("ros2_rgb8_twist");
    let tmp = tempfile::tempdir().expect("tmp");
    let metadata = std::fs::read_to_string(plain.join("metadata.yaml")).expect("metadata");
    let declare = |mode: &str, file: &str| {
        metadata
            .replace("compression_format: ''", "compression_format: zstd")
            .replace("compression_mode: ''", &format!("compression_mode: {mode}"))
            .replace("- ros2_rgb8_twist.db3", &format!("- {file}"))
    };
    // FILE: the storage file is one zstd stream.
    let file_mode = tmp.path().join("file_mode");
    std::fs::create_dir(&file_mode).expect("mkdir");
    let db3 = std::fs::File::open(plain.join("ros2_rgb8_twist.db3")).expect("db3");
    let out = std::fs::File::create(file_mode.join("ros2_rgb8_twist.db3.zstd")).expect("create");
    zstd::stream::copy_encode(db3, out, 3).expect("compress");
    std::fs::write(
        file_mode.join("metadata.yaml"),
        declare("FILE", "ros2_rgb8_twist.db3.zstd"),
    )
    .expect("write");
    // MESSAGE: every payload is a zstd frame inside a plain .db3.
    let message_mode = tmp.path().join("message_mode");
    std::fs::create_dir(&message_mode).expect("mkdir");
    let copy = message_mode.join("ros2_rgb8_twist.db3");
    std::fs::copy(plain.join("ros2_rgb8_twist.db3"), &copy).expect("copy");
    std::fs::set_permissions(&copy, std::fs::Permissions::from_mode(0o644)).expect("chmod");
    let db = rusqlite::Connection::open(&copy).expect("sqlite");
    let payloads: Vec<(i64, Vec<u8>)> = db
        .prepare("SELECT id, data FROM messages")
        .expect("select")
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
        .expect("rows")
        .collect::<Result<_, _>>()
        .expect("rows");
    for (id, data) in payloads {
        let packed = zstd::bulk::compress(&data, 3).expect("compress");
        db.execute(
            "UPDATE messages SET data = ?1 WHERE id = ?2",
            rusqlite::params![packed, id],
        )
        .expect("update");
    }
    drop(db);
    std::fs::write(
        message_mode.join("metadata.yaml"),
        declare("MESSAGE", "ros2_rgb8_twist.db3"),
    )
    .expect("write");

    let rows = |log: &Path, name: &str| {
        let ds = tmp.path().join(name);
        qbc_ok(&[&"ingest", &log, &"-o", &ds, &"--max-linear", &"0.8"]);
        let ds = Dataset::open(&ds).expect("dataset");
        let mut all = Vec::new();
        for e in 0..ds.episodes.len() as u64 {
            all.extend(ds.frames(e).expect("frames"));
        }
        all
    };
    let want = rows(&plain, "plain");
    assert!(!want.is_empty());
    assert!(
        rows(&file_mode, "file") == want,
        "FILE mode differs from the plain bag"
    );
    assert!(
        rows(&message_mode, "message") == want,
        "MESSAGE mode differs from the plain bag"
    );
    // A storage file that inflates to no database: the error names it, not its temporary
    // inflated copy (gone when the error is read).
    let broken = tmp.path().join("broken");
    std::fs::create_dir(&broken).expect("mkdir");
    let garbage = b"not an SQLite database ".repeat(200);
    let packed = zstd::bulk::compress(&garbage, 3).expect("compress");
    std::fs::write(broken.join("ros2_rgb8_twist.db3.zstd"), packed).expect("write");
    std::fs::write(
        broken.join("metadata.yaml"),
        declare("FILE", "ros2_rgb8_twist.db3.zstd"),
    )
    .expect("write");
    let out = qbc(&[&"ingest", &broken, &"-o", &tmp.path().join("b")]);
    let err = text(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("ros2_rgb8_twist.db3.zstd") && !err.contains("qbc-inflated"),
        "{err}"
    );
}

/// A `.db3` row whose payload is text, not a blob, is one lost message (a `bad_record` fault), as a bad
/// record of MCAP or a bag, not the loss of the whole log.
#[test]
fn a_db3_row_whose_payload_is_not_a_blob_is_one_lost_message() {
    let Some(dir) = fixtures() else { return };
    let plain = dir.join("ros2_rgb8_twist");
    let tmp = tempfile::tempdir().expect("tmp");
    let bag = tmp.path().join("bag");
    std::fs::create_dir(&bag).expect("mkdir");
    for f in ["metadata.yaml", "ros2_rgb8_twist.db3"] {
        std::fs::copy(plain.join(f), bag.join(f)).expect("copy");
        std::fs::set_permissions(bag.join(f), std::fs::Permissions::from_mode(0o644))
            .expect("chmod");
    }
    let db = rusqlite::Connection::open(bag.join("ros2_rgb8_twist.db3")).expect("sqlite");
    db.execute(
        "UPDATE messages SET data = 'not a blob' WHERE id = (SELECT MIN(id) FROM messages)",
        [],
    )
    .expect("update");
    drop(db);
    let ds = tmp.path().join("ds");
    let report = json(&qbc_ok(&[
        &"ingest",
        &bag,
        &"-o",
        &ds,
        &"--max-linear",
        &"0.8",
        &"--json",
    ]));
    let faults = &report["logs"][0]["fault_counts"];
    assert_eq!(faults["bad_record"].as_u64(), Some(1), "{report}");
    assert!(
        report["dataset"]["total_frames"].as_u64() > Some(0),
        "{report}"
    );
}

#[test]
fn ros1_bag_bgr8_lz4_matches_truth() {
    let Some(dir) = fixtures() else { return };
    check(
        &dir,
        &dir.join("ros1_bgr8.bag"),
        Expect {
            stem: "ros1_bgr8",
            twist_scale: None,
            last_frame: None,
            tolerance: RAW,
        },
        &[],
    );
}

#[test]
fn truncated_mcap_recovers_every_complete_chunk() {
    let Some(dir) = fixtures() else { return };
    let fault = &truth(&dir, "ros2_jpeg_truncated")["fault"];
    let log = dir.join("ros2_jpeg_truncated.mcap");
    // inspect: exactly the messages of the complete chunks, per topic, and a truncation warning.
    let inspected = json(&qbc_ok(&[&"inspect", &log, &"--json"]));
    let topics = inspected[0]["topics"].as_array().expect("topics");
    for (name, n) in fault["recoverable_messages_by_topic"]
        .as_object()
        .expect("by topic")
    {
        let got = topics
            .iter()
            .find(|t| t["name"] == *name)
            .map(|t| t["count"].clone());
        assert_eq!(got, Some(n.clone()), "{name}");
    }
    let faults = inspected[0]["faults"].as_array().expect("faults");
    assert!(
        faults.iter().any(|f| f["kind"] == "truncated"),
        "{faults:?}"
    );
    // ingest: frames 0..553 of the full file's truth, episodes 0 and 1.
    let last = fault["recoverable_frame_range"][1].as_u64().expect("range") as usize;
    let report = check(
        &dir,
        &log,
        Expect {
            stem: "ros2_jpeg",
            twist_scale: None,
            last_frame: Some(last),
            tolerance: JPEG_SCALED,
        },
        &[],
    );
    let counts = &report["logs"][0]["fault_counts"];
    assert_eq!(counts["truncated"], 1, "{report}");
}

#[test]
fn garbage_fails_alone_with_a_clear_error() {
    let Some(dir) = fixtures() else { return };
    let tmp = Dir::new();
    let garbage = dir.join("garbage.bin");
    let out = qbc(&[&"ingest", &garbage, &"-o", &tmp.path("ds")]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        text(&out.stderr).contains("garbage.bin: unknown format"),
        "{}",
        text(&out.stderr)
    );
    assert!(
        !tmp.path("ds").join("meta").exists(),
        "nothing written for a failed log"
    );
    // Beside a good log: the good one converts, the exit code says one failed.
    let good = dir.join("ros1_bgr8.bag");
    let out = qbc(&[&"ingest", &garbage, &good, &"-o", &tmp.path("ds")]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out.stderr));
    assert_eq!(
        Dataset::open(&tmp.path("ds"))
            .expect("dataset")
            .episodes
            .len(),
        2
    );
}

/// The MCAP project's conformance files (171 writer-feature combinations, with and without
/// chunks, indexes and summary): every message of every channel is counted with its log-time
/// range, and a valid file gets no fault at all.
#[test]
fn the_mcap_conformance_suite_reads_every_message_without_a_fault() {
    let Some(dir) = fixtures() else { return };
    let mut files: Vec<std::path::PathBuf> = std::fs::read_dir(dir.join("mcap-conformance"))
        .expect("suite")
        .flat_map(|group| {
            std::fs::read_dir(group.expect("group").path())
                .into_iter()
                .flatten()
        })
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    assert_eq!(files.len(), 171, "the suite's files");
    let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![&"inspect", &"--json"];
    args.extend(files.iter().map(|f| f as &dyn AsRef<std::ffi::OsStr>));
    let report = json(&qbc_ok(&args));
    let report = report.as_array().expect("one inspection per file");
    assert_eq!(report.len(), files.len());
    for (file, got) in files.iter().zip(report) {
        let expected: Value =
            serde_json::from_slice(&std::fs::read(file.with_extension("json")).expect("json"))
                .expect("records");
        let field = |r: &Value, name: &str| -> Value {
            r["fields"]
                .as_array()
                .and_then(|f| f.iter().find(|kv| kv[0] == name))
                .map_or(Value::Null, |kv| kv[1].clone())
        };
        let records = expected["records"].as_array().expect("records");
        let topic_of: HashMap<String, String> = records
            .iter()
            .filter(|r| r["type"] == "Channel")
            .map(|r| (field(r, "id").to_string(), field(r, "topic").to_string()))
            .collect();
        // topic -> (count, first, last log time)
        let mut want: HashMap<String, (u64, i64, i64)> = HashMap::new();
        for m in records.iter().filter(|r| r["type"] == "Message") {
            let t: i64 = field(m, "log_time")
                .as_str()
                .expect("time")
                .parse()
                .expect("int");
            let e = want
                .entry(topic_of[&field(m, "channel_id").to_string()].clone())
                .or_insert((0, t, t));
            *e = (e.0 + 1, e.1.min(t), e.2.max(t));
        }
        let have: HashMap<String, (u64, i64, i64)> = got["topics"]
            .as_array()
            .expect("topics")
            .iter()
            .filter(|t| t["count"].as_u64() > Some(0))
            .map(|t| {
                let n = |k: &str| t[k].as_i64().expect(k);
                (
                    t["name"].to_string(),
                    (n("count") as u64, n("first_ns"), n("last_ns")),
                )
            })
            .collect();
        assert_eq!(have, want, "{}", file.display());
        assert_eq!(got["faults"], serde_json::json!([]), "{}", file.display());
    }
}
