"""History and drift of calibrated sensor parameters (pure numpy, no I/O).

For one sensor, one method and one frame, tonight's parameters (mean over the night's repeats)
are compared with earlier runs:

- ``previous``: the most recent earlier run;
- ``median``: the component-wise median of the last N earlier runs (t renormalised).

The shift of the probe base point O is reported in µm (vector and norm), the shift of the beam
direction t as the angle between the two unit vectors, in degrees. A shift is flagged when it
exceeds

    threshold_o_um  = max(floor_o_um,  k · f · s_o_um),   s_o_um = sqrt(s_x² + s_y² + s_z²)
    threshold_t_deg = max(floor_t_deg, k · f · s_t_deg)

- s_x, s_y, s_z [µm] and s_t_deg are the single-calibration repeatability standard deviations
  (method.md §7, repeatability.csv), pooled over tonight and the same N earlier runs, each
  weighted by its degrees of freedom (n_repeats − 1). s_o_um is the root of the trace of O's
  covariance, which a rotation of the frame leaves unchanged, so it serves CPCS and WCS alike.
- f = max(1, sqrt(1/r_tonight + c/R_reference)), with R the repeats behind the reference (the
  previous run's r, or the sum over the median's window) and c = π/2 for a median of three or
  more runs (the median's asymptotic efficiency), 1 otherwise. The square root is the SD of the
  difference of two means per single-calibration SD; it is not allowed below 1 because
  averaging a night's repeats removes only within-night noise: what all repeats of a night
  share (end-effector placement, CMM plane, tracker registration, temperature) does not
  average out and is not in the repeatability. On the twin a night mean of t moved by 3.2 times
  the SD that within-night noise predicts (docs/operations.md). So a night with many repeats is
  judged against one calibration's scatter; a single-repeat night (f > 1) against more.
- The floors stand for the between-night effects of the order of the paper's repeatability;
  without any repeatability the floors alone apply.

A second, independent test compares each shift with the combined standard uncertainty of the
two results (docs/uncertainty.md; the GUM's normalised difference, ISO 13528 §9.7 E_n with k):

    flagged_u  when  |ΔO_i| > k · sqrt(u_tonight,i² + u_ref,i²)   for an axis i of x, y, z
               or    angle(t_tonight, t_ref) > k · sqrt(u_t,tonight² + u_t,ref²)

- u_i [µm] is the standard uncertainty (k = 1) of the mean O over a night's repeats, per axis in
  the row's frame, u_t [deg] the RMS angle of the mean t (calibration's uncertainty budget,
  docs/uncertainty.md). Per axis, because a shift along one well-determined axis (O_z, u ≈ 3 µm)
  stands out of its own u long before it moves the norm past a threshold set by the poorly
  determined lateral axes.
- u_ref of ``previous`` is that run's u. u_ref of ``median`` over N runs is
  u_ref² = c · mean_j(u_j²) / N, c as in f: π/2 (the median's asymptotic variance factor) for
  N ≥ 3, 1 otherwise (the median of one or two runs is their mean). This treats nights as
  independent, which is what a night's u says (each night is a new calibration); common-mode
  parts that the nights really share (the same plane, the same non-linearity) cancel in the
  difference, so the test errs on the side of not flagging.
- When any of the eight u (three axes and t, tonight and reference) is unknown (NaN: results
  written before the uncertainty existed, or a failed budget) the test does not apply:
  ``flagged_u`` is False and ``u_test`` says why.

The sensor is flagged when either test flags; ``flag_reason`` names which.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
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
    u_origin_um
        Standard uncertainty (k = 1) of the mean O per axis, shape (3,) [µm]; NaN when unknown.
    u_direction_deg
        Standard uncertainty of the mean t as an RMS angle [deg]; NaN when unknown.
    """

    origin_mm: FloatArray
    direction: FloatArray
    sd_origin_um: FloatArray
    sd_direction_deg: float
    n_repeats: int
    u_origin_um: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    u_direction_deg: float = math.nan


@dataclass(frozen=True)
class PooledRepeatability:
    """Single-calibration repeatability pooled over several runs.

    Attributes
    ----------
    sd_origin_um
        Pooled SD of O per axis, shape (3,) [µm] (NaN without repeatability).
    sd_origin_3d_um
        sqrt of the summed pooled variances [µm].
    sd_direction_deg
        Pooled angular SD of t [deg].
    dof
        Degrees of freedom pooled (Σ (n_repeats − 1)).
    n_runs
        Runs that contributed.
    """

    sd_origin_um: FloatArray
    sd_origin_3d_um: float
    sd_direction_deg: float
    dof: int
    n_runs: int


