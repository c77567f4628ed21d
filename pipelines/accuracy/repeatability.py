"""Repeatability of O and t over repeated calibration runs (method.md §7, the paper's Table 2)."""

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.geometry.rigid import readonly_array

UM_PER_MM = 1000.0


@dataclass(frozen=True)
class Repeatability:
    """Mean and spread of r calibrations of one sensor (arrays read-only).

    Attributes
    ----------
    n_repeats : int
        r.
    origin_mean_mm : array, shape (3,)
        Mean of O_j [mm].
    direction_mean : array, shape (3,)
        Normalised mean of the unit vectors t_j [-].
    sd_origin_um : array, shape (3,)
        Standard deviation of O per axis, ddof = 1 [µm]; NaN for r = 1.
    sd_direction_deg : float
        Angular standard deviation sqrt(Σ θ_j² / (r − 1)), θ_j the angle between t_j and the
        mean direction [deg]; NaN for r = 1.
    """

    n_repeats: int
    origin_mean_mm: NDArray[np.float64]
    direction_mean: NDArray[np.float64]
    sd_origin_um: NDArray[np.float64]
    sd_direction_deg: float

    def __post_init__(self) -> None:
        for name in ("origin_mean_mm", "direction_mean", "sd_origin_um"):
            object.__setattr__(self, name, readonly_array(getattr(self, name)))


def repeatability(origins_mm: ArrayLike, directions: ArrayLike) -> Repeatability:
    """Mean O and t and their standard deviations over repeated calibrations.

    Parameters
    ----------
    origins_mm : array, shape (r, 3)
        O_j of each run [mm].
    directions : array, shape (r, 3)
        t_j of each run [-]; each is normalised here before averaging.

    Returns
    -------
    Repeatability
        With r = 1 the means are that run and both SDs are NaN (undefined from one run).

    Raises
    ------
    ValueError
        r = 0, mismatched shapes, non-finite values, a zero direction, or directions whose mean
        vector vanishes (no mean direction).
    """
    origins = np.asarray(origins_mm, dtype=np.float64)
    t = np.asarray(directions, dtype=np.float64)
    if origins.ndim != 2 or origins.shape[1] != 3 or t.shape != origins.shape:
        raise ValueError(
            "origins_mm and directions must both have shape (r, 3), got "
            f"{origins.shape} and {t.shape}"
        )
    r = origins.shape[0]
    if r == 0:
        raise ValueError("repeatability needs at least one calibration run, got 0")
    if not (np.all(np.isfinite(origins)) and np.all(np.isfinite(t))):
        raise ValueError("origins_mm and directions must be finite, got NaN or inf")
    norms = np.linalg.norm(t, axis=1)
    if np.any(norms == 0.0):
        row = int(np.argmin(norms))
        raise ValueError(f"directions must be non-zero, got a zero vector in row {row}")
    t = t / norms[:, np.newaxis]
    mean_vector = t.mean(axis=0)
    mean_norm = float(np.linalg.norm(mean_vector))
    if mean_norm < 1e-12:
        raise ValueError("directions cancel out: their mean vector is zero, no mean direction")
    mean_t = mean_vector / mean_norm

    if r == 1:
        sd_origin_um = np.full(3, math.nan)
        sd_direction_deg = math.nan
    else:
        sd_origin_um = origins.std(axis=0, ddof=1) * UM_PER_MM
        # θ_j by atan2(‖t_j × t̄‖, t_j · t̄): accurate for tiny angles, unlike arccos.
        theta = np.arctan2(np.linalg.norm(np.cross(t, mean_t), axis=1), t @ mean_t)
        sd_direction_deg = math.degrees(math.sqrt(float(np.sum(theta**2)) / (r - 1)))
    return Repeatability(
        n_repeats=r,
        origin_mean_mm=origins.mean(axis=0),
        direction_mean=mean_t,
        sd_origin_um=sd_origin_um,
        sd_direction_deg=sd_direction_deg,
    )
