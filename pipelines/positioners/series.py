"""The readings a positioner solve takes from the monitoring (method.md §6, §9): each sensor's
stage offsets with their u, and the sensors' series on one time grid."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.monitoring.stages import Stage
from pipelines.monitoring.uncertainty import MAD_TO_SD, median_u

#: Smallest per-sample reading σ used as a series weight [µm].
MIN_SAMPLE_SIGMA_UM = 0.05


def stage_offset_u_um(
    time_s: ArrayLike,
    offset_um: ArrayLike,
    stages: tuple[Stage, ...],
    baseline_stage: str,
    settled_fraction: float,
) -> NDArray[np.float64]:
    """u of each stage's settled offset Δδ = median(settled) − δ_ref [µm], shape (n_stages,).

    As §6: the u of each median is √(π/2) · 1.4826 MAD / √m; the baseline's and the settled
    window's add in quadrature. NaN for a stage whose settled window is empty.
    """
    time = np.asarray(time_s, dtype=np.float64)
    offsets = np.asarray(offset_um, dtype=np.float64)
    names = [s.name for s in stages]
    base = stages[names.index(baseline_stage)]
    u_ref = median_u(offsets[(time >= base.start_s) & (time <= base.end_s)])
    out = np.full(len(stages), math.nan)
    for k, stage in enumerate(stages):  # one slice per stage, not per sample
        start = stage.end_s - settled_fraction * (stage.end_s - stage.start_s)
        window = offsets[(time >= start) & (time <= stage.end_s)]
        if window.size:
            out[k] = math.hypot(median_u(window), u_ref)
    return out


def sample_sigma_um(
    time_s: ArrayLike, offset_um: ArrayLike, stages: tuple[Stage, ...], baseline_stage: str
) -> float:
    """σ of one reading: 1.4826 MAD of the baseline stage's offsets [µm] (floored)."""
    time = np.asarray(time_s, dtype=np.float64)
    offsets = np.asarray(offset_um, dtype=np.float64)
    names = [s.name for s in stages]
    base = stages[names.index(baseline_stage)]
    window = offsets[(time >= base.start_s) & (time <= base.end_s)]
    if window.size < 2:
        return MIN_SAMPLE_SIGMA_UM
    spread = MAD_TO_SD * float(np.median(np.abs(window - np.median(window))))
    return max(spread, MIN_SAMPLE_SIGMA_UM)


def common_grid(
    times_s: list[NDArray[np.float64]], offsets_um: list[NDArray[np.float64]]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Every sensor's offsets on one time grid: the densest sensor's times inside the span all
    sensors cover, the others linearly interpolated there.

    Returns
    -------
    time_s : array, shape (n,)
    offsets_um : array, shape (n, m)
    """
    if not times_s or any(t.size == 0 for t in times_s):
        return np.empty(0), np.empty((0, len(times_s)))
    start = max(float(t.min()) for t in times_s)
    end = min(float(t.max()) for t in times_s)
    densest = max(range(len(times_s)), key=lambda j: times_s[j].size)
    grid = times_s[densest]
    grid = np.sort(grid[(grid >= start) & (grid <= end)])
    columns = []
    for t, y in zip(times_s, offsets_um, strict=True):  # one interpolation per sensor
        order = np.argsort(t, kind="stable")
        columns.append(np.interp(grid, t[order], y[order]))
    return grid, np.stack(columns, axis=1) if columns else np.empty((grid.size, 0))