@dataclass(frozen=True)
class Drift:
    """Shift of tonight's parameters from one reference, and its thresholds.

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
    noise_factor
        f = max(1, sqrt(1/r_tonight + c/R_reference)) [-] (module docstring); NaN without
        history.
    threshold_o_um, threshold_t_deg
        The thresholds of the repeatability test [µm], [deg].
    flagged
        Whether either test flags (``flagged_repeatability or flagged_u``).
    flagged_repeatability
        Whether |ΔO| or Δt exceeds its repeatability threshold.
    u_shift_o_xyz_um
        sqrt(u_tonight² + u_ref²) per axis of O, shape (3,) [µm]; NaN when the u test does not
        apply.
    u_shift_t_deg
        sqrt(u_t,tonight² + u_t,ref²) [deg]; NaN when the u test does not apply.
    k
        Coverage factor of the u test [-].
    ratio_u
        The largest of |ΔO_i| / u_shift_o_i and Δt / u_shift_t [-]: the u test flags when it
        exceeds k; NaN when the test does not apply.
    flagged_u
        Whether the u test flags (False when it does not apply).
    u_test
        ``"applied"`` or ``"not applied: <why>"``.
    """

    reference: Reference
    n_history: int
    shift_o_xyz_um: FloatArray
    shift_o_um: float
    shift_t_deg: float
    noise_factor: float
    threshold_o_um: float
    threshold_t_deg: float
    flagged: bool
    flagged_repeatability: bool = False
    u_shift_o_xyz_um: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    u_shift_t_deg: float = math.nan
    k: float = math.nan
    ratio_u: float = math.nan
    flagged_u: bool = False
    u_test: str = "not applied: no earlier run to compare with"

    @property
    def flag_reason(self) -> str:
        """Which test flagged: ``repeatability``, ``uncertainty``, both joined by ``+``, or ""."""
        return "+".join(
            name
            for name, hit in (
                ("repeatability", self.flagged_repeatability),
                ("uncertainty", self.flagged_u),
            )
            if hit
        )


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


