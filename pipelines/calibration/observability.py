"""Can these poses determine O and t? (method.md §3: at least five distinct poses that tilt the
plane about two axes and move it along its normal.) Each check names what is missing."""

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.calibration.constraint import ConstraintSystem, scaled_spectrum
from pipelines.errors import ObservabilityError

MIN_POSES = 5
"""Distinct poses needed for the five degrees of freedom of (O, t)."""
POSE_TOLERANCE = 1e-9
"""Two samples belong to one pose when normals agree to this [-] and offsets to this [mm]."""
MIN_TILT_RAD = 1e-5
"""RMS spread of the normals about each tilt axis below which the plane counts as not tilted
[rad]; 10 µrad is about three times the repeatability of the paper's hexapod (3 µrad)."""
MIN_READING_SPREAD_MM = 0.01
"""Peak-to-peak reading range below which O and t cannot be told apart [mm] (10 µm)."""
MIN_NORMAL_MOTION_MM = 1e-3
"""RMS distance of the planes from their best common point below which the plane counts as
never moving along its normal [mm] (1 µm)."""
POSE_PREFIX = 4096
"""Samples the pose count looks at first (all of them only when these show too few poses)."""
MAX_CONDITION = 1e6
"""Largest acceptable condition number of the column-scaled Jacobian [-]. Its Gram matrix
resolves singular-value ratios to about 1e-7, so the limit stays well inside that."""

_PROBES = np.array(
    [
        [0.5773502691896258, 0.7071067811865476, 0.4082482904638631, 1.0],
        [-0.3826834323650898, 0.9238795325112867, 0.2588190451025208, -1.0],
    ]
)


def check_observability(
    normals: ArrayLike,
    delta_mm: ArrayLike,
    offsets_mm: ArrayLike | None = None,
) -> None:
    """Raise ObservabilityError unless the samples can determine the five DOF of (O, t).

    Checks, in order: enough distinct poses; tilts about two axes; readings that change; motion
    along the normal (only when offsets are given: planes through one common point make the
    linear system homogeneous); and the rank and condition number of the column-scaled Jacobian
    A = [n_i, δ_i n_i] of Eq. 15. A well-conditioned A implies a well-conditioned 5-DOF Jacobian
    A·blockdiag(I, B) for every direction t, because B has orthonormal columns.

    Parameters
    ----------
    normals : array, shape (n, 3)
        Unit plane normals per sample [-].
    delta_mm : array, shape (n,)
        Readings [mm].
    offsets_mm : array, shape (n,), optional
        Plane offsets d_i [mm]; used to tell poses apart and to detect a plane that never moves
        along its normal. Without them, poses are told apart by (normal, reading).

    Raises
    ------
    ObservabilityError
        With a message saying what the poses lack.
    """
    normal_array = np.asarray(normals, dtype=np.float64)
    delta = np.asarray(delta_mm, dtype=np.float64)
    if normal_array.ndim != 2 or normal_array.shape[1] != 3:
        raise ValueError(f"normals must have shape (n, 3), got {normal_array.shape}")
    if delta.shape != (normal_array.shape[0],):
        raise ValueError(f"delta_mm must have shape ({normal_array.shape[0]},), got {delta.shape}")
    offsets = None if offsets_mm is None else np.asarray(offsets_mm, dtype=np.float64)
    if offsets is not None and offsets.shape != delta.shape:
        raise ValueError(f"offsets_mm must have shape {delta.shape}, got {offsets.shape}")
    system = ConstraintSystem.build(
        normal_array, np.zeros_like(delta) if offsets is None else offsets, delta
    )
    check_system(system, offsets_known=offsets is not None)


def check_system(system: ConstraintSystem, *, offsets_known: bool = True) -> None:
    """check_observability on an assembled system (calibrate's path: no second copy).

    The tilt, normal-motion and rank checks read the system's moment matrix (computed once per
    system, and used by the fit itself), so only the pose count and the reading spread pass
    over the samples again.
    """
    normal_array, delta, offsets = system.normals, system.delta_mm, system.offsets_mm
    _check_pose_count(normal_array, offsets if offsets_known else delta, not offsets_known)
    moments = system.moment_matrix()
    _check_tilts(system.normal_rows.sum(axis=1), moments[:3, :3], system.n_samples)
    _check_readings(delta)
    if offsets_known:
        _check_normal_motion(system, moments[:3, :3])
    rank, condition = scaled_spectrum(moments)
    if rank < 6 or condition > MAX_CONDITION:
        raise ObservabilityError(
            f"the poses do not separate the unknowns of Eq. 15: Jacobian rank {rank} of 6, "
            f"condition number {condition:.3g} (columns scaled to unit norm; limit "
            f"{MAX_CONDITION:.0e})"
        )


