#!/usr/bin/env bash
# Peak memory of `qbc ingest` on one long log (issue 12: a log longer than memory streams).
#   bash bench/long_log.sh [MEGABYTES] [WIDTHxHEIGHT]     (default 2048 MB of 640x480 raw rgb8)
# Writes one ROS 2 MCAP of that size (ingest/examples/long_log.rs: a raw camera at 10 Hz, drives
# of 20 s with 5 s stops), ingests it with the release build, and reports the peak resident
# memory two ways: `/usr/bin/time`'s maximum RSS (which counts the pages of the memory-mapped
# log, page cache the kernel can drop) and the peak of anonymous memory (RssAnon, sampled every
# 20 ms), which is what qbc allocates.
set -euo pipefail
cd "$(dirname "$0")/.."
megabytes=${1:-2048}
size=${2:-640x480}
work=${BENCH_DIR:-target/bench-long-log}
source bench/build.sh
bin=${CARGO_TARGET_DIR:-target}/release
mkdir -p "$work"
log="$work/long-$megabytes-$size.mcap"
[ -f "$log" ] || "$bin/examples/long_log" "$log" "$megabytes" "$size"
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(free -g | awk '/Mem:/ {print $2}') GiB"
echo "log: $(du -m --apparent-size "$log" | cut -f1) MB of $size raw rgb8 frames"
rm -rf "$work/ds" "$work/ds.qbc-partial"
t0=$(date +%s.%N)
/usr/bin/time -f "%M" -o "$work/max_rss_kb" "$bin/qbc" ingest "$log" -o "$work/ds" --json > "$work/report.json" &
timer=$!
peak_anon=0
while kill -0 "$timer" 2> /dev/null; do
  pid=$(pgrep -P "$timer" || true)
  if [ -n "$pid" ] && [ -r "/proc/$pid/status" ]; then
    anon=$(awk '/^RssAnon:/ {print $2}' "/proc/$pid/status" 2> /dev/null || echo 0)
    [ "${anon:-0}" -gt "$peak_anon" ] && peak_anon=$anon
  fi
  sleep 0.02
done
wait "$timer"
t1=$(date +%s.%N)
python3 - "$work/report.json" "$t0" "$t1" "$(cat "$work/max_rss_kb")" "$peak_anon" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
t = float(sys.argv[3]) - float(sys.argv[2])
d = r["dataset"]
print(f"ingest: {d['total_frames']} frames in {d['total_episodes']} episodes, {t:.1f} s")
print(f"peak RSS (/usr/bin/time): {int(sys.argv[4]) / 1024:.0f} MB; peak anonymous (RssAnon): {int(sys.argv[5]) / 1024:.0f} MB")
PY
echo "dataset: $(du -sm "$work/ds" | cut -f1) MB"
