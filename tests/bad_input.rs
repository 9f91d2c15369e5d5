//! Bad input, each kind once: clear errors naming the file, the other logs still converting,
//! nothing half-written, no panic.

use std::path::Path;

use qbc_ingest::Ros2McapWriter;
use qbc_schemas::{Dataset, SplitReason};
use qbc_sim::example::Drive;

use crate::util::{Dir, example, json, qbc, qbc_ok, text};

const T0: i64 = 1_720_000_000_000_000_000;
const MS: i64 = 1_000_000;

/// A log of 10 s: camera at 10 Hz (rgb8 16x12, or `short` bytes per image), joystick at 50 Hz
/// whose every fifth message carries `bad_axis`.
fn write_log(path: &Path, image_bytes: Option<usize>, bad_axis: Option<f32>, with_joy: bool) {
    write_log_with(path, image_bytes, bad_axis, with_joy, 10, 100);
}

/// As [`write_log`], over `seconds` with a camera frame every `camera_ms`.
fn write_log_with(
    path: &Path,
    image_bytes: Option<usize>,
    bad_axis: Option<f32>,
    with_joy: bool,
    seconds: i64,
    camera_ms: i64,
) {
    let mut w = Ros2McapWriter::create(path).expect("create");
    for k in 0..seconds * 50 {
        let t = T0 + k * 20 * MS;
        if with_joy {
            let forward = if k % 5 == 0 {
                bad_axis.unwrap_or(0.5)
            } else {
                0.5
            };
            w.joy("/whill/states/joy", t, t, &[0.1, forward])
                .expect("joy");
        }
        if (k * 20) % camera_ms == 20 {
            let px = vec![128u8; image_bytes.unwrap_or(16 * 12 * 3)];
            w.rgb8_image("/camera/color/image_raw", t, t, 16, 12, &px)
                .expect("image");
        }
    }
    w.finish().expect("finish");
}

/// A log of one frame has no camera rate: it fails alone (exit 3, with advice), instead of
/// being given 1 Hz and failing the whole batch as a camera at another rate.
#[test]
fn a_log_of_one_frame_fails_alone() {
    let tmp = Dir::new();
    let logs = tmp.path("logs");
    std::fs::create_dir_all(&logs).expect("mkdir");
    write_log(&logs.join("a.mcap"), None, None, true);
    write_log_with(&logs.join("b.mcap"), None, None, true, 2, 5000);
    let out = qbc(&[&"ingest", &logs, &"-o", &tmp.path("ds")]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out.stderr));
    let err = text(&out.stderr);
    assert!(
        err.contains("b.mcap") && err.contains("no camera rate to measure"),
        "{err}"
    );
    assert_eq!(Dataset::open(&tmp.path("ds")).expect("open").info.fps, 10);
}

/// A camera slower than 1 Hz (LeRobot's fps is a whole number): the error's advice, `--fps 1`,
/// works, stores one frame per row and says so.
#[test]
fn a_camera_slower_than_one_hertz_is_ingested_with_the_fps_the_error_advises() {
    let tmp = Dir::new();
    let log = tmp.path("slow.mcap");
    write_log_with(&log, None, None, true, 30, 2000);
    let out = qbc(&[&"ingest", &log, &"-o", &tmp.path("ds")]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out.stdout));
    let err = text(&out.stderr);
    assert!(
        err.contains("slow.mcap (0.50 Hz)") && err.contains("--fps"),
        "{err}"
    );
    let ok = qbc_ok(&[&"ingest", &log, &"-o", &tmp.path("ds"), &"--fps", &"1"]);
    assert!(ok.contains("slower than 1 fps"), "{ok}");
    let ds = Dataset::open(&tmp.path("ds")).expect("open");
    assert_eq!(ds.info.fps, 1);
    assert_eq!(
        ds.info.total_frames, 15,
        "every frame of the 30 s, one per row"
    );
    ds.validate().expect("a valid dataset");
}

