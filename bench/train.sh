#!/usr/bin/env bash
# Training benchmark: candle (qbc-train) against PyTorch CPU, same network, batches and threads.
#   TORCH_PYTHON=path/to/python-with-torch bash bench/train.sh [WARMUP] [STEPS]
set -euo pipefail
cd "$(dirname "$0")/.."
warmup=${1:-3}
steps=${2:-5}
python=${TORCH_PYTHON:-python3}
source bench/build.sh
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
RAYON_NUM_THREADS=2 "${CARGO_TARGET_DIR:-target}/release/examples/bench_step" "$warmup" "$steps"
"$python" bench/train_torch.py "$warmup" "$steps" 2
