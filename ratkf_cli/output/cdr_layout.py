"""The CDR rules the encoders of :mod:`ratkf_cli.output.cdr` write with (little endian).

A message is a 4-byte encapsulation header then its fields; each primitive is aligned to
its size counted from the end of that header; a string is a ``uint32`` length including
the NUL, the bytes and the NUL; a sequence is a ``uint32`` count then the elements.

* :class:`CdrStream` writes a message piece by piece (the small fixed parts: headers,
  strings, counts, packed ``struct`` values such as :data:`U32`, :data:`TIME`,
  :data:`POSE_F64`);
* :func:`put_sequence` appends a sequence of fixed-size elements (a ``Landmark``, an
  ``UpdateDiagnostics``, a ``Marker`` whose strings are shared and whose sequences are
  empty) in one go: the type store's field definitions are walked with the CDR rules into
  a numpy structured dtype with explicit offsets for a block of elements (more than one
  when an element's size moves the next one to another alignment phase), and the columns
  are assigned whole.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray
from rosbags.interfaces import Nodetype

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = ["CDR_LE_HEADER", "POSE_F64", "TIME", "U32", "CdrStream", "put_sequence"]

CDR_LE_HEADER = b"\x00\x01\x00\x00"

#: One ``uint32`` (a length, a count).
U32 = struct.Struct("<I")
#: ``builtin_interfaces/Time``: ``sec`` int32, ``nanosec`` uint32.
TIME = struct.Struct("<iI")
#: ``Point``/``Vector3`` ``x y z`` then ``Quaternion`` ``x y z w`` (float64, 8-aligned).
POSE_F64 = struct.Struct("<7d")
_ZEROS = tuple(b"\0" * i for i in range(8))

_BASE_DTYPES: dict[str, str] = {
    "bool": "u1",
    "byte": "u1",
    "char": "u1",
    "int8": "i1",
    "uint8": "u1",
    "int16": "<i2",
    "uint16": "<u2",
    "int32": "<i4",
    "uint32": "<u4",
    "int64": "<i8",
    "uint64": "<u8",
    "float32": "<f4",
    "float64": "<f8",
}

_MAX_ALIGN = 8


def _align(pos: int, size: int) -> int:
    return (pos + size - 1) & -size


class CdrStream:
    """A little-endian CDR message written piece by piece (the small fixed parts).

    ``pos`` counts from the end of the encapsulation header, as the CDR alignment does.
    Each piece is aligned to the size of its first primitive; a piece must be laid out
    so that its own later primitives are aligned too (e.g. several ``float64`` after an
    8-aligned start, or ``uint32`` values only).
    """

    __slots__ = ("_parts", "pos")

    def __init__(self) -> None:
        self._parts: list[bytes] = [CDR_LE_HEADER]
        self.pos = 0

    def put(self, data: bytes, align: int) -> None:
        """Append ``data`` after zero padding to a multiple of ``align`` (1, 2, 4 or 8)."""
        pad = -self.pos % align
        if pad:
            self._parts.append(_ZEROS[pad])
        self._parts.append(data)
        self.pos += pad + len(data)

    def string(self, text: str) -> None:
        """A ``string``: ``uint32`` length counting the NUL, the UTF-8 bytes, the NUL."""
        self.strings((text,))

    def strings(self, texts: Iterable[str]) -> None:
        """Consecutive ``string`` fields (:meth:`string`), in one call."""
        parts, pos, pack = self._parts, self.pos, U32.pack
        for text in texts:
            raw = text.encode("utf-8")
            pad = -pos % 4
            if pad:
                parts.append(_ZEROS[pad])
            parts.append(pack(len(raw) + 1))
            parts.append(raw)
            parts.append(b"\0")
            pos += pad + len(raw) + 5
        self.pos = pos

    def header(self, sec: int, nanosec: int, frame_id: str) -> None:
        """A ``std_msgs/Header`` (``builtin_interfaces/Time`` then ``frame_id``)."""
        raw = frame_id.encode("utf-8")
        self.put(b"".join((TIME.pack(sec, nanosec), U32.pack(len(raw) + 1), raw, b"\0")), 4)

    def getvalue(self) -> bytes:
        """The message: encapsulation header and every piece."""
        return b"".join(self._parts)


class _Layout:
    """Offsets of every leaf field of one message element at a given stream position.

    ``leaves`` maps a dotted path (``pose.position.x``) to ``(dtype, offset)``, offsets
    relative to the stream start (the byte after the encapsulation header). Strings and
    empty-sequence counts are constants, kept in ``consts``; ``end`` is the position after
    the element.
    """

    def __init__(
        self, typestore: Typestore, msgtype: str, pos: int, strings: Mapping[str, str]
    ) -> None:
        self.leaves: dict[str, tuple[np.dtype[Any], int]] = {}
        self.consts: dict[str, Any] = {}
        self._typestore = typestore
        self._strings = strings
        self.end = self._walk(msgtype, pos, "")

    def _first_align(self, desc: Any) -> int:
        kind, detail = desc
        if kind == Nodetype.BASE:
            return 4 if detail[0] == "string" else np.dtype(_BASE_DTYPES[detail[0]]).itemsize
        if kind == Nodetype.NAME:
            return self._first_align(self._typestore.get_msgdef(detail).fields[0][1])
        if kind == Nodetype.ARRAY:
            return self._first_align(detail[0])
        return 4

    def _walk(self, msgtype: str, pos: int, prefix: str) -> int:
        for name, desc in self._typestore.get_msgdef(msgtype).fields:
            path = f"{prefix}{name}"
            kind, detail = desc[0], cast(Any, desc[1])
            if kind == Nodetype.BASE and detail[0] == "string":
                raw = self._strings.get(path, "").encode("utf-8") + b"\0"
                pos = _align(pos, 4)
                self.leaves[f"{path}#len"] = (np.dtype("<u4"), pos)
                self.consts[f"{path}#len"] = len(raw)
                self.leaves[f"{path}#bytes"] = (np.dtype(f"S{len(raw)}"), pos + 4)
                self.consts[f"{path}#bytes"] = raw
                pos += 4 + len(raw)
            elif kind == Nodetype.BASE:
                dtype = np.dtype(_BASE_DTYPES[detail[0]])
                pos = _align(pos, dtype.itemsize)
                self.leaves[path] = (dtype, pos)
                pos += dtype.itemsize
            elif kind == Nodetype.NAME:
                pos = self._walk(detail, pos, f"{path}.")
            elif kind == Nodetype.ARRAY:
                sub, count = detail
                if sub[0] != Nodetype.BASE or sub[1][0] == "string":
                    raise NotImplementedError(f"{msgtype}.{name}: only arrays of numbers")
                dtype = np.dtype(_BASE_DTYPES[sub[1][0]])
                pos = _align(pos, dtype.itemsize)
                self.leaves[path] = (np.dtype((dtype, (count,))), pos)
                pos += dtype.itemsize * count
            else:  # a sequence: only empty ones have a fixed size
                pos = _align(pos, 4)
                self.leaves[f"{path}#count"] = (np.dtype("<u4"), pos)
                self.consts[f"{path}#count"] = 0
                pos += 4
        return pos


class _Block:
    """Consecutive elements laid out as one numpy structured record.

    ``dtype`` has the fields ``"k/path"`` of the block's k-th element; ``stride`` is the
    byte distance to the next block, ``ends[k]`` the end of element k in the block.
    ``template`` is one block's bytes with the constants (strings, empty-sequence counts)
    in place and zero padding, copied into every block before the values are assigned.
    """

    def __init__(self, layouts: list[_Layout], start: int, stride: int) -> None:
        self.size = len(layouts)
        self.stride = stride
        self.ends = [layout.end - start for layout in layouts]
        self.paths = [p for p in layouts[0].leaves if p not in layouts[0].consts]
        self.consts = layouts[0].consts
        self.names = [[f"{k}/{path}" for path in self.paths] for k in range(self.size)]
        names, formats, offsets = [], [], []
        for k, layout in enumerate(layouts):
            for path, (dtype, offset) in layout.leaves.items():
                names.append(f"{k}/{path}")
                formats.append(dtype)
                offsets.append(offset - start)
        self.dtype = np.dtype(
            {"names": names, "formats": formats, "offsets": offsets, "itemsize": stride}
        )
        template = np.zeros(1, dtype=self.dtype)
        for k in range(self.size):
            for path, value in self.consts.items():
                template[f"{k}/{path}"] = value
        self.template = template.view(np.uint8)

    def encode(
        self, n: int, values: Mapping[str, Any], first: int, *, padded: bool = False
    ) -> bytes:
        """Elements ``first … first + n - 1`` of ``values`` (scalars or rows), ``n ≥ 1``.

        ``padded``: keep the padding after the last element (more elements follow).
        """
        size = self.size
        n_blocks = -(-n // size)
        if self.consts:
            raw = np.empty((n_blocks, self.stride), dtype=np.uint8)
            raw[:] = self.template
        else:  # the template is all zeros (padding only)
            raw = np.zeros((n_blocks, self.stride), dtype=np.uint8)
        # frombuffer: the same view as raw.view(self.dtype), without its Python-level checks
        blocks = np.frombuffer(raw, dtype=self.dtype)
        if size == 1:
            self._assign_single(blocks, n, values, first)
        else:
            for k in range(size):
                rows = len(range(k, n, size))
                for path, name in zip(self.paths, self.names[k], strict=True):
                    value = values[path]
                    if getattr(value, "ndim", 0) == 0:  # a scalar (np.ndim costs ~0.5 µs)
                        blocks[name][:rows] = value
                    else:
                        blocks[name][:rows] = value[first + k : first + n : size]
        if padded:
            return raw.tobytes()
        last = n - 1
        return raw.reshape(-1)[: (last // size) * self.stride + self.ends[last % size]].tobytes()

    def _assign_single(
        self, blocks: NDArray[Any], n: int, values: Mapping[str, Any], first: int
    ) -> None:
        """Fill one-element blocks with elements ``first … first + n - 1`` of ``values``."""
        whole = first == 0
        for path, name in zip(self.paths, self.names[0], strict=True):
            value = values[path]
            if getattr(value, "ndim", 0) == 0 or (whole and len(value) == n):
                blocks[name] = value
            else:
                blocks[name] = value[first : first + n]


class _SequenceLayout:
    """Byte layout of ``n`` consecutive fixed-size elements of one message type.

    An element whose size is not a multiple of 8 moves the next one to another alignment
    phase, with other padding. The phases of the elements form a few ``head`` elements
    and then a cycle of ``period`` elements that repeats every ``stride`` bytes.
    """

    def __init__(
        self, typestore: Typestore, msgtype: str, start: int, strings: Mapping[str, str]
    ) -> None:
        probe = _Layout(typestore, msgtype, start, strings)
        item_align = probe._first_align((Nodetype.NAME, msgtype))
        if _align(start, item_align) != start:
            raise ValueError(f"{msgtype}: element start {start} is not aligned")
        layouts: list[_Layout] = []
        starts: list[int] = []
        pos = start
        while pos % _MAX_ALIGN not in [s % _MAX_ALIGN for s in starts]:
            starts.append(pos)
            layouts.append(_Layout(typestore, msgtype, pos, strings))
            pos = _align(layouts[-1].end, item_align)
        j = [s % _MAX_ALIGN for s in starts].index(pos % _MAX_ALIGN)
        self.start = start
        self.head = _Block(layouts[:j], start, starts[j] - start) if j else None
        self.cycle = _Block(layouts[j:], starts[j], pos - starts[j])

    def encode(self, n: int, values: Mapping[str, Any]) -> bytes:
        """The bytes of ``n`` elements: ``values[path]`` is a scalar or ``n`` rows.

        Raises:
            KeyError: a field has no value (a programming error).
        """
        if n == 0:
            return b""
        missing = set(self.cycle.paths) - values.keys()
        if missing:
            raise KeyError(f"no values for {sorted(missing)!r}")
        head = self.head
        if head is None:
            return self.cycle.encode(n, values, 0)
        if n <= head.size:
            return head.encode(n, values, 0)
        return head.encode(head.size, values, 0, padded=True) + self.cycle.encode(
            n - head.size, values, head.size
        )


@functools.cache
def _sequence_layout(
    typestore: Typestore, msgtype: str, start: int, strings: tuple[tuple[str, str], ...]
) -> _SequenceLayout:
    return _SequenceLayout(typestore, msgtype, start, dict(strings))


def put_sequence(
    out: CdrStream,
    typestore: Typestore,
    element_type: str,
    n: int,
    values: Mapping[str, Any],
    strings: Mapping[str, str] | None = None,
) -> None:
    """Append a sequence of ``n`` fixed-size ``element_type`` elements to ``out``: the
    ``uint32`` count, the padding to the first element, the elements."""
    out.put(U32.pack(n), 4)
    if n == 0:
        return
    align = _element_align(typestore, element_type)
    layout = _sequence_layout(
        typestore,
        element_type,
        _align(out.pos, align),
        tuple(sorted((strings or {}).items())) if strings else (),
    )
    out.put(layout.encode(n, values), align)


@functools.cache
def _element_align(typestore: Typestore, element_type: str) -> int:
    probe = _Layout(typestore, element_type, 0, {})
    return probe._first_align((Nodetype.NAME, element_type))
