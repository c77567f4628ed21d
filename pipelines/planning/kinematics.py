"""Poses that put a chosen reading under the beam, and what the readings become if the nominal
sensor is off (method.md §2, Eq. 4, Eq. 6, Eq. 13 with a pivot).

A pose is (α, β, γ, l, m, n) in the dataset's convention: points move as
p_i = R (p_0 − c) + c + T with R = Rx(α) Ry(β) Rz(γ) and c the pivot of dataset.toml.

Rotation about another point q (for example the nominal beam spot), followed by a translation
T_q, is the same motion written about c with

    T = T_q + (I − R)(q − c)                                              (from Eq. 13)

because R (p_0 − q) + q + T_q = R (p_0 − c) + c + (I − R)(q − c) + T_q.

The planner's preferred pose keeps the body point under the beam fixed: the spot
s_0 = O + δ_0 t (where the nominal beam meets the plane at pose 0) is rotated about itself and
carried along the beam to O + δ t, so the reading is δ and a form error of the plane reads the
same at every pose (it cannot tilt the fit). In the dataset's convention that is

    T = O + δ t − c − R (s_0 − c).

Where the hexapod's travel does not allow it, the fallback rotates about the pivot and moves the
plane along its new normal by τ: T = τ n_i.
"""

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.calibration.poses import pose_planes
from pipelines.geometry.planes import Plane
from pipelines.geometry.rotation import rotation_matrices


def readings_mm(
    origin_mm: ArrayLike,
    direction: ArrayLike,
    normals: NDArray[np.float64],
    offsets_mm: NDArray[np.float64],
) -> NDArray[np.float64]:
    """δ_i = −(n_i · O + d_i) / (n_i · t): where the beam meets each plane (Eq. 4, Eq. 15)."""
    origin = np.asarray(origin_mm, dtype=np.float64).reshape(3)
    t = np.asarray(direction, dtype=np.float64).reshape(3)
    result: NDArray[np.float64] = -(normals @ origin + offsets_mm) / (normals @ t)
    return result


def expected_readings_mm(
    plane0: Plane,
    poses: NDArray[np.float64],
    origin_mm: ArrayLike,
    direction: ArrayLike,
    pivot_mm: ArrayLike,
) -> NDArray[np.float64]:
    """Nominal readings of poses (n, 6) = (α, β, γ [°], l, m, n [mm]), through Eq. 13 [mm]."""
    normals, offsets = pose_planes(plane0, poses[:, :3], poses[:, 3:], pivot_mm)
    return readings_mm(origin_mm, direction, normals, offsets)


def spot_reading_mm(plane0: Plane, origin_mm: ArrayLike, direction: ArrayLike) -> float:
    """δ_0: the nominal reading at pose 0 [mm]."""
    origin = np.asarray(origin_mm, dtype=np.float64).reshape(3)
    t = np.asarray(direction, dtype=np.float64).reshape(3)
    return float(-(plane0.normal @ origin + plane0.offset_mm) / (plane0.normal @ t))


def translation_about_point_mm(
    rotations: NDArray[np.float64],
    point_mm: ArrayLike,
    pivot_mm: ArrayLike,
    translations_about_point_mm: ArrayLike,
) -> NDArray[np.float64]:
    """T = T_q + (I − R)(q − c): a rotation about q written about the pivot c, shape (n, 3)."""
    q = np.asarray(point_mm, dtype=np.float64).reshape(3)
    c = np.asarray(pivot_mm, dtype=np.float64).reshape(3)
    t_q = np.asarray(translations_about_point_mm, dtype=np.float64).reshape(-1, 3)
    lever = q - c
    result: NDArray[np.float64] = t_q + lever - rotations @ lever
    return result


