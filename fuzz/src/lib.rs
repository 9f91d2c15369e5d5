//! What the fuzz targets and the seed generator share: the message selector byte, the `.db3`
//! harness and the dataset harness with its seed dataset.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use qbc_ingest::msg::{MsgKind, Wire};
use qbc_schemas::{
    Dataset, DatasetSpec, DatasetWriter, EpisodeBuilder, RawAction, Source, SplitReason, StagedLog,
};

const KINDS: [MsgKind; 5] = [
    MsgKind::Image,
    MsgKind::CompressedImage,
    MsgKind::Joy,
    MsgKind::Twist,
    MsgKind::TwistStamped,
];

/// The message type (low bits) and wire (high bit: ROS 1) a selector byte names.
pub fn kind_and_wire(select: u8) -> (MsgKind, Wire) {
    let kind = KINDS[usize::from(select & 0x7f) % KINDS.len()];
    let wire = if select & 0x80 != 0 {
        Wire::Ros1
    } else {
        Wire::Cdr
    };
    (kind, wire)
}

/// The selector byte of a message type and wire.
pub fn selector(kind: MsgKind, wire: Wire) -> u8 {
    let k = KINDS.iter().position(|k| *k == kind).unwrap_or(0) as u8;
    k | if wire == Wire::Ros1 { 0x80 } else { 0 }
}

/// Reads the bytes as a `.db3` log through the public reader.
pub fn db3(data: &[u8]) {
    let dir = tempfile::tempdir_in(scratch()).expect("temp dir");
    let path = dir.path().join("log.db3");
    std::fs::write(&path, data).expect("write");
    if let Ok(log) = qbc_ingest::open(&path) {
        let _ = qbc_ingest::scan(&log, &|_| true, &mut |_, _, _| Ok(()));
    }
}

/// The files of the seed dataset the dataset target replaces, by selector byte.
pub const DATASET_FILES: [&str; 4] = [
    "meta/info.json",
    "meta/episodes/chunk-000/file-000.parquet",
    "data/chunk-000/file-000.parquet",
    "meta/stats.json",
];

/// Opens the seed dataset with `DATASET_FILES[input[0]]` replaced by the rest of the input,
/// validates it and decodes every frame.
pub fn dataset(input: &[u8]) {
    let Some((&select, bytes)) = input.split_first() else {
        return;
    };
    let dir = tempfile::tempdir_in(scratch()).expect("temp dir");
    let root = dir.path().join("ds");
    copy_tree(seed_dataset(), &root);
    let file = DATASET_FILES[usize::from(select) % DATASET_FILES.len()];
    std::fs::write(root.join(file), bytes).expect("write");
    let Ok(ds) = Dataset::open(&root) else {
        return;
    };
    let _ = ds.validate();
    let _ = ds.summary();
    let Some(size) = ds.info.image_size() else {
        return;
    };
    for e in 0..ds.episodes.len() as u64 {
        for row in ds.frames(e).into_iter().flatten() {
            let _ = qbc_schemas::decode_frame(&row.png, size);
        }
    }
}

/// A dataset of two short episodes of 8×8 frames, made once per process.
pub fn seed_dataset() -> &'static Path {
    static ROOT: OnceLock<PathBuf> = OnceLock::new();
    ROOT.get_or_init(|| {
        let dir = tempfile::tempdir_in(scratch()).expect("temp dir").keep();
        let root = dir.join("seed");
        let w = DatasetWriter::open(&root, DatasetSpec::new((8, 8), "fuzz")).expect("writer");
        let mut keys = Vec::new();
        for e in 0..2u8 {
            let mut b = EpisodeBuilder::new((8, 8));
            for k in 0..4u8 {
                b.push(&[e * 40 + k; 8 * 8 * 3], [0.5, -0.1], i64::from(k) * 100)
                    .expect("push");
            }
            let key = format!("log{e}");
            let source = Source {
                file: format!("{key}.mcap"),
                key: key.clone(),
                image_topic: "/camera".into(),
                image_type: "sensor_msgs/msg/Image".into(),
                action_topic: "/joy".into(),
                action_type: "sensor_msgs/msg/Joy".into(),
                start_log_time_ns: 0,
                end_log_time_ns: 300,
                split_reason: SplitReason::Stop,
                options_json: "{}".into(),
                raw_action: Some(RawAction {
                    scale: [0.8, 1.0],
                    values: vec![[0.4, -0.1]; 4],
                }),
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
        root
    })
}

/// Where the harnesses write: memory when the machine has `/dev/shm`.
fn scratch() -> PathBuf {
    let shm = Path::new("/dev/shm");
    if shm.is_dir() {
        shm.into()
    } else {
        std::env::temp_dir()
    }
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for e in std::fs::read_dir(from).expect("read dir").flatten() {
        let target = to.join(e.file_name());
        if e.path().is_dir() {
            copy_tree(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), target).expect("copy");
        }
    }
}
