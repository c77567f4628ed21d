"""The hexapod's coupled workspace: strut lengths by inverse kinematics (a 6-6 Stewart platform).

A hexapod reaches a pose when each of its six struts, from base joint b_k to platform joint a_k,
can take the length the pose asks for. With the dataset's motion (method.md §2, Eq. 13) the
platform joint a_k (CPCS, at pose 0) goes to R (a_k − c) + c + T, so strut k's length is

    L_k = ‖R (a_k − c) + c + T − b_k‖,     R = Rx(α) Ry(β) Rz(γ) (Eq. 6)

and the pose is reachable when L_min ≤ L_k ≤ L_max for every k. The *margin* of a pose is
min_k min(L_k − L_min, L_max − L_k) [mm]: negative = unreachable. The ±box of travel_mm and
tilt_deg is the datasheet's single-axis range; the struts couple the axes (a pose at +17 mm
along X and 10° about Y is outside though each alone is inside).

H-811-class default (:func:`h811_geometry`), **an approximation, not PI's design data**: base
joints on a circle of radius 62 mm, platform joints on 42 mm (PI H-811: base Ø ≈ 136 mm, the
platform smaller), paired ±10° about 120° spacings, the platform 80 mm above the base with its
joints at z = 0 of CPCS about the origin (so the default pivot, 0, is the platform centre); the
strut stroke is then set so that each datasheet single-axis limit (±17, ±17, ±6.5 mm; ±10, ±10,
±21°) is just reachable alone. Declare the real joints and stroke in ``[hexapod]``
(docs/dataset.md) for a real hexapod.
"""

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.geometry.rotation import rotation_matrices

H811_BASE_RADIUS_MM = 62.0
H811_PLATFORM_RADIUS_MM = 42.0
H811_HEIGHT_MM = 80.0
H811_PAIR_HALF_ANGLE_DEG = 10.0
H811_TRAVEL_MM = (17.0, 17.0, 6.5)
H811_TILT_DEG = (10.0, 10.0, 21.0)


@dataclass(frozen=True)
class HexapodGeometry:
    """A 6-6 hexapod: joints at pose 0 in CPCS and the strut length range.

    Attributes
    ----------
    base_joints_mm : array, shape (6, 3)
        b_k, fixed [mm].
    platform_joints_mm : array, shape (6, 3)
        a_k at pose 0 [mm]; strut k joins b_k and a_k.
    strut_mm : tuple of float
        (L_min, L_max) [mm].
    source : str
        Where the numbers come from ("H-811-class default" or "dataset.toml").
    """

    base_joints_mm: NDArray[np.float64]
    platform_joints_mm: NDArray[np.float64]
    strut_mm: tuple[float, float]
    source: str = "dataset.toml"


def check_geometry(geometry: HexapodGeometry) -> HexapodGeometry:
    """Refuse a geometry no hexapod has, quoting what was given."""
    for name in ("base_joints_mm", "platform_joints_mm"):
        value = np.asarray(getattr(geometry, name))
        if value.shape != (6, 3) or not np.all(np.isfinite(value)):
            raise ValueError(f"{name} must be 6 finite (x, y, z) joints, got shape {value.shape}")
    low, high = geometry.strut_mm
    if not (np.isfinite(low) and np.isfinite(high) and 0.0 < low < high):
        raise ValueError(f"strut_mm must be 0 < min < max, got {list(geometry.strut_mm)}")
    home = strut_lengths_mm(geometry, np.zeros((1, 6)), np.zeros(3))[0]
    if np.any(home < low) or np.any(home > high):
        raise ValueError(
            f"pose 0 is outside strut_mm {list(geometry.strut_mm)}: strut lengths "
            f"{np.round(home, 3).tolist()} mm"
        )
    return geometry


def strut_lengths_mm(
    geometry: HexapodGeometry, poses: NDArray[np.float64], pivot_mm: ArrayLike
) -> NDArray[np.float64]:
    """L_k of every pose (module docstring), shape (n, 6) [mm]; poses (n, 6) = (α β γ l m n)."""
    c = np.asarray(pivot_mm, dtype=np.float64).reshape(3)
    rotations = rotation_matrices(np.radians(poses[:, :3]))  # Eq. 6, (n, 3, 3)
    lever = np.asarray(geometry.platform_joints_mm) - c  # (6, 3)
    moved = np.einsum("nij,kj->nki", rotations, lever) + c + poses[:, np.newaxis, 3:]
    lengths: NDArray[np.float64] = np.linalg.norm(
        moved - np.asarray(geometry.base_joints_mm), axis=2
    )
    return lengths


def strut_margin_mm(
    geometry: HexapodGeometry, poses: NDArray[np.float64], pivot_mm: ArrayLike
) -> NDArray[np.float64]:
    """min_k min(L_k − L_min, L_max − L_k) per pose, shape (n,) [mm]; < 0 = unreachable."""
    lengths = strut_lengths_mm(geometry, poses, pivot_mm)
    low, high = geometry.strut_mm
    margin: NDArray[np.float64] = np.minimum(lengths - low, high - lengths).min(axis=1)
    return margin


def _joints(radius_mm: float, centres_deg: NDArray[np.float64], z_mm: float) -> NDArray[np.float64]:
    half = H811_PAIR_HALF_ANGLE_DEG
    angles = np.radians(np.ravel(np.column_stack([centres_deg - half, centres_deg + half])))
    return np.column_stack(
        [radius_mm * np.cos(angles), radius_mm * np.sin(angles), np.full(6, z_mm)]
    )


def h811_geometry() -> HexapodGeometry:
    """The H-811-class default (module docstring): stroke from the single-axis limits."""
    base = _joints(H811_BASE_RADIUS_MM, np.array([0.0, 120.0, 240.0]), -H811_HEIGHT_MM)
    platform = _joints(H811_PLATFORM_RADIUS_MM, np.array([60.0, 180.0, 300.0]), 0.0)
    # Strut k joins base joint k to the nearest platform joint of the neighbouring pair.
    platform = platform[[5, 0, 1, 2, 3, 4]]
    unit = HexapodGeometry(base, platform, (1e-9, 1e9), "H-811-class default")
    home = strut_lengths_mm(unit, np.zeros((1, 6)), np.zeros(3))[0]
    extremes = []
    for axis, limit in enumerate((*H811_TILT_DEG, *H811_TRAVEL_MM)):
        for sign in (-1.0, 1.0):
            pose = np.zeros((1, 6))
            pose[0, axis] = sign * limit
            extremes.append(strut_lengths_mm(unit, pose, np.zeros(3))[0])
    stroke = float(np.max(np.abs(np.array(extremes) - home)))
    return HexapodGeometry(
        base,
        platform,
        (float(home.min()) - stroke, float(home.max()) + stroke),
        "H-811-class default",
    )
