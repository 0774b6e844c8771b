"""The one interface of the update kernels: a landmark block, a camera, one chunk driver.

A bank gathers the columns of the landmarks an image observes into a
:class:`LandmarkBlock` (component rows: state, covariance, anchor, observation, pixel
variance, updates so far), checks the image's intrinsics and pose once into a
:class:`Camera`, and hands both to :func:`run_kernel` with its method's :class:`Kernel`.
The driver allocates the :class:`ComponentStep` result, cuts the block into chunks of at
most :data:`~ratkf_cli.estimation.scratch.CHUNK` landmarks (the kernels' work arrays stay
bounded) and calls ``kernel.update(block, camera, params, out)`` once per chunk, with the
chunk's views of the block and of the result. A new method is one module with one
:class:`Kernel` (and a bank subclass only when its storage differs).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from ratkf_cli.estimation.observation import check_intrinsics, check_pose
from ratkf_cli.estimation.params import FilterParams
from ratkf_cli.estimation.scratch import chunks
from ratkf_cli.geometry.pose import CameraPose

__all__ = [
    "FULL",
    "UPPER",
    "Camera",
    "ComponentStep",
    "Kernel",
    "LandmarkBlock",
    "StepDiagnostics",
    "StepResult",
    "run_kernel",
    "upper_rows",
]

#: Flat indices of the upper triangle of a 3×3 matrix: P00 P01 P02 P11 P12 P22.
UPPER = np.array([0, 1, 2, 4, 5, 8])
#: For each of the 9 flat entries of a symmetric 3×3 matrix, its index in ``UPPER``.
FULL = np.array([0, 1, 2, 1, 3, 4, 2, 4, 5])

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True, eq=False)
class LandmarkBlock:
    """The gathered columns of ``M`` landmarks, one ``(M,)`` row per component.

    Attributes:
        state: ``(3, M)`` prior state (world ``x, y, z`` in metres, or ``α, β, ρ`` for
            inverse depth).
        cov: ``(6, M)`` prior covariance, upper triangle ``P00 P01 P02 P11 P12 P22``.
        z: ``(2, M)`` undistorted observed pixels ``u``, ``v``.
        n_updates: ``(M,)`` updates applied so far (the NIS gate); ``None`` = all zero.
        pixel_var: ``(M,)`` white pixel-noise variance, px²
            (:func:`~ratkf_cli.estimation.noise.pixel_variance`); ``None`` =
            ``params.pixel_sigma_px²`` for every landmark.
        anchor_axis: ``(3, M)`` optical axis ``a`` of the camera that first saw each
            landmark (with ``anchor_offset`` or ``anchor_center``: the "behind the anchor
            camera" test of the Cartesian methods).
        anchor_offset: ``(M,)`` ``a·c`` of each anchor, metres (anchor depth
            ``a·X − a·c``); preferred to ``anchor_center`` when both are given.
        anchor_center: ``(3, M)`` anchor camera centres ``c``, metres.
        anchor_rotation: ``(9, M)`` anchor rotations (camera → world), row ``3 k + j`` =
            ``R0[k, j]`` (inverse depth).
        obs_cov: ``(3, M)`` rows ``Rz00 Rz01 Rz11``, px²: replaces the pixel and pose
            noise entirely, as filterpy's ``R`` does (honoured by ``ukf``).
    """

    state: F64
    cov: F64
    z: F64
    n_updates: NDArray[np.integer] | None = None
    pixel_var: F64 | None = None
    anchor_axis: F64 | None = None
    anchor_offset: F64 | None = None
    anchor_center: F64 | None = None
    anchor_rotation: F64 | None = None
    obs_cov: F64 | None = None

    @classmethod
    def of_stacks(
        cls,
        state: NDArray[np.floating],
        cov: NDArray[np.floating],
        z_px: NDArray[np.floating],
        *,
        n_updates: NDArray[np.integer] | None = None,
        pixel_var_px2: NDArray[np.floating] | None = None,
        anchor_axis_w: NDArray[np.floating] | None = None,
        anchor_center_w: NDArray[np.floating] | None = None,
        anchor_rotation_w: NDArray[np.floating] | None = None,
        obs_cov: NDArray[np.floating] | None = None,
    ) -> LandmarkBlock:
        """The block of per-landmark stacks (copied into contiguous component rows).

        Args:
            state: ``(M, 3)`` prior states; ``cov``: ``(M, 3, 3)`` their covariances
                (symmetric: the upper triangle is used); ``z_px``: ``(M, 2)`` pixels.
            n_updates, pixel_var_px2: ``(M,)`` (see the attributes).
            anchor_axis_w, anchor_center_w: ``(M, 3)``; ``anchor_rotation_w``:
                ``(M, 3, 3)``; ``obs_cov``: ``(M, 2, 2)`` px² (upper triangle used).

        Raises:
            ValueError: when ``state``, ``cov`` and ``z_px`` are not ``(M, 3)``,
                ``(M, 3, 3)`` and ``(M, 2)``.
        """
        x = np.asarray(state, dtype=np.float64)
        P = np.asarray(cov, dtype=np.float64)
        z = np.asarray(z_px, dtype=np.float64)
        M = x.shape[0]
        if x.shape != (M, 3) or P.shape != (M, 3, 3) or z.shape != (M, 2):
            raise ValueError(
                f"expected (M, 3), (M, 3, 3), (M, 2) arrays, got {x.shape!r}, {P.shape!r}, "
                f"{z.shape!r}"
            )
        rot = None if anchor_rotation_w is None else np.reshape(anchor_rotation_w, (M, 9))
        obs = None if obs_cov is None else np.reshape(obs_cov, (M, 4))[:, [0, 1, 3]]
        return cls(
            state=np.ascontiguousarray(x.T),
            cov=upper_rows(P),
            z=np.ascontiguousarray(z.T),
            n_updates=None if n_updates is None else np.asarray(n_updates),
            pixel_var=None if pixel_var_px2 is None else np.asarray(pixel_var_px2, np.float64),
            anchor_axis=component_rows(anchor_axis_w),
            anchor_center=component_rows(anchor_center_w),
            anchor_rotation=component_rows(rot),
            obs_cov=component_rows(obs),
        )

    @property
    def m(self) -> int:
        """Number of landmarks ``M``."""
        return int(self.state.shape[1])

    def chunk(self, s: slice) -> LandmarkBlock:
        """The block of landmarks ``s`` (views)."""

        def rows(a: F64 | None) -> F64 | None:
            return None if a is None else a[..., s]

        return LandmarkBlock(
            state=self.state[:, s],
            cov=self.cov[:, s],
            z=self.z[:, s],
            n_updates=None if self.n_updates is None else self.n_updates[s],
            pixel_var=rows(self.pixel_var),
            anchor_axis=rows(self.anchor_axis),
            anchor_offset=rows(self.anchor_offset),
            anchor_center=rows(self.anchor_center),
            anchor_rotation=rows(self.anchor_rotation),
            obs_cov=rows(self.obs_cov),
        )


@dataclass(frozen=True, slots=True, eq=False)
class Camera:
    """The image's intrinsics and pose, checked once (:func:`check_pose`).

    Attributes:
        K: ``(3, 3)`` intrinsics, pixels.
        R: ``(3, 3)`` rotation camera → world.
        t: ``(3,)`` camera centre, world frame, metres.
        cov: ``(6, 6)`` pose covariance (translation, rotation) or ``None``.
        pivot: ``(3,)`` the point the rotation covariance turns about, metres.
    """

    K: F64
    R: F64
    t: F64
    cov: F64 | None
    pivot: F64

    @classmethod
    def of(cls, K: F64, pose: CameraPose) -> Camera:
        """Check ``K`` and ``pose``; ValueError when mis-shaped or not finite."""
        Kc = check_intrinsics(K)
        R, t, cov, pivot = check_pose(pose)
        return cls(K=Kc, R=R, t=t, cov=cov, pivot=pivot)


@dataclass(frozen=True, slots=True, eq=False)
class StepDiagnostics:
    """What one update of ``M`` landmarks says besides the state to store.

    Attributes:
        applied: ``(M,)`` bool, the update was applied (not gated, well-posed). An applied
            update can still diverge (then ``diverged`` is set too).
        diverged: ``(M,)`` bool, the landmark must become ``STATUS_DIVERGED``: non-finite
            result, behind the current or the anchor camera after the update, or (not
            applied) too close to / behind the current camera or singular ``S`` before it.
        innovation: ``(M, 2)`` ``z − h`` before the update, pixels (0 when not defined).
        nis: ``(M,)`` ``Δᵀ S⁻¹ Δ`` (0 when not defined).
        r_dims: ``(M, 2)`` per-coordinate ``min(1, τ_i)`` (ones for the EKF).
        r: ``(M,)`` applied coefficient after the guard (0 when not applied).
        depth_before: ``(M,)`` optical ``z`` in the current camera before the update, m.
        depth_after: ``(M,)`` optical ``z`` of the stored state in the current camera, m.
        sigma_depth: ``(M,)`` ``sqrt(aᵀ P a)`` of the stored covariance, ``a`` the optical
            axis, metres.
        flags: ``(M,)`` uint8 ``FLAG_*`` bits.
    """

    applied: NDArray[np.bool_]
    diverged: NDArray[np.bool_]
    innovation: F64
    nis: F64
    r_dims: F64
    r: F64
    depth_before: F64
    depth_after: F64
    sigma_depth: F64
    flags: NDArray[np.uint8]


@dataclass(frozen=True, slots=True, eq=False)
class StepResult(StepDiagnostics):
    """Result of one update of ``M`` landmarks, the state as stacks.

    Attributes:
        positions_xyz: ``(M, 3)`` state to store (world frame, metres, or ``y`` for inverse
            depth): the updated state where the update was applied and finite, the prior
            state otherwise.
        covariances: ``(M, 3, 3)`` covariance to store (same rule).
    """

    positions_xyz: F64
    covariances: F64


@dataclass(frozen=True, slots=True, eq=False)
class ComponentStep(StepDiagnostics):
    """Result of :func:`run_kernel` for ``M`` landmarks, the state as component rows.

    Attributes:
        state_xyz: ``(3, M)`` state to store (same rule as :class:`StepResult`).
        state_cov: ``(6, M)`` its covariance, upper triangle ``P00 P01 P02 P11 P12 P22``.
    """

    state_xyz: F64
    state_cov: F64

    @classmethod
    def empty(cls, m: int, x_out: F64 | None = None, P_out: F64 | None = None) -> ComponentStep:
        """Uninitialised result arrays for ``m`` landmarks (``x_out`` / ``P_out`` if given)."""
        return cls(
            state_xyz=np.empty((3, m)) if x_out is None else x_out,
            state_cov=np.empty((6, m)) if P_out is None else P_out,
            applied=np.empty(m, dtype=bool),
            diverged=np.empty(m, dtype=bool),
            innovation=np.empty((m, 2)),
            nis=np.empty(m),
            r_dims=np.empty((m, 2)),
            r=np.empty(m),
            depth_before=np.empty(m),
            depth_after=np.empty(m),
            sigma_depth=np.empty(m),
            flags=np.empty(m, dtype=np.uint8),
        )

    def chunk(self, s: slice) -> ComponentStep:
        """The result of landmarks ``s`` (views, written by a kernel)."""
        diagnostics = {name: getattr(self, name)[s] for name in _DIAGNOSTICS}
        return ComponentStep(
            state_xyz=self.state_xyz[:, s], state_cov=self.state_cov[:, s], **diagnostics
        )

    def step_result(self) -> StepResult:
        """The same step with the state as ``(M, 3)`` means and ``(M, 3, 3)`` covariances."""
        m = self.state_xyz.shape[1]
        return StepResult(
            positions_xyz=np.ascontiguousarray(self.state_xyz.T),
            covariances=np.ascontiguousarray(self.state_cov[FULL].T).reshape(m, 3, 3),
            **{name: getattr(self, name) for name in _DIAGNOSTICS},
        )


#: The fields of :class:`StepDiagnostics`.
_DIAGNOSTICS = tuple(f.name for f in fields(StepDiagnostics))


class Kernel(Protocol):
    """One method's update of a chunk of landmarks (element-wise: no landmark sees another)."""

    def update(
        self, block: LandmarkBlock, camera: Camera, params: FilterParams, out: ComponentStep
    ) -> None:
        """Update the ``m ≤ CHUNK`` landmarks of ``block`` with one image into ``out``.

        Writes every field of ``out`` (``m`` columns); the state to store is the prior
        where the update is not applied or not finite, so it never holds NaN or inf.
        """
        ...


def run_kernel(
    kernel: Kernel,
    block: LandmarkBlock,
    camera: Camera,
    params: FilterParams,
    x_out: F64 | None = None,
    P_out: F64 | None = None,
) -> ComponentStep:
    """Update every landmark of ``block`` with ``kernel``, one chunk at a time.

    Args:
        kernel: the method's :class:`Kernel`.
        block: the ``M`` landmarks' columns.
        camera: the image's checked intrinsics and pose.
        params: filter parameters.
        x_out: ``(3, M)`` array receiving the state to store (new when ``None``); may not
            overlap the block.
        P_out: ``(6, M)`` array receiving the covariance to store (same rules).

    Returns:
        A :class:`ComponentStep` (its state rows are ``x_out`` / ``P_out`` when given).

    Raises:
        ValueError: when the block's state, covariance and pixels are not ``(3, M)``,
            ``(6, M)`` and ``(2, M)``.
    """
    M = block.m
    if block.state.shape != (3, M) or block.cov.shape != (6, M) or block.z.shape != (2, M):
        raise ValueError(
            f"expected (3, M), (6, M), (2, M) arrays, got {block.state.shape!r}, "
            f"{block.cov.shape!r}, {block.z.shape!r}"
        )
    out = ComponentStep.empty(M, x_out, P_out)
    # Non-finite intermediate values (landmarks not in front of the camera, overflow for
    # absurd covariances) are detected and masked by the kernels (the prior state is
    # kept): no warnings.
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        parts = chunks(M)
        if len(parts) == 1:  # the usual case: no views to make
            kernel.update(block, camera, params, out)
        else:
            for s in parts:
                kernel.update(block.chunk(s), camera, params, out.chunk(s))
    return out


def upper_rows(P: NDArray[np.floating]) -> F64:
    """``(M, 3, 3)`` symmetric matrices as the ``(6, M)`` rows of their upper triangles."""
    m = P.shape[0]
    return np.ascontiguousarray(np.asarray(P, dtype=np.float64).reshape(m, 9)[:, UPPER].T)


def component_rows(a: NDArray[np.floating] | None) -> F64 | None:
    """``(M, k)`` per-landmark vectors as contiguous ``(k, M)`` float rows (``None`` stays)."""
    if a is None:
        return None
    return np.ascontiguousarray(np.asarray(a, dtype=np.float64).T)
