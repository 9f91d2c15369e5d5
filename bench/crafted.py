#!/usr/bin/env python3
"""Crafted logs whose length fields claim far more than the file holds, and the peak memory
`qbc inspect` reaches on each (RELIABILITY.md, "Memory bounds of crafted inputs").

    python3 bench/crafted.py QBC_BINARY [DIR]

Writes the files into DIR (default target/crafted), runs `QBC_BINARY inspect FILE` on each under
`/usr/bin/time -f %M` and prints a Markdown table: file, size, what it claims, qbc's first line
about it, peak RSS. Needs the `zstd` command for the one real zstd bomb.
"""
import struct
import subprocess
import sys
from pathlib import Path

MCAP_MAGIC = b"\x89MCAP0\r\n"
BAG_MAGIC = b"#ROSBAG V2.0\n"


def string(s: bytes) -> bytes:
    return struct.pack("<I", len(s)) + s


def record(op: int, body: bytes, length: int | None = None) -> bytes:
    return struct.pack("<BQ", op, len(body) if length is None else length) + body


def header() -> bytes:
    return record(0x01, string(b"ros2") + string(b"crafted"))


def chunk(records: bytes, compression: bytes = b"", uncompressed: int | None = None) -> bytes:
    size = len(records) if uncompressed is None else uncompressed
    body = struct.pack("<QQQI", 0, 0, size, 0) + string(compression)
    return record(0x06, body + struct.pack("<Q", len(records)) + records)


def nested(depth: int) -> bytes:
    inner = b""
    for _ in range(depth):
        inner = chunk(inner)
    return inner


def zstd(data: bytes) -> bytes:
    return subprocess.run(["zstd", "-19", "-c"], input=data, capture_output=True, check=True).stdout


def bag_record(fields: dict[bytes, bytes], data: bytes, header_len: int | None = None) -> bytes:
    head = b"".join(string(k + b"=" + v) for k, v in fields.items())
    n = len(head) if header_len is None else header_len
    return struct.pack("<I", n) + head + string(data)


def files() -> list[tuple[str, str, bytes]]:
    bag_header = bag_record(
        {b"op": b"\x03", b"index_pos": struct.pack("<Q", 0), b"conn_count": struct.pack("<I", 0),
         b"chunk_count": struct.pack("<I", 1)},
        b" " * 16,
    )
    return [
        ("huge_record.mcap", "a record of 2^62 bytes",
         MCAP_MAGIC + header() + record(0x05, b"\0" * 40, 1 << 62)),
        ("huge_chunk.mcap", "a zstd chunk of 2^40 bytes",
         MCAP_MAGIC + header() + chunk(b"\x28\xb5\x2f\xfd" + b"\0" * 8, b"zstd", 1 << 40)),
        ("huge_string.mcap", "a schema name of 4 GiB",
         MCAP_MAGIC + record(0x03, struct.pack("<HI", 1, 0xFFFF_FFFF) + b"ab")),
        ("nested_chunks.mcap", "60 000 nested chunks", MCAP_MAGIC + header() + nested(60_000)),
        ("huge_bag_chunk.bag", "an lz4 chunk of 4 GiB − 1",
         BAG_MAGIC + bag_header + bag_record(
             {b"op": b"\x05", b"compression": b"lz4", b"size": struct.pack("<I", 0xFFFF_FFFF)},
             b"\x04\x22\x4d\x18" + b"\0" * 8)),
        ("huge_bag_header.bag", "a record header of 2 GiB",
         BAG_MAGIC + struct.pack("<I", 1 << 31) + b"op=\x05"),
        ("zstd_bomb_200mib.mcap", "a zstd chunk that really inflates to 200 MiB",
         MCAP_MAGIC + header() + chunk(zstd(b"\0" * (200 << 20)), b"zstd", 200 << 20)),
    ]


def main() -> None:
    qbc = sys.argv[1]
    out = Path(sys.argv[2] if len(sys.argv) > 2 else "target/crafted")
    out.mkdir(parents=True, exist_ok=True)
    print("| file | what it claims | qbc says | peak RSS |")
    print("|---|---|---|---|")
    for name, claim, data in files():
        path = out / name
        path.write_bytes(data)
        rss = out / (name + ".rss")
        run = subprocess.run(["/usr/bin/time", "-f", "%M", "-o", str(rss), qbc, "inspect", str(path)],
                             capture_output=True, text=True)
        said = [l for l in (run.stdout + run.stderr).splitlines() if l.strip()]
        first = next((l for l in said if "fault" in l or "warning" in l or "error" in l
                      or "skipped" in l), said[0] if said else "")
        mb = int(rss.read_text().split()[-1]) / 1024
        size = len(data)
        shown = f"{size / 1e6:.1f} MB" if size > 1e5 else f"{size / 1e3:.1f} KB" if size > 1e3 else f"{size} B"
        print(f"| `{name}` ({shown}) | {claim} | exit {run.returncode}: {first.strip()[:90]} | {mb:.1f} MB |")


if __name__ == "__main__":
    main()
