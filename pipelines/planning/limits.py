"""The limits every plan must respect, and the functions that check them (pinned messages).

- tilt cap: |α| ≤ A and |β| ≤ A (the operator's cap, what the sensor tolerates; [plan]
  max_tilt_deg, the paper's grid is bounded by 0.6°);
- hexapod rotation limits: |α|, |β|, |γ| ≤ tilt_deg = (about x, about y, about z);
- hexapod travel: |l|, |m|, |n| ≤ travel_mm = (x, y, z);
- the coupled workspace: every strut length within its range by inverse kinematics, when the
  limits carry a hexapod geometry (planning/hexapod.py);
- readings inside [range_min + margin, range_max − margin] for the nominal sensor and for every
  sensor whose O is within `origin_error_mm` and whose t is within `direction_error_deg` of the
  nominal (robustness to the nominal).
"""

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.errors import MicrodispError
from pipelines.planning.hexapod import HexapodGeometry, strut_margin_mm

#: The paper's tilt bound (Section 5.1), the default cap.
DEFAULT_MAX_TILT_DEG = 0.6
#: PI H-811.I2 class travel and rotation ranges (research notes, recalled, not from a datasheet):
#: the defaults when dataset.toml gives none; the plan states which values it used.
DEFAULT_TRAVEL_MM = (17.0, 17.0, 6.5)
DEFAULT_TILT_LIMITS_DEG = (10.0, 10.0, 21.0)
DEFAULT_MARGIN_MM = 0.05
DEFAULT_ORIGIN_ERROR_MM = 1.0
DEFAULT_DIRECTION_ERROR_DEG = 2.0
_TOLERANCE = 1e-9


class PlanError(MicrodispError, ValueError):
    """A plan or a plan request breaks a limit, or cannot be made within the limits."""


@dataclass(frozen=True)
class PlanLimits:
    """Everything a pose of a plan must stay within.

    Attributes
    ----------
    max_tilt_deg : float
        Cap on |α| and |β| [°].
    tilt_limits_deg : tuple of float
        Hexapod rotation limits (about x, y, z), symmetric ± [°].
    travel_mm : tuple of float
        Hexapod travel (x, y, z), symmetric ± [mm].
    range_mm : tuple of float
        The sensor's usable window (range_min_mm, range_max_mm) from sensors.csv [mm].
    margin_mm : float
        Readings stay this far inside the window [mm].
    origin_error_mm, direction_error_deg : float
        How far the true O [mm] and t [°] may be from the nominal with readings still inside.
    geometry : HexapodGeometry or None
        The hexapod's joints and strut range: poses are checked by inverse kinematics too.
    """

    max_tilt_deg: float = DEFAULT_MAX_TILT_DEG
    tilt_limits_deg: tuple[float, float, float] = DEFAULT_TILT_LIMITS_DEG
    travel_mm: tuple[float, float, float] = DEFAULT_TRAVEL_MM
    range_mm: tuple[float, float] = (0.4, 3.6)
    margin_mm: float = DEFAULT_MARGIN_MM
    origin_error_mm: float = DEFAULT_ORIGIN_ERROR_MM
    direction_error_deg: float = DEFAULT_DIRECTION_ERROR_DEG
    geometry: HexapodGeometry | None = None

    def __post_init__(self) -> None:
        check_limits(self)

    @property
    def window_mm(self) -> tuple[float, float]:
        """[range_min + margin, range_max − margin] [mm]."""
        return (self.range_mm[0] + self.margin_mm, self.range_mm[1] - self.margin_mm)


def _positive(name: str, value: float) -> None:
    if not np.isfinite(value) or value <= 0.0:
        raise PlanError(f"{name} must be a positive number, got {value}")


def check_limits(limits: PlanLimits) -> None:
    """Refuse limits that no plan could meet."""
    _positive("max_tilt_deg", limits.max_tilt_deg)
    if limits.max_tilt_deg > 45.0:
        raise PlanError(f"max_tilt_deg must be at most 45°, got {limits.max_tilt_deg}")
    for axis, value in zip("xyz", limits.tilt_limits_deg, strict=True):
        _positive(f"tilt_deg about {axis}", value)
    for axis, value in zip("xyz", limits.travel_mm, strict=True):
        _positive(f"travel_mm along {axis}", value)
    for name in ("margin_mm", "origin_error_mm", "direction_error_deg"):
        value = getattr(limits, name)
        if not np.isfinite(value) or value < 0.0:
            raise PlanError(f"{name} must be ≥ 0, got {value}")
    low, high = limits.window_mm
    if not high > low:
        raise PlanError(
            f"reading window [{limits.range_mm[0]} + {limits.margin_mm}, "
            f"{limits.range_mm[1]} − {limits.margin_mm}] mm is empty"
        )