#[test]
fn nan_and_inf_joystick_values_never_become_labels() {
    let tmp = Dir::new();
    let log = tmp.path("nan.mcap");
    write_log(&log, None, Some(f32::NAN), true);
    let report = json(&qbc_ok(&[
        &"ingest",
        &log,
        &"-o",
        &tmp.path("ds"),
        &"--no-split",
        &"--json",
    ]));
    assert_eq!(
        report["logs"][0]["fault_counts"]["non_finite_action"], 100,
        "{report}"
    );
    let ds = Dataset::open(&tmp.path("ds")).expect("open");
    for row in ds.frames(0).expect("frames") {
        assert!(row.action.iter().all(|v| v.is_finite()));
    }
}

#[test]
fn short_images_are_rejected_and_counted() {
    let tmp = Dir::new();
    let log = tmp.path("short.mcap");
    write_log(&log, Some(100), None, true);
    let out = qbc(&[&"ingest", &log, &"-o", &tmp.path("ds"), &"--no-split"]);
    assert_eq!(out.status.code(), Some(1));
    let err = text(&out.stderr);
    assert!(
        err.contains("short.mcap")
            && err.contains("/camera/color/image_raw")
            && err.contains("height x step"),
        "{err}"
    );
    assert!(!tmp.path("ds").join("meta").exists());
}

#[test]
fn an_unknown_image_encoding_is_a_clear_error() {
    let tmp = Dir::new();
    let log = tmp.path("yuv.mcap");
    let mut w = Ros2McapWriter::create(&log).expect("create");
    for k in 0..100i64 {
        let t = T0 + k * 20 * MS;
        w.joy("/whill/states/joy", t, t, &[0.0, 0.5]).expect("joy");
        let mut m = qbc_ingest::msg::CdrWriter::new();
        m.header(t, "cam")
            .u32(2)
            .u32(2)
            .string("yuv422")
            .u8(0)
            .u32(4)
            .bytes(&[0; 8]);
        w.raw(
            "/camera/color/image_raw",
            "sensor_msgs/msg/Image",
            t,
            &m.finish(),
        )
        .expect("image");
    }
    w.finish().expect("finish");
    let out = qbc(&[&"ingest", &log, &"-o", &tmp.path("ds")]);
    assert_eq!(out.status.code(), Some(1));
    let err = text(&out.stderr);
    assert!(
        err.contains("yuv.mcap") && err.contains("unsupported image encoding \"yuv422\""),
        "{err}"
    );
}

#[test]
fn a_log_without_an_action_topic_names_the_file_and_its_topics() {
    let tmp = Dir::new();
    let log = tmp.path("camera_only.mcap");
    write_log(&log, None, None, false);
    let out = qbc(&[&"ingest", &log, &"-o", &tmp.path("ds")]);
    assert_eq!(out.status.code(), Some(1));
    let err = text(&out.stderr);
    assert!(
        err.contains("camera_only.mcap: no action topic")
            && err.contains("/camera/color/image_raw"),
        "{err}"
    );
}

#[test]
fn empty_and_garbage_files_fail_alone() {
    let tmp = Dir::new();
    let (empty, junk, good) = (
        tmp.path("empty.mcap"),
        tmp.path("junk.bag"),
        tmp.path("good.mcap"),
    );
    std::fs::write(&empty, b"").expect("write");
    std::fs::write(&junk, b"#ROSBAG V2.0\n\xff\xff\xff\xff garbage").expect("write");
    example(&good, &[Drive::Clean]);
    let out = qbc(&[&"ingest", &empty, &junk, &good, &"-o", &tmp.path("ds")]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out.stderr));
    let err = text(&out.stderr);
    assert!(err.contains("empty.mcap: empty file"), "{err}");
    assert!(err.contains("junk.bag"), "{err}");
    assert_eq!(
        Dataset::open(&tmp.path("ds")).expect("open").episodes.len(),
        1
    );
}

