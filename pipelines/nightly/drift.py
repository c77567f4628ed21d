"""History and drift of calibrated sensor parameters (pure numpy, no I/O).

For one sensor, one method and one frame, tonight's parameters (mean over the night's repeats)
are compared with earlier runs:

- ``previous``: the most recent earlier run;
- ``median``: the component-wise median of the last N earlier runs (t renormalised).

The shift of the probe base point O is reported in µm (vector and norm), the shift of the beam
direction t as the angle between the two unit vectors, in degrees. A shift is flagged when it
exceeds

    threshold_o_um  = max(floor_o_um,  k · s_o_um),   s_o_um  = sqrt(s_x² + s_y² + s_z²)
    threshold_t_deg = max(floor_t_deg, k · s_t_deg)

where s_x, s_y, s_z [µm] and s_t_deg are the repeatability standard deviations (METHOD.md §7,
repeatability.csv) pooled over tonight and the same N earlier runs, each weighted by its degrees
of freedom (n_repeats − 1). s_o_um is the root of the trace of O's covariance, which a rotation
of the frame leaves unchanged, so the same value serves CPCS and WCS. Without any repeatability
(single-repeat nights) the floors alone apply.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from pipelines.nightly.settings import NightlySettings

FloatArray = NDArray[np.float64]
Reference = Literal["previous", "median"]


@dataclass(frozen=True)
class ParameterSet:
    """Calibrated parameters of one sensor in one run (mean over its repeats).

    Attributes
    ----------
    origin_mm
        O, shape (3,) [mm].
    direction
        t, unit vector, shape (3,) [-].
    sd_origin_um
        Repeatability SD of O per axis, shape (3,) [µm]; NaN when unknown (one repeat).
    sd_direction_deg
        Angular repeatability SD of t [deg]; NaN when unknown.
    n_repeats
        Number of calibration repeats the mean is taken over.
    """

    origin_mm: FloatArray
    direction: FloatArray
    sd_origin_um: FloatArray
    sd_direction_deg: float
    n_repeats: int


@dataclass(frozen=True)
class Thresholds:
    """Drift thresholds of one sensor and how they were obtained.

    Attributes
    ----------
    threshold_o_um, threshold_t_deg
        The thresholds [µm], [deg].
    pooled_sd_o_um
        Pooled SD per axis, shape (3,) [µm] (NaN without repeatability).
    pooled_sd_o_3d_um
        sqrt of the summed pooled variances [µm].
    pooled_sd_t_deg
        Pooled angular SD of t [deg].
    dof
        Degrees of freedom pooled (Σ (n_repeats − 1)).
    n_runs
        Runs that contributed repeatability.
    """

    threshold_o_um: float
    threshold_t_deg: float
    pooled_sd_o_um: FloatArray
    pooled_sd_o_3d_um: float
    pooled_sd_t_deg: float
    dof: int
    n_runs: int


@dataclass(frozen=True)
class Drift:
    """Shift of tonight's parameters from one reference.

    Attributes
    ----------
    reference
        ``"previous"`` or ``"median"``.
    n_history
        Earlier runs the reference is built from (0: no history, shifts NaN).
    shift_o_xyz_um
        O_tonight − O_reference, shape (3,) [µm].
    shift_o_um
        Its norm [µm].
    shift_t_deg
        Angle between t_tonight and t_reference [deg].
    flagged
        Whether either shift exceeds its threshold.
    """

    reference: Reference
    n_history: int
    shift_o_xyz_um: FloatArray
    shift_o_um: float
    shift_t_deg: float
    flagged: bool


def unit(vector: FloatArray) -> FloatArray:
    """Return ``vector / ‖vector‖``; raise ValueError for a zero or non-finite vector."""
    norm = float(np.linalg.norm(vector))
    if not np.isfinite(norm) or norm == 0.0:
        raise ValueError(f"direction must be a finite non-zero vector, got {vector.tolist()}")
    return np.asarray(vector, dtype=np.float64) / norm


def angle_deg(a: FloatArray, b: FloatArray) -> float:
    """Angle between two directions [deg], stable for small angles (atan2 of |a×b| and a·b)."""
    ua, ub = unit(a), unit(b)
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(ua, ub)), float(ua @ ub))))


def median_parameters(history: Sequence[ParameterSet]) -> tuple[FloatArray, FloatArray]:
    """Component-wise median of O [mm] and of t (renormalised) over ``history``.

    Raises
    ------
    ValueError
        For an empty history.
    """
    if not history:
        raise ValueError("median of an empty history")
    origins = np.stack([h.origin_mm for h in history])
    directions = np.stack([unit(h.direction) for h in history])
    return np.median(origins, axis=0), unit(np.median(directions, axis=0))


def pooled_thresholds(runs: Sequence[ParameterSet], settings: NightlySettings) -> Thresholds:
    """Pool the repeatability of ``runs`` and turn it into thresholds.

    Each run contributes its variances weighted by ``n_repeats − 1``; runs with fewer than two
    repeats or non-finite SDs contribute nothing.

    Parameters
    ----------
    runs
        Tonight's parameters and the earlier runs of the window.
    settings
        k and the floors.

    Returns
    -------
    Thresholds
    """
    var_sum = np.zeros(3)
    var_t_sum = 0.0
    dof = 0
    n_runs = 0
    for run in runs:
        weight = run.n_repeats - 1
        sd_o = np.asarray(run.sd_origin_um, dtype=np.float64)
        if weight < 1 or not (np.all(np.isfinite(sd_o)) and np.isfinite(run.sd_direction_deg)):
            continue
        var_sum += weight * sd_o**2
        var_t_sum += weight * run.sd_direction_deg**2
        dof += weight
        n_runs += 1
    if dof == 0:
        nan3 = np.full(3, np.nan)
        return Thresholds(settings.floor_o_um, settings.floor_t_deg, nan3, np.nan, np.nan, 0, 0)
    sd_o_um = np.sqrt(var_sum / dof)
    sd_o_3d_um = float(np.sqrt(np.sum(sd_o_um**2)))
    sd_t_deg = float(np.sqrt(var_t_sum / dof))
    return Thresholds(
        threshold_o_um=max(settings.floor_o_um, settings.drift_k * sd_o_3d_um),
        threshold_t_deg=max(settings.floor_t_deg, settings.drift_k * sd_t_deg),
        pooled_sd_o_um=sd_o_um,
        pooled_sd_o_3d_um=sd_o_3d_um,
        pooled_sd_t_deg=sd_t_deg,
        dof=dof,
        n_runs=n_runs,
    )


def _shift(
    reference: Reference,
    n_history: int,
    tonight: ParameterSet,
    origin_ref_mm: FloatArray,
    direction_ref: FloatArray,
    thresholds: Thresholds,
) -> Drift:
    shift_xyz_um = (np.asarray(tonight.origin_mm) - origin_ref_mm) * 1000.0
    shift_o_um = float(np.linalg.norm(shift_xyz_um))
    shift_t_deg = angle_deg(tonight.direction, direction_ref)
    flagged = shift_o_um > thresholds.threshold_o_um or shift_t_deg > thresholds.threshold_t_deg
    return Drift(reference, n_history, shift_xyz_um, shift_o_um, shift_t_deg, flagged)


def compare(
    tonight: ParameterSet, history: Sequence[ParameterSet], settings: NightlySettings
) -> tuple[tuple[Drift, Drift], Thresholds]:
    """Compare tonight's parameters with the previous run and with the median of the last N.

    Parameters
    ----------
    tonight
        Tonight's parameters of one sensor, method and frame.
    history
        Earlier runs of the same sensor, method and frame, oldest first (one per dataset).
    settings
        ``median_window`` (N), k and floors.

    Returns
    -------
    (previous, median), thresholds
        Without history both drifts have ``n_history = 0``, NaN shifts and ``flagged = False``.
    """
    window = list(history)[-settings.median_window :]
    thresholds = pooled_thresholds([tonight, *window], settings)
    if not window:
        nan3 = np.full(3, np.nan)
        empty = [Drift(ref, 0, nan3, np.nan, np.nan, False) for ref in ("previous", "median")]
        return (empty[0], empty[1]), thresholds
    last = window[-1]
    previous = _shift("previous", 1, tonight, last.origin_mm, last.direction, thresholds)
    origin_med, direction_med = median_parameters(window)
    median = _shift("median", len(window), tonight, origin_med, direction_med, thresholds)
    return (previous, median), thresholds