def count_distinct_poses(
    normals: NDArray[np.float64], second: NDArray[np.float64], limit: int
) -> int:
    """Distinct rows of (normal, second) up to POSE_TOLERANCE, counted up to `limit`.

    Rows are compared through two fixed projections (vectorised, at most `limit` passes).
    """
    keys = _PROBES[:, :3] @ normals.T  # (2, n), rows contiguous
    keys += _PROBES[:, 3:] * second
    remaining = np.ones(keys.shape[1], dtype=bool)
    differs = np.empty_like(remaining)
    other = np.empty_like(remaining)
    gap = np.empty(keys.shape[1])
    found = 0
    while found < limit and remaining.any():
        first = int(np.argmax(remaining))
        for row, flags in ((0, differs), (1, other)):
            np.subtract(keys[row], keys[row, first], out=gap)
            np.abs(gap, out=gap)
            np.greater(gap, POSE_TOLERANCE, out=flags)
        np.logical_or(differs, other, out=differs)
        np.logical_and(remaining, differs, out=remaining)
        found += 1
    return found


def _check_pose_count(
    normals: NDArray[np.float64], second: NDArray[np.float64], by_reading: bool
) -> None:
    # Poses distinct among the first samples are distinct among all: try a prefix first.
    prefix = min(normals.shape[0], POSE_PREFIX)
    found = count_distinct_poses(normals[:prefix], second[:prefix], MIN_POSES)
    if found < MIN_POSES and prefix < normals.shape[0]:
        found = count_distinct_poses(normals, second, MIN_POSES)
    if found < MIN_POSES:
        told = "(normal, reading)" if by_reading else "(normal, offset)"
        raise ObservabilityError(
            f"only {found} distinct poses among {normals.shape[0]} samples (told apart by "
            f"{told}): at least {MIN_POSES} are needed for the 5 degrees of freedom of O and t"
        )


def _check_tilts(
    normal_sum: NDArray[np.float64], normal_moments: NDArray[np.float64], n_samples: int
) -> None:
    """From Σ n_i (3,) and Σ n_i n_iᵀ (3, 3) of n samples."""
    mean_normal = normal_sum / n_samples
    mean = mean_normal / np.linalg.norm(mean_normal)
    # Change of the normals within the tangent plane of their mean: a tilt about one axis moves
    # them along a great circle, whose second-order bend lies along the mean and is projected out.
    # Scatter of P (n_i − n̄) with P = I − m mᵀ, from 3 × 3 moments (no per-sample temporaries).
    projector = np.eye(3) - np.outer(mean, mean)
    scatter = normal_moments / n_samples - np.outer(mean_normal, mean_normal)
    eigenvalues, vectors = np.linalg.eigh(projector @ scatter @ projector)
    spread_rad = np.sqrt(np.clip(eigenvalues[::-1], 0.0, None))  # RMS tilt, largest first
    if spread_rad[0] < MIN_TILT_RAD:
        raise ObservabilityError(
            "poses never tilt the plane: t is unobservable "
            f"(normals spread {spread_rad[0] * 1e6:.3g} µrad RMS; tilt the plane about two axes)"
        )
    if spread_rad[1] < MIN_TILT_RAD:
        changing = vectors[:, -1]
        axis = _display(np.cross(mean, changing))
        missing = _display(changing)
        raise ObservabilityError(
            f"poses tilt the plane about one axis only, {_format(axis)}: O along that axis is "
            f"unobservable; add tilts about {_format(missing)} (second tilt spread "
            f"{spread_rad[1] * 1e6:.3g} µrad RMS)"
        )


def _check_readings(delta: NDArray[np.float64]) -> None:
    spread_mm = float(np.ptp(delta))
    if spread_mm < MIN_READING_SPREAD_MM:
        raise ObservabilityError(
            f"readings never change (spread {spread_mm * 1e3:.3g} µm over {delta.size} samples): "
            "O and t cannot be separated; move the plane along its normal"
        )


def _check_normal_motion(system: ConstraintSystem, normal_moments: NDArray[np.float64]) -> None:
    # Best common point q of all planes: least squares of n_i · q + d_i = 0, from the moments
    # Σ n nᵀ and Σ d n; its mean square (qᵀ Σ n nᵀ q + 2 q · Σ d n + Σ d²) / n is checked first
    # and the residuals themselves evaluated only when that is near the limit.
    offsets = system.offsets_mm
    offset_normal = system.offset_moments()[:3]
    point_mm = np.linalg.lstsq(normal_moments, -offset_normal, rcond=None)[0]
    mean_square = float(
        point_mm @ normal_moments @ point_mm + 2.0 * point_mm @ offset_normal + offsets @ offsets
    ) / max(system.n_samples, 1)
    if mean_square > (4.0 * MIN_NORMAL_MOTION_MM) ** 2:
        return
    rms_mm = float(np.sqrt(np.mean((system.normals @ point_mm + offsets) ** 2)))
    if rms_mm < MIN_NORMAL_MOTION_MM:
        raise ObservabilityError(
            "the plane never moves along its normal: every pose passes through the point "
            f"{_format(point_mm)} mm (RMS {rms_mm * 1e3:.3g} µm), so O and t cannot be "
            "separated; add translations along the normal"
        )


def _display(vector: NDArray[np.float64]) -> NDArray[np.float64]:
    unit = vector / np.linalg.norm(vector)
    return unit if unit[int(np.argmax(np.abs(unit)))] > 0 else -unit


def _format(vector: NDArray[np.float64], decimals: int = 3) -> str:
    """(x, y, z) with `decimals` places and no negative zero."""
    return "(" + ", ".join(f"{round(float(v), decimals) + 0.0:.{decimals}f}" for v in vector) + ")"
