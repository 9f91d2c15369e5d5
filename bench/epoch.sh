#!/usr/bin/env bash
# Epoch rate against step rate: a whole `qbc train` epoch (batch assembly, steps, held-out NLL,
# checkpoint, learning curve) against the bare training step of `bench_step`, same kernels,
# same batch, 2 threads. DESIGN/issue target: the epoch within 10 % of the step.
#   bash bench/epoch.sh [LOGS] [EPOCHS]     (default 3 logs of 5 drives, 4 006 frames; 5 epochs)
set -euo pipefail
cd "$(dirname "$0")/.."
logs=${1:-3}
epochs=${2:-5}
work=${BENCH_DIR:-target/bench-epoch}
source bench/build.sh
bin=${CARGO_TARGET_DIR:-target}/release
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
rm -rf "$work" && mkdir -p "$work"
"$bin/examples/bench_logs" "$work/logs" "$logs" 320x240 > /dev/null
"$bin/qbc" ingest "$work/logs" -o "$work/ds" --json > /dev/null
export RAYON_NUM_THREADS=2
"$bin/qbc" train "$work/ds" -o "$work/run" --epochs "$epochs" --batch-size 512 --lr 1e-4 \
  --test-fraction 0.1 --json > "$work/train.json"
python3 - "$work/train.json" "$work/ds/meta/info.json" "$work/run/config.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1])); info = json.load(open(sys.argv[2])); cfg = json.load(open(sys.argv[3]))
frames = info["total_frames"]
# Training frames: the frames of the training episodes.
import pyarrow.parquet as pq, glob, os
eps = pq.read_table(glob.glob(os.path.join(os.path.dirname(sys.argv[2]), "episodes/*/*.parquet"))[0]).to_pydict()
train = sum(l for e, l in zip(eps["episode_index"], eps["length"]) if e in cfg["train_episodes"])
secs = [m["seconds"] for m in r["metrics"]]
later = sorted(secs[1:] or secs)
mid = later[len(later) // 2]
print(f"dataset: {frames} frames, {train} in training episodes; epochs: " + ", ".join(f"{s:.2f}" for s in secs) + " s")
print(f"qbc train epoch (median after the first): {train / mid:.1f} training frames/s")
PY
"$bin/examples/bench_step" 5 10 auto 512
