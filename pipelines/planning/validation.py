"""Validation poses that see lateral errors, and the smallest errors a validation set detects.

The CMM-plane accuracy test (method.md §7) computes e_i = n_i · (O + δ_i t) + d_i on planes
measured independently. An error (ΔO, Δt) of the calibration shows as

    e_i = n_i · ΔO + δ_i n_i · Δt = j_i · Δθ        (the 5-DOF rows of information.py)

so an error across the beam shows only through the tilt of n_i: at 0.6° a 20 µm error of O_x
moves e by 0.2 µm, far below the reading noise. For one component k of the error (O_x, O_y, O_z,
or t tilted in its weakest direction), the least-squares test of the errors on that pattern
detects, at a two-sided 5 % level with 80 % power, errors larger than

    MDE_k = (z_0.975 + z_0.80) / √(Σ_i j_ik² / σ_i²)   (for t: 1 / √λ_min of its 2 × 2 block)

with σ_i the noise of e_i (information.sample_variances_mm2) over every reading. The validation
design puts its tilts on the edge of the tilt cap in evenly spread directions, with readings
alternating between the ends of the robust reading interval. Pure numpy.
"""

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.calibration.poses import pose_planes
from pipelines.planning.design import (
    SensorNominal,
    build_poses,
    robust_reading_interval,
    tilt_cap_deg,
)
from pipelines.planning.information import (
    UM_PER_MM,
    NoiseModel,
    information_rows,
    sample_variances_mm2,
)
from pipelines.planning.kinematics import reading_bounds_mm, readings_mm
from pipelines.planning.limits import PlanError, PlanLimits, check_pose_limits, check_readings

#: z_{0.975} + z_{0.80}: two-sided 5 % test, 80 % power.
DETECTION_FACTOR = 1.959964 + 0.841621


@dataclass(frozen=True)
class DetectableErrors:
    """The smallest calibration errors a validation set detects (module docstring).

    Attributes
    ----------
    o_x_um, o_y_um, o_z_um : float
        Smallest detectable error of O along each CPCS axis [µm].
    t_deg : float
        Smallest detectable tilt of t, in its least visible direction [°].
    n_readings : int
    """

    o_x_um: float
    o_y_um: float
    o_z_um: float
    t_deg: float
    n_readings: int

    def as_dict(self) -> dict[str, float | int]:
        """JSON-ready figures."""
        return {
            "n_readings": self.n_readings,
            "mde_o_x_um": self.o_x_um,
            "mde_o_y_um": self.o_y_um,
            "mde_o_z_um": self.o_z_um,
            "mde_t_deg": self.t_deg,
        }


def detectable_errors(
    normals: NDArray[np.float64],
    delta_mm: NDArray[np.float64],
    origin_mm: ArrayLike,
    direction: ArrayLike,
    *,
    pivot_mm: ArrayLike = (0.0, 0.0, 0.0),
    noise: NoiseModel | None = None,
) -> DetectableErrors:
    """MDE of O per axis and of t for validation readings on planes (n_i, δ_i), one row each."""
    origin = np.asarray(origin_mm, dtype=np.float64).reshape(3)
    t = np.asarray(direction, dtype=np.float64).reshape(3)
    if normals.shape[0] == 0:
        inf = float("inf")
        return DetectableErrors(inf, inf, inf, inf, 0)
    variances = sample_variances_mm2(normals, delta_mm, origin, t, pivot_mm, noise or NoiseModel())
    rows = information_rows(normals, delta_mm, t) / np.sqrt(variances)[:, np.newaxis]
    strength = np.einsum("ij,ij->j", rows, rows)
    with np.errstate(divide="ignore"):
        origin_mde = DETECTION_FACTOR / np.sqrt(strength[:3]) * UM_PER_MM
    block = rows[:, 3:].T @ rows[:, 3:]
    weakest = float(np.linalg.eigvalsh(block)[0])
    t_mde = float(np.degrees(DETECTION_FACTOR / np.sqrt(weakest))) if weakest > 0 else float("inf")
    return DetectableErrors(
        float(origin_mde[0]), float(origin_mde[1]), float(origin_mde[2]), t_mde, normals.shape[0]
    )


