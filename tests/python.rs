//! Real clients: pyarrow reads the data files (schema, `huggingface` metadata, fixed-size
//! actions) and HF `datasets` decodes `observation.image` to a 96x96 RGB image.
//! Runs when python3 has pyarrow and datasets; CI installs them and sets QBC_REQUIRE_PYTHON=1
//! so a missing module fails there instead of skipping.

use std::process::Command;

use qbc_sim::example::Drive;

use crate::util::{Dir, example, qbc_ok, text};

const CHECK: &str = r#"
import json, sys, glob
import pyarrow.parquet as pq
import datasets
root = sys.argv[1]
files = sorted(glob.glob(f"{root}/data/*/*.parquet"))
t = pq.read_table(files[0])
assert str(t.schema.field("action").type) == "fixed_size_list<item: float>[2]", t.schema
hf = json.loads(t.schema.metadata[b"huggingface"])["info"]["features"]
assert hf["observation.image"] == {"_type": "Image"}, hf
assert hf["action"]["_type"] == "Sequence" and hf["action"]["length"] == 2, hf
info = json.load(open(f"{root}/meta/info.json"))
assert set(info["features"]) == set(t.column_names), (info["features"].keys(), t.column_names)
assert pq.read_metadata(files[0]).num_row_groups == info["total_episodes"]
tasks = pq.read_table(f"{root}/meta/tasks.parquet").to_pandas()
assert list(tasks.index) == ["drive to the stop sign and stop"] and list(tasks["task_index"]) == [0], tasks
eps = pq.read_table(f"{root}/meta/episodes/chunk-000/file-000.parquet").to_pandas()
assert list(eps["episode_index"]) == list(range(info["total_episodes"]))
ds = datasets.load_dataset("parquet", data_files=files, split="train")
img = ds[0]["observation.image"]
assert img.size == (96, 96) and img.mode == "RGB", (img.size, img.mode)
assert len(ds) == info["total_frames"] and len(ds[5]["action"]) == 2
print("ok", len(ds), "frames", img.size, img.mode)
"#;

/// Checks the dataset at `root` with pyarrow and HF `datasets`; false when they are missing
/// (and QBC_REQUIRE_PYTHON is not set), so the caller can say it skipped.
pub fn check_with_python(root: &std::path::Path, scratch: &std::path::Path) -> bool {
    let has = Command::new("python3")
        .args(["-c", "import pyarrow, datasets"])
        .output();
    if !has.as_ref().is_ok_and(|o| o.status.success()) {
        assert!(
            std::env::var_os("QBC_REQUIRE_PYTHON").is_none(),
            "QBC_REQUIRE_PYTHON is set but python3 lacks pyarrow/datasets"
        );
        eprintln!("python3 with pyarrow and datasets not found: round-trip check SKIPPED");
        return false;
    }
    let out = Command::new("python3")
        .args(["-c", CHECK])
        .arg(root)
        .env("HF_DATASETS_OFFLINE", "1")
        .env("HF_HUB_OFFLINE", "1")
        .env("HF_DATASETS_CACHE", scratch.join("hf-cache"))
        .output()
        .expect("python3");
    assert!(
        out.status.success(),
        "python check of {} failed:\n{}\n{}",
        root.display(),
        text(&out.stdout),
        text(&out.stderr)
    );
    assert!(text(&out.stdout).starts_with("ok"), "{}", text(&out.stdout));
    true
}

#[test]
fn pyarrow_and_hf_datasets_read_the_dataset() {
    let tmp = Dir::new();
    let log = tmp.path("x.mcap");
    example(&log, &[Drive::Clean, Drive::Zigzag]);
    qbc_ok(&[&"ingest", &log, &"-o", &tmp.path("ds")]);
    check_with_python(&tmp.path("ds"), &tmp.path("scratch"));
}
