#!/usr/bin/env bash
# Curation benchmark: `qbc score --truth` on simulated datasets, whose truth says which frames
# depart from the clean driver, for q = 0.8 policies trained at one setting with several seeds.
#   bash bench/curate.sh [SETTING] [SIM_SEEDS] [TRAIN_SEEDS] [BAD]
#     SETTING: demo (lr 1e-4, batch 64, 4 epochs; the default) or paper (lr 1e-5, batch 512,
#     100 epochs); SIM_SEEDS "1 2"; TRAIN_SEEDS "0 1 2"; BAD zigzag:3,no-stop:5 (8 of 48
#     drives, 17 %). Every drive is trained on and scored (curation scores what it learned from).
set -euo pipefail
cd "$(dirname "$0")/.."
setting=${1:-demo}
sims=${2:-1 2}
seeds=${3:-0 1 2}
bad=${4:-zigzag:3,no-stop:5}
work=${BENCH_DIR:-target/bench-curate}
case $setting in
  demo) train=(--lr 1e-4 --batch-size 64 --epochs 4) ;;
  paper) train=(--lr 1e-5 --batch-size 512 --epochs 100) ;;
  *) echo "setting: demo or paper" >&2; exit 2 ;;
esac
cargo build --release --quiet -p qbc --bin qbc
bin=${CARGO_TARGET_DIR:-target}/release/qbc
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
echo "| setting | sim seed | train seed | bad frames: precision / recall | bad episodes flagged | clean episodes flagged |"
echo "|---|---|---|---|---|---|"
for sim in $sims; do
  data="$work/sim$sim-${bad//[:,]/-}"
  if [ ! -f "$data/dataset/meta/info.json" ]; then
    rm -rf "$data" && mkdir -p "$data"
    "$bin" sim -o "$data/logs" --drives 48 --bad "$bad" --seed "$sim" > /dev/null
    "$bin" ingest "$data/logs" -o "$data/dataset" > /dev/null
  fi
  for seed in $seeds; do
    run="$data/runs/$setting-q0.8-seed$seed"
    "$bin" train "$data/dataset" -o "$run" --q 0.8 --seed "$seed" "${train[@]}" \
      --test-fraction 0 --resume --json > /dev/null
    "$bin" score "$data/dataset" --model "$run" -o "$run/scores" --truth "$data/logs" \
      --json > "$run/score.json"
    python3 - "$run/score.json" "$setting" "$sim" "$seed" <<'PY'
import json, sys
s = json.load(open(sys.argv[1])); t = s["truth"]
f, e = t["frames"], t["episodes"]
p = f"{f['both'] / f['flagged']:.3f}" if f["flagged"] else "– (none flagged)"
r = f["both"] / max(f["wrong"], 1)
print(f"| {sys.argv[2]} | {sys.argv[3]} | {sys.argv[4]} | {p} / {r:.3f} | "
      f"{e['both']} of {e['wrong']} | {e['flagged'] - e['both']} |")
PY
  done
done
