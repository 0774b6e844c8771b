"""A tree of static transforms with chain look-ups (``/tf_static``)."""

from __future__ import annotations

from collections import deque

from ratkf_cli.errors import SyncError
from ratkf_cli.geometry.transforms import RigidTransform
from ratkf_cli.logio.records import StaticTransform

__all__ = ["StaticTfTree"]


class StaticTfTree:
    """Static links ``parent <- child`` and look-ups along chains of any length."""

    def __init__(self) -> None:
        self._links: dict[tuple[str, str], RigidTransform] = {}
        self._neighbours: dict[str, set[str]] = {}
        #: Links added or replaced so far (a change count for the users' caches).
        self.version = 0

    def add(self, link: StaticTransform) -> None:
        """Add or replace one link."""
        tf = RigidTransform.from_xyz_quat(link.translation, link.quat_xyzw)
        self._links[(link.parent, link.child)] = tf
        self.version += 1
        self._neighbours.setdefault(link.parent, set()).add(link.child)
        self._neighbours.setdefault(link.child, set()).add(link.parent)

    @property
    def frames(self) -> list[str]:
        """Every frame id seen, sorted."""
        return sorted(self._neighbours)

    @property
    def links(self) -> list[tuple[str, str]]:
        """Every ``(parent, child)`` link, sorted."""
        return sorted(self._links)

    def has_link(self, a: str, b: str) -> bool:
        """True when ``a`` and ``b`` are joined by one link (either direction)."""
        return (a, b) in self._links or (b, a) in self._links

    def neighbours(self, frame: str) -> set[str]:
        """Frames linked to ``frame``."""
        return set(self._neighbours.get(frame, ()))

    def root_of(self, frame: str) -> str:
        """The frame at the top of the tree holding ``frame`` (``frame`` itself when it has
        no parent or is unknown)."""
        parents = {c: p for p, c in self._links}
        seen = {frame}
        while frame in parents and parents[frame] not in seen:
            frame = parents[frame]
            seen.add(frame)
        return frame

    def edge(self, a: str, b: str) -> RigidTransform:
        """Transform ``a <- b`` for neighbouring frames."""
        return self._edge(a, b)

    def _edge(self, a: str, b: str) -> RigidTransform:
        """Transform ``a <- b`` for neighbouring frames."""
        if (a, b) in self._links:
            return self._links[(a, b)]
        return self._links[(b, a)].inverse()

    def lookup(self, target: str, source: str) -> RigidTransform:
        """Transform ``target <- source`` composed along the chain of static links.

        Raises:
            SyncError: the frames are not connected.
        """
        target, source = target.lstrip("/"), source.lstrip("/")
        if target == source:
            return RigidTransform.identity()
        if target not in self._neighbours or source not in self._neighbours:
            raise SyncError(
                f"no /tf_static chain from {target!r} to {source!r} "
                f"(frames known: {', '.join(self.frames) or 'none'}); pass --extrinsics"
            )
        previous: dict[str, str] = {target: target}
        queue = deque([target])
        while queue:
            frame = queue.popleft()
            if frame == source:
                break
            for nxt in sorted(self._neighbours[frame]):
                if nxt not in previous:
                    previous[nxt] = frame
                    queue.append(nxt)
        if source not in previous:
            raise SyncError(
                f"no /tf_static chain from {target!r} to {source!r} "
                f"(frames known: {', '.join(self.frames)}); pass --extrinsics"
            )
        result = RigidTransform.identity()
        frame = source
        while frame != target:
            parent = previous[frame]
            result = self._edge(parent, frame) @ result
            frame = parent
        return result
