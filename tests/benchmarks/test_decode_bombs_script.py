"""benchmarks/decode_bombs.py keeps running (small bombs; the figures are not tested)."""

from __future__ import annotations

import subprocess
import sys
import zlib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_png_bomb_is_a_valid_png_of_its_size() -> None:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import decode_bombs as bench
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    import cv2
    import numpy as np

    data = bench.png_bomb(300)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img.shape == (300, 300) and not img.any()
    assert zlib.crc32(data[12:29]) == int.from_bytes(data[29:33], "big")  # IHDR's CRC


def test_decode_bombs_script_prints_the_ratio() -> None:
    res = subprocess.run(
        [sys.executable, "benchmarks/decode_bombs.py", "--seconds", "1", "--side", "2000"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    assert "image_size_mismatch': 3" in res.stdout and "bombed / clean" in res.stdout
