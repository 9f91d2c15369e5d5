#!/usr/bin/env python3
"""Frame flags of a `qbc demo` folder against the simulator's truth, per scored run.

    python3 bench/frame_flags.py qbc-demo [--held-out 0,1]   (default: from each run's config.json)

For each `scores/<run>/samples.parquet`: precision and recall of qbc's flags (`flagged`) over
the training drives and over all drives, how many false flags lie in the held-out drives and in
the first 3 s of a drive (setting off from rest; `qbc score --skip-start` never flags the first
second or so), and, per bad drive, the median surprise of its departing frames: near ln 2
(0.69) means the policy imitates them, and no rule on the likelihood can find them. The truth is each log's `*.truth.json` (`departs` per frame).
Needs pyarrow (scripts/setup.sh installs it).
"""
import argparse
import glob
import json
import os

import numpy as np
import pyarrow.parquet as pq


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("demo", help="the folder `qbc demo --out` wrote")
    ap.add_argument(
        "--held-out",
        help="episodes held out of training (default: each run's config.json test_episodes)",
    )
    a = ap.parse_args()
    fps = json.load(open(f"{a.demo}/dataset/meta/info.json"))["fps"]
    sources = pq.read_table(f"{a.demo}/dataset/meta/qbc/sources.parquet").to_pylist()
    departs, kind = {}, {}
    for s in sources:
        truth = json.load(open(s["file"].removesuffix(".mcap") + ".truth.json"))
        kind[s["episode_index"]] = truth["drives"][0]["kind"]
        for f in truth["frames"]:
            departs[(s["episode_index"], f["log_time_ns"])] = f["departs"]
    for run in sorted(glob.glob(f"{a.demo}/scores/*/samples.parquet")):
        name = os.path.basename(os.path.dirname(run))
        if a.held_out is not None:
            held_out = {int(e) for e in a.held_out.split(",") if e}
        else:
            config = json.load(open(f"{a.demo}/runs/{name}/config.json"))
            held_out = set(config["test_episodes"])
        rows = pq.read_table(run).to_pydict()
        episode = np.array(rows["episode_index"])
        bad = np.array([departs[(e, t)] for e, t in zip(episode, rows["log_time_ns"])])
        flagged = np.array(rows["flagged"])
        surprise = np.array(rows["surprise"])
        start = np.array(rows["frame_index"]) < 3 * fps
        trained = ~np.isin(episode, list(held_out))

        def pr(mask):
            tp = (flagged & bad & mask).sum()
            fp = (flagged & ~bad & mask).sum()
            fn = (~flagged & bad & mask).sum()
            return f"P {tp / max(tp + fp, 1):.2f} R {tp / max(tp + fn, 1):.2f}"

        false = flagged & ~bad
        per_drive = ", ".join(
            f"{e} {kind[e]} {np.median(surprise[(episode == e) & bad]):.1f}"
            for e in sorted({int(e) for e in episode[bad]})
        )
        print(
            f"{name} (held out {sorted(held_out)}): trained drives {pr(trained)}, "
            f"all drives {pr(np.ones_like(trained))}; false flags {false.sum()}, "
            f"{(false & ~trained).sum()} in held-out drives, "
            f"{(false & start).sum()} in the first 3 s; "
            f"median surprise of departing frames: {per_drive}"
        )


if __name__ == "__main__":
    main()
