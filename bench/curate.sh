#!/usr/bin/env bash
# Curation benchmark: `qbc score --truth` on simulated datasets, whose truth says which frames
# depart from the clean driver, for q = 0.8 policies trained at one setting with several seeds.
#   bash bench/curate.sh [SETTING] [SIM_SEEDS] [TRAIN_SEEDS] [BAD]
#     SETTING: demo (lr 1e-4, batch 64, 4 epochs; the default) or paper (lr 1e-5, batch 512,
#     100 epochs); SIM_SEEDS "1 2"; TRAIN_SEEDS "0 1 2"; BAD zigzag:3,no-stop:5 (8 of 48
#     drives, 17 %). Every drive is trained on and scored (curation scores what it learned from).
#     paper-epochs: the paper setting with the default 10 % of drives held out, scored after
#     epochs 10, 20, 30, 45, 60 and 100 (one row each; the held-out drives are scored too).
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
  paper-epochs) train=(--lr 1e-5 --batch-size 512) ;;
  *) echo "setting: demo, paper or paper-epochs" >&2; exit 2 ;;
esac
source bench/build.sh
bin=${CARGO_TARGET_DIR:-target}/release/qbc
# One Markdown row of a scored run: RUN SETTING SIM SEED [EPOCH].
row() {
  python3 - "$@" <<'PY'
import json, sys
import numpy as np, pyarrow.parquet as pq
run, cells = sys.argv[1], sys.argv[2:]
t = json.load(open(f"{run}/score.json"))["truth"]
f, e = t["frames"], t["episodes"]
p = f"{f['both'] / f['flagged']:.3f}" if f["flagged"] else "– (none flagged)"
r = f["both"] / max(f["wrong"], 1)
held = json.load(open(f"{run}/config.json"))["test_episodes"]
if held:
    s = pq.read_table(f"{run}/scores/samples.parquet", columns=["episode_index", "logp"])
    logp = np.array(s["logp"])[np.isin(np.array(s["episode_index"]), held)]
    cells.append(f"{-logp.mean():.2f} / {-np.median(logp):.2f}")
print("| " + " | ".join(cells) + f" | {p} / {r:.3f} | {e['both']} of {e['wrong']} | "
      f"{e['flagged'] - e['both']} |")
PY
}
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
if [ "$setting" = paper-epochs ]; then
  echo "| setting | sim seed | train seed | epoch | held-out NLL: mean / median | bad frames: precision / recall | bad episodes flagged | clean episodes flagged |"
  echo "|---|---|---|---|---|---|---|---|"
else
  echo "| setting | sim seed | train seed | bad frames: precision / recall | bad episodes flagged | clean episodes flagged |"
  echo "|---|---|---|---|---|---|"
fi
for sim in $sims; do
  data="$work/sim$sim-${bad//[:,]/-}"
  if [ ! -f "$data/dataset/meta/info.json" ]; then
    rm -rf "$data" && mkdir -p "$data"
    "$bin" sim -o "$data/logs" --drives 48 --bad "$bad" --seed "$sim" > /dev/null
    "$bin" ingest "$data/logs" -o "$data/dataset" > /dev/null
  fi
  for seed in $seeds; do
    run="$data/runs/$setting-q0.8-seed$seed"
    if [ "$setting" = paper-epochs ]; then
      for epochs in 10 20 30 45 60 100; do
        "$bin" train "$data/dataset" -o "$run" --q 0.8 --seed "$seed" "${train[@]}" \
          --epochs "$epochs" --resume --json > /dev/null
        "$bin" score "$data/dataset" --model "$run" -o "$run/scores" --truth "$data/logs" \
          --json > "$run/score.json"
        row "$run" "$setting" "$sim" "$seed" "$epochs"
      done
    else
      "$bin" train "$data/dataset" -o "$run" --q 0.8 --seed "$seed" "${train[@]}" \
        --test-fraction 0 --resume --json > /dev/null
      "$bin" score "$data/dataset" --model "$run" -o "$run/scores" --truth "$data/logs" \
        --json > "$run/score.json"
      row "$run" "$setting" "$sim" "$seed"
    fi
  done
done