/// In a folder, a file named like a log that is not one (a recorder that died before writing
/// its magic) is a failed log, named, with exit code 3; other files stay ignored.
#[test]
fn a_damaged_log_in_a_folder_fails_by_name() {
    let tmp = Dir::new();
    let logs = tmp.path("logs");
    std::fs::create_dir(&logs).expect("mkdir");
    example(&logs.join("good.mcap"), &[Drive::Clean]);
    std::fs::write(logs.join("damaged.mcap"), b"\0\0\0\0 half a header").expect("write");
    std::fs::write(logs.join("notes.txt"), b"driven on Tuesday").expect("write");
    let out = qbc(&[&"ingest", &logs, &"-o", &tmp.path("ds")]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out.stderr));
    let stdout = text(&out.stdout);
    assert!(
        stdout.contains("FAILED") && stdout.contains("damaged.mcap"),
        "{stdout}"
    );
    assert!(!stdout.contains("notes.txt"), "{stdout}");
    // Its error is printed once, on stderr, naming the file; the summary only lists it.
    let all = format!("{stdout}{}", text(&out.stderr));
    assert_eq!(all.matches("damaged.mcap:").count(), 1, "{all}");
    assert_eq!(
        Dataset::open(&tmp.path("ds")).expect("open").episodes.len(),
        1
    );
}

/// Offsets of the chunk records of an MCAP, from its summary.
fn chunk_offsets(path: &Path) -> Vec<(u64, u64)> {
    let data = std::fs::read(path).expect("read");
    let summary = mcap::Summary::read(&data)
        .expect("summary")
        .expect("has summary");
    summary
        .chunk_indexes
        .iter()
        .map(|c| (c.chunk_start_offset, c.chunk_length))
        .collect()
}

#[test]
fn a_corrupt_chunk_is_skipped_and_reported_and_the_rest_kept() {
    let tmp = Dir::new();
    let log = tmp.path("drives.mcap");
    example(&log, &[Drive::Clean, Drive::Clean, Drive::Clean]);
    let clean = json(&qbc_ok(&[
        &"ingest",
        &log,
        &"-o",
        &tmp.path("clean"),
        &"--json",
    ]));
    let chunks = chunk_offsets(&log);
    assert!(chunks.len() >= 3, "{chunks:?}");
    let (offset, length) = chunks[chunks.len() / 2];
    let mut bytes = std::fs::read(&log).expect("read");
    // Overwrite the middle of the compressed records: decompression or the CRC must fail.
    let mid = (offset + length / 2) as usize;
    bytes[mid..mid + 64].iter_mut().for_each(|b| *b ^= 0x5a);
    std::fs::write(&log, &bytes).expect("write");
    let report = json(&qbc_ok(&[
        &"ingest",
        &log,
        &"-o",
        &tmp.path("ds"),
        &"--json",
    ]));
    let faults = report["logs"][0]["faults"].as_array().expect("faults");
    let bad = faults
        .iter()
        .find(|f| f["kind"] == "bad_chunk")
        .unwrap_or_else(|| panic!("{report}"));
    assert_eq!(bad["offset"], offset);
    let (before, after) = (
        clean["dataset"]["total_frames"].as_u64().expect("n"),
        report["dataset"]["total_frames"].as_u64().expect("n"),
    );
    assert!(
        after < before && after >= before / 3,
        "kept {after} of {before} frames"
    );
}

#[test]
fn truncating_a_log_anywhere_never_panics() {
    let tmp = Dir::new();
    let log = tmp.path("drives.mcap");
    example(&log, &[Drive::Clean]);
    let bytes = std::fs::read(&log).expect("read");
    for cut in [9, 100, bytes.len() / 3, bytes.len() / 2, bytes.len() - 30] {
        let path = tmp.path(&format!("cut{cut}.mcap"));
        std::fs::write(&path, &bytes[..cut]).expect("write");
        let out = qbc(&[&"inspect", &path]);
        // Readable (with a truncation warning) or a clean error; never a crash.
        assert!(
            matches!(out.status.code(), Some(0) | Some(1)),
            "cut at {cut}: {:?} {}",
            out.status,
            text(&out.stderr)
        );
        assert!(
            !text(&out.stderr).contains("panicked"),
            "cut at {cut}: {}",
            text(&out.stderr)
        );
    }
}

