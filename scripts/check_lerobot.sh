#!/usr/bin/env bash
# Loads a qbc dataset with LeRobot itself (not run by CI: lerobot pulls in torch).
#   bash scripts/check_lerobot.sh DATASET_DIR
# lerobot 0.4.4 is the newest release for Python 3.11 (0.6 needs 3.12) and reads v3.0 datasets.
# Installs lerobot into a venv (default .venv-lerobot, override with LEROBOT_VENV) and iterates
# a few frames through `LeRobotDataset("local/qbc", root=DATASET_DIR)`, offline.
set -euo pipefail
dataset=${1:?usage: check_lerobot.sh DATASET_DIR}
venv=${LEROBOT_VENV:-.venv-lerobot}
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet --upgrade pip
  "$venv/bin/pip" install --quiet "lerobot==0.4.4"
fi
HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1 "$venv/bin/python" - "$dataset" <<'PY'
import sys
import lerobot
from lerobot.datasets.lerobot_dataset import LeRobotDataset

root = sys.argv[1]
ds = LeRobotDataset("local/qbc", root=root)
print(f"lerobot {lerobot.__version__ if hasattr(lerobot, '__version__') else '?'}: "
      f"{ds.num_episodes} episodes, {ds.num_frames} frames, fps {ds.fps}")
print("features:", sorted(ds.features))
for i in [0, 1, len(ds) // 2, len(ds) - 1]:
    item = ds[i]
    img = item["observation.image"]
    print(f"frame {i}: episode {int(item['episode_index'])} frame_index {int(item['frame_index'])} "
          f"timestamp {float(item['timestamp']):.3f} action {item['action'].tolist()} "
          f"image {tuple(img.shape)} {img.dtype} range [{float(img.min()):.3f}, {float(img.max()):.3f}] "
          f"task {item['task']!r}")
ep = ds.meta.episodes[0]
print("episode 0:", {k: ep[k] for k in ["episode_index", "length", "dataset_from_index", "dataset_to_index"]})
PY
