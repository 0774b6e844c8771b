"""PNG and JPEG sizes read from their headers (issue 23: decode bombs)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ratkf_cli.logio import adapters
from ratkf_cli.logio.image_header import encoded_image_size


@pytest.mark.parametrize(
    ("ext", "params"),
    [(".png", []), (".jpg", []), (".jpg", [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])],
)
@pytest.mark.parametrize("channels", [1, 3])
def test_size_of_what_opencv_writes(ext: str, params: list[int], channels: int) -> None:
    shape = (37, 53) if channels == 1 else (37, 53, 3)
    ok, data = cv2.imencode(ext, np.zeros(shape, np.uint8), params)
    assert ok
    assert encoded_image_size(data) == (53, 37)
    assert encoded_image_size(data.tobytes()) == (53, 37)


@pytest.mark.parametrize("data", [b"", b"GIF89a....", b"\xff\xd8\xff", b"\x89PNG\r\n\x1a\n"])
def test_unknown_or_cut_headers_give_none(data: bytes) -> None:
    assert encoded_image_size(data) is None


def _png_claiming(width: int, height: int) -> bytes:
    """A PNG whose IHDR claims ``width x height``, with a tiny (wrong) body."""
    ok, data = cv2.imencode(".png", np.zeros((4, 4), np.uint8))
    raw = bytearray(data.tobytes())
    raw[16:24] = width.to_bytes(4, "big") + height.to_bytes(4, "big")
    return bytes(raw)


def test_a_compressed_image_of_another_size_is_rejected_undecoded() -> None:
    from types import SimpleNamespace

    msg = SimpleNamespace(format="png", data=np.frombuffer(_png_claiming(20000, 20000), np.uint8))
    with pytest.raises(adapters.MessageError) as err:
        adapters.gray_from_image(msg, (640, 480))
    assert err.value.reason == "image_size_mismatch"
    assert "20000x20000" in str(err.value) and "640x480" in str(err.value)
