"""An image claiming a size other than the CameraInfo's is skipped without being decoded.

A 389-kB PNG of 20000 x 20000 pixels decodes into 400 MB; the size is read from the
PNG/JPEG header (or the raw Image's fields) first. Here the header claims 20000 x 20000
over a 4 x 4 body, so an image that is decoded shows as ``bad_image`` (the body does not
match) and one rejected by its header as ``image_size_mismatch``. benchmarks/
decode_bombs.py measures the peak memory with real bombs.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from ratkf_cli.cli import main

from .logtools import rewrite_log

IMAGE = "/camera/image_raw/compressed"
RAW_IMAGE = "/camera/image_raw"


def _png_claiming(width: int, height: int) -> bytes:
    ok, data = cv2.imencode(".png", np.zeros((4, 4), np.uint8))
    assert ok
    raw = bytearray(data.tobytes())
    raw[16:24] = width.to_bytes(4, "big") + height.to_bytes(4, "big")
    return bytes(raw)


def _simulate(tmp: Path, *flags: str) -> Path:
    out = tmp / "log.mcap"
    result = CliRunner().invoke(main, ["simulate", str(out), "--seconds", "2", *flags])
    assert result.exit_code == 0, result.output
    return out


def _run(log: Path, out: Path) -> dict[str, Any]:
    result = CliRunner().invoke(
        main, ["run", str(log), "-o", str(out), "--no-copy-input", "--json", "--max-features", "60"]
    )
    assert result.exit_code == 0, result.output
    return dict(json.loads(result.output))


@pytest.mark.parametrize("fmt", ["png", "jpeg"])
def test_a_compressed_bomb_is_a_size_mismatch(tmp_path: Path, fmt: str) -> None:
    src = _simulate(tmp_path)
    if fmt == "png":
        bomb = _png_claiming(20000, 20000)
    else:  # a JPEG whose start-of-frame claims 20000 x 20000
        ok, data = cv2.imencode(".jpg", np.zeros((8, 8), np.uint8))
        raw = bytearray(data.tobytes())
        sof = raw.index(b"\xff\xc0")
        raw[sof + 5 : sof + 9] = (20000).to_bytes(2, "big") * 2
        bomb = bytes(raw)

    def mutate(topic: str, index: int, msg: Any) -> Any:
        if topic == IMAGE and index in (3, 9, 15):
            msg.format = fmt
            msg.data = np.frombuffer(bomb, dtype=np.uint8)
        return msg

    bad = tmp_path / "bombed.mcap"
    rewrite_log(src, bad, mutate)
    summary = _run(bad, tmp_path / "out.mcap")
    assert summary["skipped"] == {"image_size_mismatch": 3}, summary["skipped"]
    first = summary["first_skip"]["image_size_mismatch"]
    assert "20000x20000" in first and "640x480" in first and "not decoded" in first
    assert summary["images_processed"] == 17


def test_a_raw_image_claiming_more_than_its_data(tmp_path: Path) -> None:
    src = _simulate(tmp_path, "--raw-images")

    def mutate(topic: str, index: int, msg: Any) -> Any:
        if topic == RAW_IMAGE and index == 5:
            msg.height, msg.width, msg.step = 20000, 20000, 20000
        return msg

    bad = tmp_path / "claims.mcap"
    rewrite_log(src, bad, mutate)
    summary = _run(bad, tmp_path / "out.mcap")
    assert summary["skipped"] == {"image_size_mismatch": 1}, summary["skipped"]
    assert (
        "image 20000x20000 but CameraInfo 640x480" in summary["first_skip"]["image_size_mismatch"]
    )