def check_tilt_cap(poses: NDArray[np.float64], limits: PlanLimits) -> None:
    """|α| and |β| within the cap."""
    for column, name in ((0, "alpha"), (1, "beta")):
        bad = np.flatnonzero(np.abs(poses[:, column]) > limits.max_tilt_deg + _TOLERANCE)
        if bad.size:
            i = int(bad[0])
            raise PlanError(
                f"pose {i}: |{name}| = {abs(poses[i, column]):.4f}° exceeds the tilt cap "
                f"{limits.max_tilt_deg}° ({bad.size} poses)"
            )


def check_rotation_limits(poses: NDArray[np.float64], limits: PlanLimits) -> None:
    """|α|, |β|, |γ| within the hexapod's rotation limits."""
    for column, name in enumerate(("alpha", "beta", "gamma")):
        limit = limits.tilt_limits_deg[column]
        bad = np.flatnonzero(np.abs(poses[:, column]) > limit + _TOLERANCE)
        if bad.size:
            i = int(bad[0])
            raise PlanError(
                f"pose {i}: |{name}| = {abs(poses[i, column]):.4f}° exceeds the hexapod "
                f"rotation limit {limit}° ({bad.size} poses)"
            )


def check_travel(poses: NDArray[np.float64], limits: PlanLimits) -> None:
    """|l|, |m|, |n| within the hexapod's travel."""
    for column, name in zip((3, 4, 5), ("l", "m", "n"), strict=True):
        limit = limits.travel_mm[column - 3]
        bad = np.flatnonzero(np.abs(poses[:, column]) > limit + _TOLERANCE)
        if bad.size:
            i = int(bad[0])
            raise PlanError(
                f"pose {i}: |{name}| = {abs(poses[i, column]):.4f} mm exceeds the hexapod "
                f"travel {limit} mm ({bad.size} poses)"
            )


def check_readings(
    low_mm: NDArray[np.float64], high_mm: NDArray[np.float64], limits: PlanLimits
) -> None:
    """Reading bounds (over the nominal's error ball) inside the window."""
    window_low, window_high = limits.window_mm
    bad = np.flatnonzero((low_mm < window_low - _TOLERANCE) | (high_mm > window_high + _TOLERANCE))
    if bad.size:
        i = int(bad[0])
        raise PlanError(
            f"pose {i}: readings may reach [{low_mm[i]:.4f}, {high_mm[i]:.4f}] mm, outside the "
            f"window [{window_low:.4f}, {window_high:.4f}] mm (nominal within "
            f"{limits.origin_error_mm} mm and {limits.direction_error_deg}°; {bad.size} poses)"
        )


def check_struts(poses: NDArray[np.float64], limits: PlanLimits, pivot_mm: ArrayLike) -> None:
    """Every strut within its length range (inverse kinematics), when a geometry is given."""
    if limits.geometry is None:
        return
    margin = strut_margin_mm(limits.geometry, poses, pivot_mm)
    bad = np.flatnonzero(margin < -_TOLERANCE)
    if bad.size:
        i = int(bad[0])
        raise PlanError(
            f"pose {i}: a strut would leave its range {list(limits.geometry.strut_mm)} mm by "
            f"{-margin[i]:.3f} mm (inverse kinematics, {limits.geometry.source}; "
            f"{bad.size} poses)"
        )


def check_pose_limits(
    poses: NDArray[np.float64], limits: PlanLimits, pivot_mm: ArrayLike | None = None
) -> None:
    """Every kinematic limit: tilt cap, rotation limits, travel, struts (given a pivot)."""
    if poses.ndim != 2 or poses.shape[1] != 6 or not np.all(np.isfinite(poses)):
        raise PlanError(f"poses must be finite with shape (n, 6), got {poses.shape}")
    check_tilt_cap(poses, limits)
    check_rotation_limits(poses, limits)
    check_travel(poses, limits)
    if pivot_mm is not None:
        check_struts(poses, limits, pivot_mm)
