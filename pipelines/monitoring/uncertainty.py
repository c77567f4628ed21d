"""Standard uncertainty of each stage's 3-D displacement D (Aft.) = a t (docs/method.md §6).

a = median(δ over the settled window) − δ_ref, δ_ref = median(δ over the baseline stage). Each
median's standard uncertainty is taken as √(π/2) · s / √m (the asymptotic efficiency of the median
of normal data), s = 1.4826 · MAD of the window's readings (robust against the stage's transient),
m its sample count. Then

    Cov(D) = (u²(a_settled) + u²(δ_ref)) t tᵀ + a² Cov(t)

and u_displacement = √(trace Cov(D) / 3), the RMS of its components' standard uncertainties.
Correlation between successive readings (vibration) is not modelled: s/√m assumes independent
readings, so for strongly correlated streams it is optimistic.
"""

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.monitoring.stages import MonitoringResult, Stage

MEDIAN_EFFICIENCY = math.sqrt(math.pi / 2.0)
MAD_TO_SD = 1.4826


def median_u(values: NDArray[np.float64]) -> float:
    """Standard uncertainty of the median of a window of readings (NaN when empty)."""
    if values.size == 0:
        return math.nan
    if values.size == 1:
        return 0.0
    spread = MAD_TO_SD * float(np.median(np.abs(values - np.median(values))))
    return MEDIAN_EFFICIENCY * spread / math.sqrt(values.size)


def stage_displacement_u_um(
    time_s: ArrayLike,
    offset_um: ArrayLike,
    stages: Sequence[Stage],
    result: MonitoringResult,
    direction: ArrayLike,
    direction_covariance: ArrayLike,
    settled_fraction: float,
) -> NDArray[np.float64]:
    """u_displacement per stage [µm], shape (n_stages,), NaN where D (Aft.) is undefined.

    Parameters
    ----------
    time_s, offset_um : array, shape (n,)
        The stream, sorted by time, offsets δ − δ_ref [µm].
    stages : sequence of Stage
        As given to summarise_monitoring (same order as result.stages).
    result : MonitoringResult
        Its summary (baseline stage, D (Aft.) per stage).
    direction : array, shape (3,)
        t in the frame of D.
    direction_covariance : array, shape (3, 3)
        Covariance of t in that frame [-].
    settled_fraction : float
        The settled window's share of each stage.
    """
    time = np.asarray(time_s, dtype=np.float64)
    offsets = np.asarray(offset_um, dtype=np.float64)
    t = np.asarray(direction, dtype=np.float64)
    cov_t = np.asarray(direction_covariance, dtype=np.float64)
    names = [stage.name for stage in stages]
    out = np.full(len(stages), math.nan)
    base = stages[names.index(result.baseline_stage)]
    in_base = (time >= base.start_s) & (time <= base.end_s)
    u_ref = median_u(offsets[in_base])
    for k, (stage, summary) in enumerate(zip(stages, result.stages, strict=True)):
        after = summary.offset_after_um
        if not math.isfinite(after):
            continue
        settled_start = stage.end_s - settled_fraction * (stage.end_s - stage.start_s)
        window = offsets[(time >= settled_start) & (time <= stage.end_s)]
        u_a = math.hypot(median_u(window), u_ref)
        covariance = u_a**2 * np.outer(t, t) + after**2 * cov_t
        out[k] = math.sqrt(max(float(np.trace(covariance)), 0.0) / 3.0)
    return out
