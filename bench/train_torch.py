#!/usr/bin/env python3
"""The PyTorch side of the training benchmark: the same network (scripts/torch_reference.py),
the same batch sizes, Adam, q-log loss, `torch.set_num_threads(THREADS)`.
Usage: train_torch.py [WARMUP] [STEPS] [THREADS]"""
import json
import math
import pathlib
import statistics
import sys
import time

import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "scripts"))
from torch_reference import Policy, log_prob  # noqa: E402

PAPER = {"convs": [{"out": 16, "kernel": 8, "stride": 4, "padding": 2}, {"out": 32, "kernel": 4, "stride": 2, "padding": 1},
                   {"out": 64, "kernel": 4, "stride": 2, "padding": 1}, {"out": 128, "kernel": 4, "stride": 2, "padding": 1},
                   {"out": 128, "kernel": 3, "stride": 1, "padding": 0}],
         "hidden": [128, 128], "action_dim": 2, "log_std_range": [-5.0, 2.0], "eps": 1e-5}


def main():
    warmup, steps, threads = (int(a) for a in (sys.argv[1:] + ["3", "5", "2"])[:3])
    torch.set_num_threads(threads)
    model = Policy(PAPER)
    opt = torch.optim.Adam(model.parameters(), lr=1e-5)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}")
    for batch in (512, 64):
        x, a = torch.rand(batch, 3, 96, 96), torch.rand(batch, 2) * 2 - 1
        times = []
        for i in range(warmup + steps):
            t = time.perf_counter()
            mean, log_std = model(x)
            loss = -((torch.exp(0.2 * log_prob(mean, log_std, a)) - 1) / 0.2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            if i >= warmup:
                times.append(time.perf_counter() - t)
        print(f"torch train step, batch {batch}: {batch / statistics.median(times):.1f} samples/s "
              f"(median of {steps}; fastest {batch / min(times):.1f})")
    with torch.no_grad():
        x = torch.rand(512, 3, 96, 96)
        times = []
        for i in range(warmup + steps):
            t = time.perf_counter()
            model(x)
            if i >= warmup:
                times.append(time.perf_counter() - t)
        print(f"torch inference, batch 512: {512 / statistics.median(times):.1f} frames/s (fastest {512 / min(times):.1f})")
        x = torch.rand(1, 3, 96, 96)
        times = []
        for i in range(70):
            t = time.perf_counter()
            model(x)
            if i >= 20:
                times.append(time.perf_counter() - t)
        print(f"torch latency, batch 1: {1e3 * statistics.median(times):.2f} ms (fastest {1e3 * min(times):.2f})")


if __name__ == "__main__":
    main()