/// Parameters no input can make valid, missing or foreign files and a dataset from a newer
/// LeRobot: each fails at once with a message naming the flag or the file, and writes nothing.
#[test]
fn bad_parameters_are_refused_naming_the_flag_or_the_file() {
    let tmp = Dir::new();
    let ds = tmp.path("bars");
    crate::train::bar_dataset(&ds, 4, 8);
    let log = tmp.path("a.mcap");
    example(&log, &[Drive::Clean]);
    let newer = tmp.path("newer");
    crate::train::bar_dataset(&newer, 2, 8);
    let info = newer.join(qbc_schemas::layout::INFO);
    let text_of_info = std::fs::read_to_string(&info).expect("info.json");
    std::fs::write(&info, text_of_info.replace("\"v3.0\"", "\"v9.0\"")).expect("write");
    let (ds, log, newer) = (
        ds.display().to_string(),
        log.display().to_string(),
        newer.display().to_string(),
    );
    let out = tmp.path("out").display().to_string();
    let train = |extra: &[&str]| -> Vec<String> {
        let mut a = vec![
            "train",
            &ds,
            "-o",
            &out,
            "--epochs",
            "1",
            "--batch-size",
            "8",
        ];
        a.extend_from_slice(extra);
        a.into_iter().map(String::from).collect()
    };
    let s = |a: &[&str]| -> Vec<String> { a.iter().map(|x| x.to_string()).collect() };
    let cases: Vec<(Vec<String>, &str)> = vec![
        (train(&["--q", "0"]), "--q"),
        (train(&["--q=-0.5"]), "--q"),
        (train(&["--q", "1.5"]), "--q"),
        (train(&["--epochs", "0"]), "--epochs"),
        (train(&["--batch-size", "0"]), "--batch-size"),
        (train(&["--batch-size", "33"]), "--batch-size"),
        (train(&["--lr", "0"]), "--lr"),
        (train(&["--test-fraction", "1"]), "--test-fraction"),
        (s(&["sweep", &ds, "-o", &out, "--q", "0.8,1.2"]), "--q"),
        (s(&["ingest", &log, "-o", &out, "--fps", "0"]), "--fps"),
        (s(&["ingest", &log, "-o", &out, "--size", "0x0"]), "--size"),
        (s(&["ingest", &log, "-o", &out, "--still=-1,0"]), "--still"),
        (
            s(&[
                "ingest",
                &log,
                "-o",
                &out,
                "--data-file-mb",
                "17592186044416",
            ]),
            "--data-file-mb",
        ),
        (
            s(&["train", "no-such-dataset", "-o", &out]),
            "no-such-dataset",
        ),
        (s(&["train", &log, "-o", &out]), &log),
        (s(&["ingest", "no-such.mcap", "-o", &out]), "no-such.mcap"),
        (s(&["score", &ds, "--model", &ds, "-o", &out]), &ds),
        (s(&["train", &newer, "-o", &out]), "codebase_version v9.0"),
    ];
    for (args, named) in &cases {
        let refs: Vec<&dyn AsRef<std::ffi::OsStr>> = args
            .iter()
            .map(|a| a as &dyn AsRef<std::ffi::OsStr>)
            .collect();
        let o = qbc(&refs);
        let err = text(&o.stderr);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(
            err.contains(named),
            "{args:?}: the error does not name {named}: {err}"
        );
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(!Path::new(&out).exists(), "{args:?} wrote {out}");
    }
}