def spot_poses(
    angles_deg: NDArray[np.float64],
    targets_mm: NDArray[np.float64],
    plane0: Plane,
    origin_mm: ArrayLike,
    direction: ArrayLike,
    pivot_mm: ArrayLike,
) -> NDArray[np.float64]:
    """Poses (n, 6) that rotate the plane about the nominal spot and read δ = targets.

    T = O + δ t − c − R (s_0 − c) (module docstring): the rotation about s_0 written about c
    (translation_about_point_mm with T_q = (δ − δ_0) R t … here simply the spot carried along
    the beam).
    """
    origin = np.asarray(origin_mm, dtype=np.float64).reshape(3)
    t = np.asarray(direction, dtype=np.float64).reshape(3)
    pivot = np.asarray(pivot_mm, dtype=np.float64).reshape(3)
    spot = origin + spot_reading_mm(plane0, origin, t) * t
    rotations = rotation_matrices(np.radians(angles_deg))  # Eq. 6
    # Rotating about the spot: T_q = O + δ t − s_0 carries the spot along the beam.
    carried = origin + targets_mm[:, np.newaxis] * t - spot
    translations = translation_about_point_mm(rotations, spot, pivot, carried)
    return np.column_stack([angles_deg, translations])


def normal_poses(
    angles_deg: NDArray[np.float64],
    targets_mm: NDArray[np.float64],
    plane0: Plane,
    origin_mm: ArrayLike,
    direction: ArrayLike,
    pivot_mm: ArrayLike,
) -> NDArray[np.float64]:
    """Poses (n, 6) that rotate about the pivot and move the plane along its normal, T = τ n_i.

    d_i = d_0 + n_0·c − n_i·c − τ (Eq. 13, n_i · n_i = 1), and δ = −(n_i·O + d_i)/(n_i·t) gives
    τ = n_i·O + d_i(τ = 0) + δ n_i·t.
    """
    origin = np.asarray(origin_mm, dtype=np.float64).reshape(3)
    t = np.asarray(direction, dtype=np.float64).reshape(3)
    pivot = np.asarray(pivot_mm, dtype=np.float64).reshape(3)
    normals, offsets = pose_planes(plane0, angles_deg, np.zeros_like(angles_deg), pivot)
    tau = normals @ origin + offsets + targets_mm * (normals @ t)
    return np.column_stack([angles_deg, tau[:, np.newaxis] * normals])


def reading_bounds_mm(
    normals: NDArray[np.float64],
    offsets_mm: NDArray[np.float64],
    origin_mm: ArrayLike,
    direction: ArrayLike,
    origin_error_mm: float,
    direction_error_deg: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The smallest and largest reading of each pose over every sensor within the error ball.

    For a true O' with ‖O' − O‖ ≤ r and a true t' within θ of t, δ' = N'/D' with
    N' = −(n·O' + d) ∈ N ± r and D' = n·t', whose angle to n lies within θ of the nominal
    angle φ: |D'| ∈ [cos(min(φ + θ, 90°)), cos(max(φ − θ, 0))]. N' and D' vary independently,
    so the extremes are at the corners. Exact for the ball, not a linearisation.

    Returns
    -------
    low_mm, high_mm : arrays, shape (n,)
        −inf / +inf where the beam could graze the plane (|D'| reaches 0).
    """
    origin = np.asarray(origin_mm, dtype=np.float64).reshape(3)
    t = np.asarray(direction, dtype=np.float64).reshape(3)
    along = normals @ t
    sign = np.where(along < 0.0, -1.0, 1.0)
    numerator = sign * -(normals @ origin + offsets_mm)  # sN, so δ = sN / |D|
    angle = np.arccos(np.clip(np.abs(along), 0.0, 1.0))
    theta = np.radians(direction_error_deg)
    d_small = np.cos(np.minimum(angle + theta, np.pi / 2))
    d_large = np.cos(np.maximum(angle - theta, 0.0))
    corners = []
    for n_corner in (numerator - origin_error_mm, numerator + origin_error_mm):
        for d_corner in (d_small, d_large):
            with np.errstate(divide="ignore"):
                corners.append(
                    np.where(
                        d_corner > 0.0,
                        n_corner / np.maximum(d_corner, 1e-300),
                        np.sign(n_corner) * np.inf,
                    )
                )
    stacked = np.stack(corners)
    return stacked.min(axis=0), stacked.max(axis=0)