@dataclass(frozen=True)
class ValidationPlan:
    """Validation poses of one sensor.

    Attributes
    ----------
    poses : array, shape (v, 6)
    expected_delta_mm : array, shape (v,)
    readings_per_pose : int
    detectable : DetectableErrors
        For this set (every reading counted).
    """

    poses: NDArray[np.float64]
    expected_delta_mm: NDArray[np.float64]
    readings_per_pose: int
    detectable: DetectableErrors


def edge_tilts(max_tilt_deg: float, n: int) -> NDArray[np.float64]:
    """n tilts (α, β, 0) on the edge of the square |α|, |β| ≤ A, directions evenly spread."""
    angle = 2.0 * np.pi * (np.arange(n) + 0.5) / n
    cos, sin = np.cos(angle), np.sin(angle)
    scale = max_tilt_deg / np.maximum(np.abs(cos), np.abs(sin))
    return np.column_stack([scale * cos, scale * sin, np.zeros(n)])


def plan_validation(
    nominal: SensorNominal,
    limits: PlanLimits,
    pivot_mm: ArrayLike,
    *,
    n_poses: int = 8,
    readings_per_pose: int = 5,
    noise: NoiseModel | None = None,
) -> ValidationPlan:
    """Validation poses on the edge of the tilt cap (module docstring), every limit checked."""
    if n_poses < 3 or readings_per_pose < 1:
        raise PlanError(
            f"validation needs ≥ 3 poses and ≥ 1 reading each, got {n_poses} and "
            f"{readings_per_pose}"
        )
    edge = edge_tilts(tilt_cap_deg(limits), n_poses)
    fractions = np.resize(np.array([0.0, 1.0, 0.5]), n_poses)
    poses = np.full((n_poses, 6), np.nan)
    for scale in np.linspace(1.0, 0.3, 15):  # pull a tilt inwards until it fits the travel
        missing = np.flatnonzero(np.isnan(poses[:, 0]))
        if missing.size == 0:
            break
        tilts = edge[missing] * scale
        low, high = robust_reading_interval(tilts, nominal, limits, pivot_mm)
        fits = np.isfinite(low)
        if not np.any(fits):
            continue
        targets = low[fits] + fractions[missing][fits] * (high[fits] - low[fits])
        angles = tilts[fits]
        for k, pose in zip(
            missing[fits], _fitting(angles, targets, nominal, limits, pivot_mm), strict=True
        ):
            poses[k] = pose
    if np.any(np.isnan(poses)):
        raise PlanError(
            f"sensor {nominal.sensor_id}: validation poses break the hexapod travel or the "
            "reading window at every tilt"
        )
    normals, offsets = pose_planes(nominal.plane0, poses[:, :3], poses[:, 3:], pivot_mm)
    expected = readings_mm(nominal.origin_mm, nominal.direction, normals, offsets)
    check_pose_limits(poses, limits, pivot_mm)
    check_readings(
        *reading_bounds_mm(
            normals,
            offsets,
            nominal.origin_mm,
            nominal.direction,
            limits.origin_error_mm,
            limits.direction_error_deg,
        ),
        limits,
    )
    detectable = detectable_errors(
        np.repeat(normals, readings_per_pose, axis=0),
        np.repeat(expected, readings_per_pose),
        nominal.origin_mm,
        nominal.direction,
        pivot_mm=pivot_mm,
        noise=noise,
    )
    return ValidationPlan(poses, expected, readings_per_pose, detectable)


def _fitting(
    angles: NDArray[np.float64],
    targets: NDArray[np.float64],
    nominal: SensorNominal,
    limits: PlanLimits,
    pivot_mm: ArrayLike,
) -> list[NDArray[np.float64]]:
    """Per tilt the pose of design.build_poses, or NaN where none fits the travel."""
    out = []
    for angle, target in zip(angles, targets, strict=True):
        built = build_poses(angle[np.newaxis], np.array([target]), nominal, limits, pivot_mm)
        out.append(built.poses[0] if built.poses.shape[0] else np.full(6, np.nan))
    return out
