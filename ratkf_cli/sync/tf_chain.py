"""A pose source from dynamic ``/tf``: a frame pair walked through the tf tree.

Each dynamic link keeps its own :class:`PoseBuffer` and is interpolated at the image
stamp (position linear, rotation SLERP); static links come from ``/tf_static``. The chain
``parent <- ... <- child`` may mix both.
"""

from __future__ import annotations

from collections import deque

from ratkf_cli.geometry.transforms import RigidTransform
from ratkf_cli.logio.records import PoseSample, StaticTransform
from ratkf_cli.skips import SkipReason
from ratkf_cli.sync.poses import LookupStatus, PoseBuffer, PoseLookup
from ratkf_cli.sync.tf_tree import StaticTfTree

__all__ = ["TfChainPoses"]

#: A link sample's skip reason from its buffer's (which speaks of poses).
_TF_REASONS = {
    SkipReason.POSE_OUT_OF_ORDER: SkipReason.TF_OUT_OF_ORDER,
    SkipReason.POSE_DUPLICATE: SkipReason.TF_DUPLICATE,
}


class TfChainPoses:
    """``parent <- child`` at any stamp from dynamic links and a static tree.

    Has the pose-source interface the pipeline uses (:meth:`lookup`, :attr:`latest_ns`,
    :meth:`trim_before`, :attr:`child_frame_id`), like :class:`PoseBuffer`.

    Args:
        parent: world frame of the pose (e.g. ``odom``).
        child: moving frame (e.g. ``base_link``).
        static: the ``/tf_static`` tree (shared, filled by the caller).
        max_gap_ns: largest gap between two samples of a link to interpolate across, ns.
    """

    def __init__(self, parent: str, child: str, static: StaticTfTree, max_gap_ns: int) -> None:
        self.parent = parent.lstrip("/")
        self.child = child.lstrip("/")
        self._static = static
        self._max_gap_ns = max_gap_ns
        self._dynamic: dict[tuple[str, str], PoseBuffer] = {}
        self._neighbours: dict[str, set[str]] = {}
        self._path: list[str] | None = None
        self._static_links = 0

    def __len__(self) -> int:
        return sum(len(b) for b in self._dynamic.values())

    @property
    def child_frame_id(self) -> str:
        """The moving frame of the pair."""
        return self.child

    @property
    def dynamic_links(self) -> list[tuple[str, str]]:
        """Every dynamic ``(parent, child)`` link seen so far, sorted."""
        return sorted(self._dynamic)

    def add(self, stamp_ns: int, link: StaticTransform) -> SkipReason | None:
        """Add one dynamic link sample; a skip reason (``tf_out_of_order``,
        ``tf_duplicate``) or ``None``."""
        key = (link.parent, link.child)
        buf = self._dynamic.get(key)
        if buf is None:
            buf = self._dynamic[key] = PoseBuffer(self._max_gap_ns)
            self._neighbours.setdefault(link.parent, set()).add(link.child)
            self._neighbours.setdefault(link.child, set()).add(link.parent)
            self._path = None
        sample = PoseSample(
            stamp_ns=stamp_ns,
            frame_id=link.parent,
            child_frame_id=link.child,
            position=link.translation,
            quat_xyzw=link.quat_xyzw,
            covariance=None,
        )
        reason = buf.add(sample)
        return None if reason is None else _TF_REASONS[reason]

    def _chain(self) -> list[str] | None:
        """Frames from parent to child (breadth first over dynamic and static links)."""
        static_count = len(self._static.links)
        if self._path is not None and static_count == self._static_links:
            return self._path
        self._static_links = static_count
        previous: dict[str, str] = {self.parent: self.parent}
        queue = deque([self.parent])
        while queue:
            frame = queue.popleft()
            if frame == self.child:
                break
            nxt = self._neighbours.get(frame, set()) | self._static.neighbours(frame)
            for other in sorted(nxt):
                if other not in previous:
                    previous[other] = frame
                    queue.append(other)
        if self.child not in previous or self.parent == self.child:
            self._path = None
            return None
        path = [self.child]
        while path[-1] != self.parent:
            path.append(previous[path[-1]])
        self._path = path[::-1]
        return self._path

    def _dynamic_edges(self, path: list[str]) -> list[tuple[tuple[str, str], bool]]:
        """``((parent, child) key, inverted)`` of the dynamic links along ``path``."""
        out = []
        for a, b in zip(path, path[1:], strict=False):
            if (a, b) in self._dynamic:
                out.append(((a, b), False))
            elif (b, a) in self._dynamic:
                out.append(((b, a), True))
        return out

    @property
    def latest_ns(self) -> int | None:
        """The newest stamp every dynamic link of the chain has reached, ns (``None`` while
        the chain is not connected)."""
        path = self._chain()
        if path is None:
            return None
        stamps = [self._dynamic[k].latest_ns for k, _ in self._dynamic_edges(path)]
        if not stamps:
            return None
        return min(s for s in stamps if s is not None)

    def trim_before(self, stamp_ns: int) -> None:
        """Drop samples no longer needed for stamps at or after ``stamp_ns``."""
        for buf in self._dynamic.values():
            buf.trim_before(stamp_ns)

    def lookup(self, stamp_ns: int) -> PoseLookup:
        """``parent <- child`` at ``stamp_ns``, each dynamic link interpolated; never
        extrapolates (the first failing link gives the status)."""
        path = self._chain()
        if path is None:
            return PoseLookup(LookupStatus.BEFORE_RANGE)
        result: RigidTransform | None = None
        for a, b in zip(path, path[1:], strict=False):
            if (a, b) in self._dynamic or (b, a) in self._dynamic:
                inverted = (a, b) not in self._dynamic
                key = (b, a) if inverted else (a, b)
                found = self._dynamic[key].lookup(stamp_ns)
                if found.status is not LookupStatus.OK or found.transform is None:
                    return PoseLookup(found.status)
                edge = found.transform.inverse() if inverted else found.transform
            else:
                edge = self._static.edge(a, b)
            result = edge if result is None else result @ edge
        return PoseLookup(LookupStatus.OK, result, None)