def pool_repeatability(runs: Sequence[ParameterSet]) -> PooledRepeatability:
    """Pool the single-calibration repeatability of ``runs``.

    Each run contributes its variances weighted by ``n_repeats − 1``; runs with fewer than two
    repeats or non-finite SDs contribute nothing.

    Parameters
    ----------
    runs
        Tonight's parameters and the earlier runs of the window.

    Returns
    -------
    PooledRepeatability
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
        return PooledRepeatability(np.full(3, np.nan), np.nan, np.nan, 0, 0)
    sd_o_um = np.sqrt(var_sum / dof)
    return PooledRepeatability(
        sd_origin_um=sd_o_um,
        sd_origin_3d_um=float(np.sqrt(np.sum(sd_o_um**2))),
        sd_direction_deg=float(np.sqrt(var_t_sum / dof)),
        dof=dof,
        n_runs=n_runs,
    )


def noise_factor(
    n_repeats_tonight: int, reference_repeats: Sequence[int], *, median: bool
) -> float:
    """f = max(1, sqrt(1/r_tonight + c/R)) (module docstring) [-].

    Parameters
    ----------
    n_repeats_tonight
        r_tonight (at least 1).
    reference_repeats
        Repeats of each run behind the reference.
    median
        Whether the reference is a median (c = π/2 for three or more runs, else 1).
    """
    total = sum(max(r, 1) for r in reference_repeats)
    c = np.pi / 2.0 if median and len(reference_repeats) >= 3 else 1.0
    return max(1.0, float(np.sqrt(1.0 / max(n_repeats_tonight, 1) + c / total)))


def thresholds(
    pooled: PooledRepeatability, factor: float, settings: NightlySettings
) -> tuple[float, float]:
    """(threshold_o_um, threshold_t_deg) = max(floor, k · f · pooled SD); floors without SD."""
    if pooled.dof == 0:
        return settings.floor_o_um, settings.floor_t_deg
    return (
        max(settings.floor_o_um, settings.drift_k * factor * pooled.sd_origin_3d_um),
        max(settings.floor_t_deg, settings.drift_k * factor * pooled.sd_direction_deg),
    )


def reference_u(basis: Sequence[ParameterSet], *, median: bool) -> tuple[FloatArray, float]:
    """u of the reference: (u_origin_um per axis [µm], u_direction_deg [deg]).

    ``previous`` (one run): that run's u. ``median`` of N runs: u² = c · mean_j(u_j²) / N with
    c = π/2 for N ≥ 3, else 1 (module docstring). NaN when any run's u is unknown.

    Parameters
    ----------
    basis
        The runs behind the reference (one for ``previous``).
    median
        Whether the reference is their median.
    """
    n = len(basis)
    if n == 0:
        return np.full(3, np.nan), math.nan
    if not median:  # the previous run alone
        return np.asarray(basis[-1].u_origin_um, dtype=np.float64), basis[-1].u_direction_deg
    u_o = np.stack([np.asarray(b.u_origin_um, dtype=np.float64) for b in basis])
    u_t = np.array([b.u_direction_deg for b in basis], dtype=np.float64)
    scale = (np.pi / 2.0 if n >= 3 else 1.0) / n
    return np.sqrt(scale * np.mean(u_o**2, axis=0)), float(np.sqrt(scale * np.mean(u_t**2)))


def uncertainty_test(
    shift_xyz_um: FloatArray,
    shift_t_deg: float,
    tonight: ParameterSet,
    u_ref_origin_um: FloatArray,
    u_ref_direction_deg: float,
    k: float,
) -> tuple[FloatArray, float, float, bool, str]:
    """The shift against the combined u of the two results (module docstring).

    Returns
    -------
    (u_shift_o_xyz_um, u_shift_t_deg, ratio_u, flagged_u, u_test)
        NaNs, False and the reason when a u is unknown or not positive.
    """
    u_tonight = np.asarray(tonight.u_origin_um, dtype=np.float64)
    values = np.concatenate(
        [u_tonight, [tonight.u_direction_deg], u_ref_origin_um, [u_ref_direction_deg]]
    )
    nan3 = np.full(3, np.nan)
    if not np.all(np.isfinite(values)):
        side = "tonight's results" if not np.all(np.isfinite(values[:4])) else "the reference"
        return nan3, math.nan, math.nan, False, f"not applied: no u in {side}"
    u_shift_o = np.sqrt(u_tonight**2 + u_ref_origin_um**2)
    u_shift_t = float(np.hypot(tonight.u_direction_deg, u_ref_direction_deg))
    if not (np.all(u_shift_o > 0.0) and u_shift_t > 0.0):
        return u_shift_o, u_shift_t, math.nan, False, "not applied: u is zero"
    ratio = float(max(np.max(np.abs(shift_xyz_um) / u_shift_o), shift_t_deg / u_shift_t))
    return u_shift_o, u_shift_t, ratio, ratio > k, "applied"


def _shift(
    reference: Reference,
    tonight: ParameterSet,
    window: Sequence[ParameterSet],
    pooled: PooledRepeatability,
    settings: NightlySettings,
) -> Drift:
    if reference == "previous":
        basis = [window[-1]]
        origin_ref_mm, direction_ref = basis[0].origin_mm, unit(basis[0].direction)
    else:
        basis = list(window)
        origin_ref_mm, direction_ref = median_parameters(basis)
    factor = noise_factor(
        tonight.n_repeats, [b.n_repeats for b in basis], median=reference == "median"
    )
    threshold_o_um, threshold_t_deg = thresholds(pooled, factor, settings)
    shift_xyz_um = (np.asarray(tonight.origin_mm) - origin_ref_mm) * 1000.0
    shift_o_um = float(np.linalg.norm(shift_xyz_um))
    shift_t_deg = angle_deg(tonight.direction, direction_ref)
    flagged_repeatability = shift_o_um > threshold_o_um or shift_t_deg > threshold_t_deg
    u_ref_o, u_ref_t = reference_u(basis, median=reference == "median")
    u_shift_o, u_shift_t, ratio, flagged_u, u_test = uncertainty_test(
        shift_xyz_um, shift_t_deg, tonight, u_ref_o, u_ref_t, settings.drift_k
    )
    return Drift(
        reference,
        len(basis),
        shift_xyz_um,
        shift_o_um,
        shift_t_deg,
        factor,
        threshold_o_um,
        threshold_t_deg,
        flagged_repeatability or flagged_u,
        flagged_repeatability=flagged_repeatability,
        u_shift_o_xyz_um=u_shift_o,
        u_shift_t_deg=u_shift_t,
        k=settings.drift_k,
        ratio_u=ratio,
        flagged_u=flagged_u,
        u_test=u_test,
    )


def compare(
    tonight: ParameterSet, history: Sequence[ParameterSet], settings: NightlySettings
) -> tuple[tuple[Drift, Drift], PooledRepeatability]:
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
    (previous, median), pooled
        Without history both drifts have ``n_history = 0``, NaN shifts, the floors as
        thresholds and ``flagged = False``.
    """
    window = list(history)[-settings.median_window :]
    pooled = pool_repeatability([tonight, *window])
    if not window:
        nan3 = np.full(3, np.nan)
        floors = (settings.floor_o_um, settings.floor_t_deg)
        return (
            Drift("previous", 0, nan3, np.nan, np.nan, np.nan, *floors, False, k=settings.drift_k),
            Drift("median", 0, nan3, np.nan, np.nan, np.nan, *floors, False, k=settings.drift_k),
        ), pooled
    previous = _shift("previous", tonight, window, pooled, settings)
    median = _shift("median", tonight, window, pooled, settings)
    return (previous, median), pooled
