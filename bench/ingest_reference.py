#!/usr/bin/env python3
"""Reference ingest in Python for the benchmark: the same conversion as `qbc ingest` on a folder of
ROS 2 MCAP logs with JPEG CompressedImage + Joy, using rosbags (reading and CDR), Pillow (JPEG
decode, box resize to 96x96, PNG encode) and pyarrow (Parquet). One process, one thread, as
such a script is usually written. Usage: ingest_reference.py LOG_DIR OUT_DIR
"""
import bisect
import io
import pathlib
import sys
import time

import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

IMAGE = "/camera/camera/color/image_raw/compressed"
JOY = "/whill/states/joy"
STILL = (0.02, 0.1)
SPLIT_NS = 3_000_000_000
MAX_AGE_NS = 200_000_000


def episodes_of(actions):
    """Motion intervals [start, end] by the paper's protocol (3 s still ends a drive)."""
    out, start, still_since = [], None, None
    for t, (f, turn) in actions:
        still = abs(f) <= STILL[0] and abs(turn) <= STILL[1]
        if start is None:
            if not still:
                start, still_since = t, None
        elif not still:
            still_since = None
        else:
            still_since = t if still_since is None else still_since
            if t - still_since >= SPLIT_NS:
                out.append((start, t))
                start, still_since = None, None
    if start is not None:
        out.append((start, actions[-1][0]))
    return out


def convert(path, typestore):
    images, actions = [], []
    with AnyReader([path], default_typestore=typestore) as reader:
        conns = [c for c in reader.connections if c.topic in (IMAGE, JOY)]
        for conn, t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == JOY:
                actions.append((t, (float(msg.axes[1]), float(msg.axes[0]))))
            else:
                images.append((t, bytes(msg.data)))
    actions.sort(key=lambda a: a[0])
    times = [a[0] for a in actions]
    intervals = episodes_of(actions)
    rows = {"png": [], "action": [], "episode": [], "log_time_ns": []}
    for t, jpeg in sorted(images, key=lambda i: i[0]):
        i = bisect.bisect_right(times, t) - 1
        if i < 0 or t - times[i] > MAX_AGE_NS:
            continue
        ta, a = actions[i]
        k = next((k for k, (s, e) in enumerate(intervals) if s <= ta <= e), None)
        if k is None:
            continue
        img = Image.open(io.BytesIO(jpeg)).convert("RGB").resize((96, 96), Image.Resampling.BOX)
        buf = io.BytesIO()
        img.save(buf, format="PNG", compress_level=1)
        rows["png"].append(buf.getvalue())
        rows["action"].append(list(a))
        rows["episode"].append(k)
        rows["log_time_ns"].append(t)
    return rows


def main():
    logs = sorted(pathlib.Path(sys.argv[1]).glob("*.mcap"))
    out = pathlib.Path(sys.argv[2])
    out.mkdir(parents=True, exist_ok=True)
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    start = time.perf_counter()
    frames = 0
    for n, log in enumerate(logs):
        rows = convert(log, typestore)
        frames += len(rows["png"])
        table = pa.table({
            "observation.image": pa.array([{"bytes": b, "path": None} for b in rows["png"]],
                                          pa.struct([("bytes", pa.binary()), ("path", pa.string())])),
            "action": pa.array(rows["action"], pa.list_(pa.float32(), 2)),
            "episode_index": pa.array(rows["episode"], pa.int64()),
            "log_time_ns": pa.array(rows["log_time_ns"], pa.int64()),
        })
        pq.write_table(table, out / f"file-{n:03d}.parquet")
    elapsed = time.perf_counter() - start
    size = sum(p.stat().st_size for p in logs)
    print(f"reference: {len(logs)} logs, {size / 1e6:.1f} MB, {frames} frames in {elapsed:.2f} s: "
          f"{frames / elapsed:.1f} frames/s, {size / 1e6 / elapsed:.2f} MB/s")


if __name__ == "__main__":
    main()
