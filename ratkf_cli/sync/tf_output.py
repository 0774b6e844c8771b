"""What the output's ``/tf`` publishes so that the whole output holds one tf tree.

The output copies the input's ``/tf`` and ``/tf_static``; ratkf adds, at each image, only
what is missing to reach the camera optical frame from the world (pose) frame, and never
a transform that gives a frame a second parent. With the input's links (static and
dynamic, parent ← child) known so far:

1. the camera frame is already reachable from the world frame (``--pose-tf``, or an input
   ``/tf`` holding ``world → base_link``): nothing is published;
2. otherwise, with ``R`` the root of the input tree holding the camera frame (following
   parents up from it) and a static chain ``R ← … ← camera``: ``world → R`` such that the
   camera optical frame lands on the camera pose the filters used (for an ``Odometry``
   pose with a ``/tf_static`` chain from its child frame, ``R`` is that child frame and
   the transform is the pose itself);
3. a camera frame without any parent in the input (``--extrinsics`` and no
   ``/tf_static``): ``world → body`` (the pose's child frame) and ``body → camera`` (the
   mount), or ``world → camera`` when the pose names no child frame;
4. nothing copied (``--no-copy-input``): ``world → camera``, the output's only tree.

When none applies (the chain from the camera to ``R`` moves on dynamic ``/tf``, or the
world frame already sits in the camera's tree below ``R``) nothing is published and the
reason is kept in :attr:`OutputTfPlanner.problem` for the run summary.
"""

from __future__ import annotations

from ratkf_cli.geometry.transforms import RigidTransform
from ratkf_cli.logio.records import StaticTransform
from ratkf_cli.sync.tf_tree import StaticTfTree

__all__ = ["OutputTfPlanner", "link"]


def link(parent: str, child: str, transform: RigidTransform) -> StaticTransform:
    """A tf link ``parent <- child`` holding ``transform`` (translation in m)."""
    return StaticTransform(
        parent=parent, child=child, translation=transform.translation, quat_xyzw=transform.quat_xyzw
    )


class OutputTfPlanner:
    """Chooses the output ``/tf`` transforms at each image from the input's tf tree.

    Args:
        static: the input's ``/tf_static`` tree (shared, filled by the caller).
        input_copied: the input's tf topics are copied to the output (so their links are
            part of the output's tree).
    """

    def __init__(self, static: StaticTfTree, input_copied: bool) -> None:
        self._static = static
        self._copied = input_copied
        self._dynamic: dict[str, str] = {}  # child -> parent, from copied dynamic tf topics
        self._published: set[str] = set()  # children the output's /tf has given a parent
        self.problem: str | None = None
        self.conflicts: list[str] = []
        # the tree's parents and the chains composed, per version of the input's links
        self._parents_at: tuple[tuple[int, int], dict[str, str]] | None = None
        self._chain_at: tuple[tuple[int, tuple[str, ...]], RigidTransform] | None = None

    def add_dynamic(self, parent: str, child: str) -> None:
        """Record one link of a copied dynamic tf topic (``parent <- child``)."""
        parent, child = parent.lstrip("/"), child.lstrip("/")
        if child in self._dynamic:
            return
        self._dynamic[child] = parent
        if child in self._published:
            self.conflicts.append(
                f"the input's dynamic tf gives {child!r} the parent {parent!r} after the "
                f"output's /tf had published one; ratkf stops publishing it"
            )
            self._published.discard(child)

    def _parents(self) -> dict[str, str]:
        """``child -> parent`` of the input's links (static and dynamic; not to modify)."""
        version = (self._static.version, len(self._dynamic))  # dynamic links only grow
        if self._parents_at is None or self._parents_at[0] != version:
            parents = {child: parent for parent, child in self._static.links}
            parents.update(self._dynamic)
            self._parents_at = (version, parents)
        return self._parents_at[1]

    @staticmethod
    def _ancestors(frame: str, parents: dict[str, str]) -> list[str]:
        """``frame`` and its parents up to the root (a cycle ends the walk)."""
        chain = [frame]
        while chain[-1] in parents and parents[chain[-1]] not in chain:
            chain.append(parents[chain[-1]])
        return chain

    def plan(
        self,
        world: str,
        camera_frame: str,
        body_frame: str,
        body: RigidTransform,
        camera: RigidTransform,
    ) -> list[StaticTransform]:
        """The links to publish at one image.

        Args:
            world: the world (pose) frame.
            camera_frame: the camera optical frame (CameraInfo ``frame_id``).
            body_frame: the pose's child frame (``""`` when the pose names none).
            body: ``world <- body_frame`` at the image (the interpolated pose).
            camera: ``world <- camera_frame`` at the image (the pose the filters used).

        Returns:
            ``parent <- child`` links (possibly none), each a frame the input leaves
            without a parent.
        """
        world, camera_frame = world.lstrip("/"), camera_frame.lstrip("/")
        body_frame = body_frame.lstrip("/")
        if not self._copied:
            return self._publish([link(world, camera_frame, camera)])
        parents = self._parents()
        up = self._ancestors(camera_frame, parents)
        if world in up:
            return []  # the input already connects them
        root = up[-1]
        if root in parents:  # a cycle in the input's links
            self.problem = f"the input's tf links around {camera_frame!r} form a cycle"
            return []
        if self._ancestors(world, parents)[-1] == root:
            self.problem = (
                f"the world frame {world!r} lies inside the input's tf tree of the camera "
                f"frame {camera_frame!r} (root {root!r}) without being its ancestor"
            )
            return []
        if root == camera_frame:
            if body_frame and body_frame not in (camera_frame, world) and body_frame not in parents:
                mount = body.inverse() @ camera
                return self._publish(
                    [link(world, body_frame, body), link(body_frame, camera_frame, mount)]
                )
            return self._publish([link(world, camera_frame, camera)])
        dynamic = [f for f in up[:-1] if f in self._dynamic]
        if dynamic:
            self.problem = (
                f"the input's tf chain from {root!r} to {camera_frame!r} moves on dynamic "
                f"tf (at {dynamic[0]!r}) and does not reach the world frame {world!r}"
            )
            return []
        key = (self._static.version, tuple(up))
        if self._chain_at is None or self._chain_at[0] != key:  # once per chain and version
            root_from_camera = RigidTransform.identity()
            for child in up[:-1]:  # camera first: compose parent <- child up to the root
                root_from_camera = self._static.edge(parents[child], child) @ root_from_camera
            self._chain_at = (key, root_from_camera.inverse())
        camera_from_root = self._chain_at[1]
        return self._publish([link(world, root, camera @ camera_from_root)])

    def _publish(self, links: list[StaticTransform]) -> list[StaticTransform]:
        self._published.update(lk.child for lk in links)
        return links