/// An image that does not decode in the middle of a drive is a lost frame: the drive is split
/// there (so `timestamp` stays true after it), the fault is counted, and each piece keeps the
/// raw joystick values of exactly its own frames.
#[test]
fn a_broken_image_mid_drive_splits_the_episode_and_keeps_raw_actions_in_step() {
    let tmp = Dir::new();
    let log = tmp.path("broken.mcap");
    let mut w = Ros2McapWriter::create(&log).expect("create");
    let mut images = 0;
    for k in 0..500i64 {
        let t = T0 + k * 20 * MS;
        w.joy("/whill/states/joy", t, t, &[0.1, 0.5]).expect("joy");
        if k % 5 == 1 {
            // The 50th image is cut short: it cannot be decoded.
            let bytes = if images == 49 { 100 } else { 16 * 12 * 3 };
            w.rgb8_image("/camera/color/image_raw", t, t, 16, 12, &vec![128; bytes])
                .expect("image");
            images += 1;
        }
    }
    w.finish().expect("finish");
    let report = json(&qbc_ok(&[
        &"ingest",
        &log,
        &"-o",
        &tmp.path("ds"),
        &"--json",
    ]));
    assert_eq!(
        report["logs"][0]["fault_counts"]["bad_image"], 1,
        "{report}"
    );
    let ds = Dataset::open(&tmp.path("ds")).expect("open");
    ds.validate().expect("valid");
    let lengths: Vec<u64> = ds.episodes.iter().map(|e| e.length).collect();
    assert_eq!(lengths, [49, 50], "split at the lost frame");
    assert_eq!(ds.sources[0].split_reason, SplitReason::LostFrames);
    for (e, source) in ds.episodes.iter().zip(&ds.sources) {
        let raw = source.raw_action.as_ref().expect("raw actions");
        assert_eq!(raw.values.len() as u64, e.length);
        assert!(raw.values.iter().all(|v| *v == [0.5, f64::from(0.1f32)]));
    }
}

/// Header stamps in the reverse of the recording order: every frame waits in pass 2 for the
/// one stamped first, which comes last. Within `--max-reorder-mb` that is converted; beyond,
/// the log is refused with advice that works, and nothing is written.
#[test]
fn frames_far_out_of_stamp_order_are_refused_beyond_the_reorder_bound() {
    let tmp = Dir::new();
    let log = tmp.path("reversed.mcap");
    let mut w = Ros2McapWriter::create(&log).expect("create");
    let mut noise = 1u32;
    for k in 0..500 {
        let t = T0 + k * 20 * MS;
        w.joy("/whill/states/joy", t, t, &[0.1, 0.5]).expect("joy");
        if k % 5 == 1 {
            // 96x96 of noise: about 27 KB as PNG, 100 frames over 1 MB.
            let px: Vec<u8> = (0..96 * 96 * 3)
                .map(|_| {
                    noise = noise.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    (noise >> 24) as u8
                })
                .collect();
            let stamp = T0 + (500 - k) * 20 * MS;
            w.rgb8_image("/camera/color/image_raw", t, stamp, 96, 96, &px)
                .expect("image");
        }
    }
    w.finish().expect("finish");
    let ingest = |extra: &[&str]| {
        let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![&"ingest", &log, &"-o"];
        let ds = tmp.path("ds");
        args.push(&ds);
        args.extend(extra.iter().map(|a| a as &dyn AsRef<std::ffi::OsStr>));
        qbc(&args)
    };
    let refused = ingest(&["--stamp", "header", "--max-reorder-mb", "1"]);
    assert_eq!(refused.status.code(), Some(1), "{}", text(&refused.stdout));
    let err = text(&refused.stderr);
    assert!(
        err.contains("reversed.mcap")
            && err.contains("--max-reorder-mb")
            && err.contains("--stamp log"),
        "{err}"
    );
    assert!(!tmp.path("ds").join("meta").exists());
    for ok in [&["--stamp", "header"][..], &["--max-reorder-mb", "1"][..]] {
        let out = ingest(ok);
        assert_eq!(out.status.code(), Some(0), "{ok:?}: {}", text(&out.stderr));
        let ds = Dataset::open(&tmp.path("ds")).expect("open");
        assert_eq!(ds.info.total_frames, 100, "{ok:?}");
        std::fs::remove_dir_all(tmp.path("ds")).expect("clean");
    }
}
