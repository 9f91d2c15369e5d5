#!/usr/bin/env python3
"""PyTorch reference of the qbc policy (DESIGN.md section 6), for interop checks.

Loads RUN/model.safetensors into the same network written in PyTorch with
load_state_dict(strict=True), runs it on every frame of DATASET and compares mean, log_std and
logp with the Parquet written by `qbc predict`. Exit 0 when every value agrees to --tol.

    python3 scripts/torch_reference.py DATASET RUN PREDICTIONS.parquet [--tol 1e-4]
"""
import argparse
import glob
import io
import json
import math
import sys

import numpy as np
import pyarrow.parquet as pq
import torch
from PIL import Image
from safetensors.torch import load_file
from torch import nn


class Policy(nn.Module):
    """conv -> InstanceNorm(affine) -> ReLU x4, conv5 -> flatten -> LayerNorm -> ReLU,
    (fc -> LayerNorm -> ReLU) x2, fc3 -> mean, clamp(log_std)."""

    def __init__(self, cfg):
        super().__init__()
        convs, channels = cfg["convs"], 3
        for i, c in enumerate(convs, 1):
            setattr(self, f"conv{i}", nn.Conv2d(channels, c["out"], c["kernel"], c["stride"], c["padding"]))
            if i < len(convs):
                setattr(self, f"norm{i}", nn.InstanceNorm2d(c["out"], eps=cfg["eps"], affine=True))
            channels = c["out"]
        setattr(self, f"norm{len(convs)}", nn.LayerNorm(channels, eps=cfg["eps"]))
        width = channels
        for i, h in enumerate(cfg["hidden"], 1):
            setattr(self, f"fc{i}", nn.Linear(width, h))
            setattr(self, f"fcnorm{i}", nn.LayerNorm(h, eps=cfg["eps"]))
            width = h
        self.n_conv, self.n_hidden = len(convs), len(cfg["hidden"])
        setattr(self, f"fc{self.n_hidden + 1}", nn.Linear(width, 2 * cfg["action_dim"]))
        self.action_dim, self.log_std_range = cfg["action_dim"], cfg["log_std_range"]

    def forward(self, x):
        for i in range(1, self.n_conv):
            x = torch.relu(getattr(self, f"norm{i}")(getattr(self, f"conv{i}")(x)))
        x = getattr(self, f"conv{self.n_conv}")(x).flatten(1)
        x = torch.relu(getattr(self, f"norm{self.n_conv}")(x))
        for i in range(1, self.n_hidden + 1):
            x = torch.relu(getattr(self, f"fcnorm{i}")(getattr(self, f"fc{i}")(x)))
        out = getattr(self, f"fc{self.n_hidden + 1}")(x)
        a = self.action_dim
        return out[:, :a], out[:, a:].clamp(*self.log_std_range)


def log_prob(mean, log_std, action):
    z = (action - mean) / log_std.exp()
    return (-0.5 * z ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("dataset")
    p.add_argument("run")
    p.add_argument("predictions")
    p.add_argument("--tol", type=float, default=1e-4)
    args = p.parse_args()
    cfg = json.load(open(f"{args.run}/config.json"))["options"]["policy"]
    model = Policy(cfg)
    model.load_state_dict(load_file(f"{args.run}/model.safetensors"), strict=True)
    model.eval()
    rows = []
    for f in sorted(glob.glob(f"{args.dataset}/data/*/*.parquet")):
        t = pq.read_table(f, columns=["observation.image", "action", "index"]).to_pylist()
        rows.extend(t)
    rows.sort(key=lambda r: r["index"])
    pred = pq.read_table(args.predictions).to_pylist()
    pred.sort(key=lambda r: r["index"])
    assert [r["index"] for r in rows] == [r["index"] for r in pred], "predictions do not cover the dataset"
    worst = {"mean": 0.0, "log_std": 0.0, "logp": 0.0}
    with torch.no_grad():
        for start in range(0, len(rows), 256):
            chunk = rows[start:start + 256]
            x = np.stack([np.asarray(Image.open(io.BytesIO(r["observation.image"]["bytes"])).convert("RGB"))
                          for r in chunk]).astype(np.float32) / 255.0
            x = torch.from_numpy(x).permute(0, 3, 1, 2).contiguous()
            a = torch.tensor([r["action"] for r in chunk], dtype=torch.float32)
            mean, log_std = model(x)
            logp = log_prob(mean, log_std, a)
            for k, r in enumerate(pred[start:start + 256]):
                worst["mean"] = max(worst["mean"], float((mean[k] - torch.tensor(r["mean"])).abs().max()))
                worst["log_std"] = max(worst["log_std"], float((log_std[k] - torch.tensor(r["log_std"])).abs().max()))
                worst["logp"] = max(worst["logp"], abs(float(logp[k]) - r["logp"]))
    print(f"torch {torch.__version__}: {len(rows)} frames, strict load ok; max |diff| "
          + ", ".join(f"{k} {v:.2e}" for k, v in worst.items()))
    sys.exit(0 if all(v <= args.tol for v in worst.values()) else 1)


if __name__ == "__main__":
    main()
