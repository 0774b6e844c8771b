"""Width and height of a PNG or JPEG from its header, without decoding it.

A compressed image's header can claim any size: a 389-kB PNG of 20000 x 20000 pixels
decodes into 400 MB (1.2 GB in colour). Reading the size first lets a caller skip an
image whose size is not the CameraInfo's before any pixel is allocated.
"""

from __future__ import annotations

import struct
from typing import Any

#: anything with the buffer protocol: bytes, bytearray, memoryview, a uint8 numpy array
Buffer = Any

__all__ = ["encoded_image_size"]

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

#: JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic ...): every
#: 0xC0-0xCF except DHT (C4), JPG (C8) and DAC (CC), which are not frames
_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}

#: markers without a length field: TEM, RST0-7, SOI, EOI
_STANDALONE = frozenset({0x01, *range(0xD0, 0xDA)})


def encoded_image_size(data: Buffer) -> tuple[int, int] | None:
    """``(width, height)`` in pixels of a PNG (IHDR) or JPEG (first start-of-frame).

    Args:
        data: the encoded image bytes (``bytes``, or a 1-D ``uint8`` array).

    Returns:
        The size the header claims, or ``None`` when ``data`` is neither a PNG nor a
        JPEG or its header is cut short (the decoder then decides).
    """
    view = memoryview(data).cast("B")
    head = bytes(view[:8])
    if head == _PNG_SIGNATURE:
        # the IHDR chunk comes first: length (4), b"IHDR", width (4), height (4)
        ihdr = bytes(view[8:24])
        if len(ihdr) < 16 or ihdr[4:8] != b"IHDR":
            return None
        width, height = struct.unpack(">II", ihdr[8:16])
        return int(width), int(height)
    if head[:2] == b"\xff\xd8":
        return _jpeg_size(view)
    return None


def _jpeg_size(data: memoryview) -> tuple[int, int] | None:
    """Walk the JPEG marker segments up to the first start-of-frame (or start-of-scan)."""
    pos, end = 2, len(data)
    while pos + 4 <= end:
        if data[pos] != 0xFF:
            return None  # not at a marker: a corrupt stream
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in _STANDALONE:
            pos += 2
            continue
        (length,) = struct.unpack(">H", data[pos + 2 : pos + 4])
        if marker in _SOF_MARKERS:
            if pos + 9 > end:
                return None
            height, width = struct.unpack(">HH", data[pos + 5 : pos + 9])
            return int(width), int(height)
        if marker == 0xDA or length < 2:  # start of scan before any frame header
            return None
        pos += 2 + length
    return None
