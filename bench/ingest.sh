#!/usr/bin/env bash
# Ingest benchmark: `qbc ingest` against the Python reference (rosbags + Pillow + pyarrow) on the
# same folder of synthetic JPEG logs, on this machine.
#   bash bench/ingest.sh [LOGS] [WIDTHxHEIGHT]      (default 8 logs of 320x240 JPEG at 10 Hz)
set -euo pipefail
cd "$(dirname "$0")/.."
logs=${1:-8}
size=${2:-320x240}
work=${BENCH_DIR:-target/bench-ingest}
python3 -m pip install --quiet --disable-pip-version-check "rosbags==0.11.9" "pyarrow==26.0.1" "pillow==13.0.0"
source bench/build.sh
bin=${CARGO_TARGET_DIR:-target}/release
rm -rf "$work" && mkdir -p "$work"
"$bin/examples/bench_logs" "$work/logs" "$logs" "$size" > /dev/null
mb=$(du -sm --apparent-size "$work/logs" | cut -f1)
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
echo "data: $logs logs, ${mb} MB, $size JPEG"
run_qbc() {
  rm -rf "$work/ds"
  local t0 t1
  t0=$(date +%s.%N)
  "$bin/qbc" ingest "$work/logs" -o "$work/ds" --json "$@" > "$work/report.json"
  t1=$(date +%s.%N)
  python3 - "$work/report.json" "$t0" "$t1" "$mb" "$*" <<'PY'
import json, sys
r = json.load(open(sys.argv[1])); t = float(sys.argv[3]) - float(sys.argv[2]); mb = float(sys.argv[4])
frames = r["dataset"]["total_frames"]
print(f"qbc {sys.argv[5] or '(all cores)'}: {frames} frames in {t:.2f} s: {frames / t:.1f} frames/s, {mb / t:.2f} MB/s")
PY
}
# Three runs each; report every run (the median is the one to quote).
for _ in 1 2 3; do run_qbc; done
for _ in 1 2 3; do run_qbc --jobs 1; done
for _ in 1 2 3; do python3 bench/ingest_reference.py "$work/logs" "$work/reference"; done
# The floor: libjpeg-turbo decoding alone the frames the last run kept; scaled vs full pixels.
"$bin/examples/jpeg_floor" "$work/ds"
