"""Peak RSS of ``ratkf run`` on a 2-s log, clean and with three PNG decode bombs.

Usage::

    python benchmarks/decode_bombs.py [--seconds 2] [--side 20000] [--bombs 3]

The clean log is simulated (JPEG CompressedImage, CameraInfo 640x480); the bombed copy
has ``--bombs`` of its images replaced by a valid grey PNG of ``side`` x ``side`` pixels
(all zeros, deflated: about 389 kB for 20000 x 20000, 400 MB once decoded). Each run is
a child process whose own ``ru_maxrss`` is read (as in ``memory.py``); the bombs must be
skipped as ``image_size_mismatch`` without being decoded, so the ratio stays near 1.
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import tempfile
import zlib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from memory import _MEASURE  # noqa: E402  (the same child-process RSS measurement)

IMAGE_TOPIC = "/camera/image_raw/compressed"


def png_bomb(side: int) -> bytes:
    """A valid 8-bit grey PNG of ``side`` x ``side`` zero pixels, deflated row by row."""
    deflate = zlib.compressobj(9)
    row = b"\x00" * (1 + side)  # filter byte 0, then the row
    body = b"".join(deflate.compress(row) for _ in range(side)) + deflate.flush()

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(kind + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)

    ihdr = struct.pack(">IIBBBBB", side, side, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", body) + chunk(b"IEND", b"")


def with_bombs(src: Path, dst: Path, bomb: bytes, count: int) -> None:
    """Copy ``src`` into the bare MCAP ``dst``, ``count`` images (spread out) made ``bomb``."""
    import numpy as np
    from mcap.writer import Writer
    from rosbags.highlevel import AnyReader

    with AnyReader([src]) as reader, dst.open("wb") as f:
        images = sum(c.msgcount for c in reader.connections if c.topic == IMAGE_TOPIC)
        victims = {round((k + 1) * images / (count + 1)) for k in range(count)}
        writer = Writer(f)
        writer.start(profile="ros2", library="ratkf-benchmarks")
        store = reader.typestore
        channels: dict[str, int] = {}
        index = 0
        for conn, log_time, raw in reader.messages():
            data = raw
            if conn.topic == IMAGE_TOPIC:
                if index in victims:
                    msg = reader.deserialize(raw, conn.msgtype)
                    msg.format = "png"
                    msg.data = np.frombuffer(bomb, dtype=np.uint8)
                    data = bytes(store.serialize_cdr(msg, conn.msgtype))
                index += 1
            if conn.topic not in channels:
                text, _ = store.generate_msgdef(conn.msgtype, ros_version=2)
                schema = writer.register_schema(conn.msgtype, "ros2msg", text.encode())
                channels[conn.topic] = writer.register_channel(conn.topic, "cdr", schema)
            writer.add_message(channels[conn.topic], log_time, data, log_time)
        writer.finish()


def peak(log: Path, out: Path) -> dict[str, object]:
    """Peak RSS (MiB), seconds and the skip counts of one ``ratkf run`` child."""
    cmd = [sys.executable, "-m", "ratkf_cli", "run", str(log), "-o", str(out), "--force"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    res = subprocess.run(
        [sys.executable, "-c", _MEASURE, *cmd, "--json", "--no-copy-input"],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    info = json.loads(res.stdout)
    if info["rc"] != 0:
        raise SystemExit(f"ratkf run failed: {info['stderr']}")
    summary = json.loads(info["stdout"][info["stdout"].index("{") :])
    return {"mib": info["maxrss_kib"] / 1024, "s": info["s"], "skipped": summary["skipped"]}


def main() -> None:
    """Print the peak RSS of both runs and their ratio."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--side", type=int, default=20000)
    parser.add_argument("--bombs", type=int, default=3)
    opts = parser.parse_args()
    from ratkf_cli.simulate.run import SimulateConfig, simulate
    from ratkf_cli.simulate.scenario import CorridorScenario

    bomb = png_bomb(opts.side)
    with tempfile.TemporaryDirectory() as tmp:
        clean, bombed = Path(tmp) / "clean.mcap", Path(tmp) / "bombed.mcap"
        simulate(SimulateConfig(out=clean, scenario=CorridorScenario(seconds=opts.seconds)))
        with_bombs(clean, bombed, bomb, opts.bombs)
        rows = {
            "clean": peak(clean, Path(tmp) / "o1.mcap"),
            "bombed": peak(bombed, Path(tmp) / "o2.mcap"),
        }
    print(
        f"# {opts.bombs} PNGs of {opts.side}x{opts.side} ({len(bomb) / 1e3:.0f} kB each, "
        f"{opts.side**2 / 1e6:.0f} MB decoded) in a {opts.seconds:g}-s log"
    )
    print(f"{'log':<8}{'run s':>7}{'peak RSS MiB':>14}  skipped")
    for name, r in rows.items():
        print(f"{name:<8}{r['s']:>7.1f}{r['mib']:>14.1f}  {r['skipped']}")
    ratio = float(rows["bombed"]["mib"]) / float(rows["clean"]["mib"])  # type: ignore[arg-type]
    print(f"# peak RSS bombed / clean = {ratio:.3f}")


if __name__ == "__main__":
    main()
