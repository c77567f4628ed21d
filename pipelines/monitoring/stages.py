"""Reading streams → 3-D displacements and per-stage summaries (method.md §6, paper Section 5.3).

For a sensor with calibrated direction t^W and a reference reading δ_ref (the median of the
baseline stage), the measured point moves by D(τ) = (δ(τ) − δ_ref) t^W. Per assembly stage the
summary holds the range of the offset δ − δ_ref during the stage ("d (Dur.)", Table 4) and the
3-D displacement after it ("D (Aft.)"), from the median offset over the settled end of the stage.
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.geometry.rigid import readonly_array
from pipelines.settings import DEFAULT_SETTLED_FRACTION

UM_PER_MM = 1000.0

#: ‖t‖ must be 1 within this tolerance [-]; t comes normalised from the calibration.
UNIT_DIRECTION_TOL = 1e-6


@dataclass(frozen=True)
class Stage:
    """One assembly stage: samples with start_s ≤ time < end_s belong to it.

    The last stage of a sequence also includes its end (time = end_s).

    Attributes
    ----------
    name : str
    start_s, end_s : float
        Start and end time [s], start_s < end_s.
    """

    name: str
    start_s: float
    end_s: float


@dataclass(frozen=True)
class StageSummary:
    """Summary of one stage (Table 4); displacement_um is read-only.

    Attributes
    ----------
    stage : Stage
    n_samples : int
        Samples inside the stage; 0 makes every value NaN.
    d_min_um, d_max_um : float
        Min and max of δ − δ_ref during the stage ("d (Dur.)") [µm].
    offset_after_um : float
        Median of δ − δ_ref over the final settled_fraction of the stage's duration [µm];
        NaN if that window holds no sample.
    displacement_um : array, shape (3,)
        offset_after · t^W ("D (Aft.)"), WCS components (or the frame t is given in) [µm].
    n_settled : int
        Samples in the settled window that offset_after_um is the median of.
    """

    stage: Stage
    n_samples: int
    d_min_um: float
    d_max_um: float
    offset_after_um: float
    displacement_um: NDArray[np.float64]
    n_settled: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "displacement_um", readonly_array(self.displacement_um))


@dataclass(frozen=True)
class MonitoringResult:
    """Per-stage summaries of one sensor's stream.

    Attributes
    ----------
    delta_ref_mm : float
        δ_ref, median reading of the baseline stage [mm].
    baseline_stage : str
        Name of the stage δ_ref comes from.
    stages : tuple of StageSummary
        One per stage, in the given (time) order.
    """

    delta_ref_mm: float
    baseline_stage: str
    stages: tuple[StageSummary, ...]


def check_direction(direction: ArrayLike) -> NDArray[np.float64]:
    """Coerce t to float64 (3,) and check it is a finite unit vector."""
    t = np.asarray(direction, dtype=np.float64)
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise ValueError(f"direction must be 3 finite numbers, got {t.tolist()!r}")
    norm = float(np.linalg.norm(t))
    if abs(norm - 1.0) > UNIT_DIRECTION_TOL:
        raise ValueError(f"direction must be a unit vector, got norm {norm:.9g}")
    return t


def check_stages(stages: Sequence[Stage]) -> tuple[Stage, ...]:
    """Stages must be non-empty, uniquely named, start < end, in time order, not overlapping."""
    checked = tuple(stages)
    if not checked:
        raise ValueError("at least one stage is needed, got none")
    names = [stage.name for stage in checked]
    duplicates = sorted({name for name in names if names.count(name) > 1})
    if duplicates:
        raise ValueError(f"stage names must be unique, got duplicates {duplicates}")
    for stage in checked:
        if not (math.isfinite(stage.start_s) and math.isfinite(stage.end_s)):
            raise ValueError(
                f"stage '{stage.name}': start_s and end_s must be finite, got "
                f"{stage.start_s!r} and {stage.end_s!r}"
            )
        if not stage.start_s < stage.end_s:
            raise ValueError(
                f"stage '{stage.name}': start_s {stage.start_s:g} s must be before "
                f"end_s {stage.end_s:g} s"
            )
    for previous, stage in pairwise(checked):
        if stage.start_s < previous.start_s:
            raise ValueError(
                f"stages are not in time order: '{stage.name}' (starts {stage.start_s:g} s) "
                f"comes after '{previous.name}' (starts {previous.start_s:g} s)"
            )
        if stage.start_s < previous.end_s:
            raise ValueError(
                f"stages '{previous.name}' and '{stage.name}' overlap: '{stage.name}' starts at "
                f"{stage.start_s:g} s before '{previous.name}' ends at {previous.end_s:g} s"
            )
    return checked


def _check_stream(
    time_s: ArrayLike, delta_mm: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    time = np.asarray(time_s, dtype=np.float64)
    delta = np.asarray(delta_mm, dtype=np.float64)
    if time.ndim != 1 or delta.shape != time.shape:
        raise ValueError(
            f"time_s and delta_mm must be 1-D of the same length, got {time.shape} and "
            f"{delta.shape}"
        )
    for name, values in (("time_s", time), ("delta_mm", delta)):
        bad = ~np.isfinite(values)
        if np.any(bad):
            index = int(np.flatnonzero(bad)[0])
            raise ValueError(f"{name} must be finite, got {values[index]!r} at index {index}")
    if np.any(np.diff(time) < 0):
        order = np.argsort(time, kind="stable")
        time, delta = time[order], delta[order]
    return time, delta


def displacements_um(
    delta_mm: ArrayLike, delta_ref_mm: float, direction: ArrayLike
) -> NDArray[np.float64]:
    """3-D displacement of the measured point per reading (method.md §6).

    Parameters
    ----------
    delta_mm : array, shape (n,)
        Readings δ(τ) [mm].
    delta_ref_mm : float
        Reference reading δ_ref [mm].
    direction : array, shape (3,)
        Unit displacement vector t^W [-].

    Returns
    -------
    array, shape (n, 3)
        D = (δ − δ_ref) t^W [µm], in the frame of ``direction``.
    """
    delta = np.asarray(delta_mm, dtype=np.float64).reshape(-1)
    t = check_direction(direction)
    offset_um = (delta - float(delta_ref_mm)) * UM_PER_MM
    return offset_um[:, np.newaxis] * t  # D = (δ − δ_ref) t  (§6)


def summarise_monitoring(
    time_s: ArrayLike,
    delta_mm: ArrayLike,
    stages: Sequence[Stage],
    direction: ArrayLike,
    *,
    baseline_stage: str | None = None,
    settled_fraction: float = DEFAULT_SETTLED_FRACTION,
) -> MonitoringResult:
    """Per-stage d (Dur.) and D (Aft.) of one sensor's reading stream (method.md §6, Table 4).

    Parameters
    ----------
    time_s : array, shape (n,)
        Sample times [s]; sorted here (stably) if not in order.
    delta_mm : array, shape (n,)
        Readings δ [mm].
    stages : sequence of Stage
        In time order, not overlapping, each start_s < end_s. Samples with
        start_s ≤ time < end_s belong to a stage; the last stage also includes time = end_s.
        Samples outside every stage are ignored.
    direction : array, shape (3,)
        Unit displacement vector t^W [-].
    baseline_stage : str, optional
        Stage whose median reading is δ_ref; default the first stage in time.
    settled_fraction : float
        The final fraction of each stage's duration whose median offset is "after" the stage,
        0 < settled_fraction ≤ 1 [-].

    Returns
    -------
    MonitoringResult

    Raises
    ------
    ValueError
        Bad stream or stages (messages name the stage), unknown baseline stage (the message lists
        the known ones), a baseline stage without samples, settled_fraction outside (0, 1].
    """
    time, delta = _check_stream(time_s, delta_mm)
    checked = check_stages(stages)
    t = check_direction(direction)
    if not 0.0 < settled_fraction <= 1.0:
        raise ValueError(f"settled_fraction must be in (0, 1], got {settled_fraction!r}")

    names = [stage.name for stage in checked]
    baseline = names[0] if baseline_stage is None else baseline_stage
    if baseline not in names:
        raise ValueError(f"baseline stage '{baseline}' is not a stage; known stages: {names}")

    starts = np.array([stage.start_s for stage in checked])
    ends = np.array([stage.end_s for stage in checked])
    settled_starts = ends - settled_fraction * (ends - starts)
    # Sample index ranges [first, last): half-open [start, end) per stage, the last one closed.
    first = np.searchsorted(time, starts, side="left")
    settled_first = np.searchsorted(time, settled_starts, side="left")
    last = np.searchsorted(time, ends, side="left")
    last[-1] = np.searchsorted(time, ends[-1], side="right")

    k_base = names.index(baseline)
    if last[k_base] <= first[k_base]:
        raise ValueError(f"baseline stage '{baseline}' has no samples: δ_ref is undefined")
    delta_ref = float(np.median(delta[first[k_base] : last[k_base]]))  # δ_ref (§6)
    offset_um = (delta - delta_ref) * UM_PER_MM  # δ − δ_ref [µm]

    summaries = tuple(
        _summarise_stage(stage, offset_um[lo:hi], offset_um[settled:hi], t)
        for stage, lo, settled, hi in zip(checked, first, settled_first, last, strict=True)
    )
    return MonitoringResult(delta_ref_mm=delta_ref, baseline_stage=baseline, stages=summaries)


def _summarise_stage(
    stage: Stage,
    offset_um: NDArray[np.float64],
    settled_offset_um: NDArray[np.float64],
    direction: NDArray[np.float64],
) -> StageSummary:
    """One stage from its slice of offsets (vectorised; one call per stage, not per sample)."""
    if offset_um.size == 0:
        return StageSummary(
            stage=stage,
            n_samples=0,
            d_min_um=math.nan,
            d_max_um=math.nan,
            offset_after_um=math.nan,
            displacement_um=np.full(3, math.nan),
            n_settled=0,
        )
    after_um = float(np.median(settled_offset_um)) if settled_offset_um.size else math.nan
    return StageSummary(
        stage=stage,
        n_samples=int(offset_um.size),
        d_min_um=float(offset_um.min()),  # d (Dur.) min
        d_max_um=float(offset_um.max()),  # d (Dur.) max
        offset_after_um=after_um,
        displacement_um=after_um * direction,  # D (Aft.) = offset_after · t^W
        n_settled=int(settled_offset_um.size),
    )


def summarise_statistics(
    stages: Sequence[Stage],
    direction: ArrayLike,
    *,
    n_samples: Sequence[int],
    d_min_mm: Sequence[float],
    d_max_mm: Sequence[float],
    settled_count: Sequence[int],
    settled_middle_mm: ArrayLike,
    baseline_middle_mm: ArrayLike,
    baseline_stage: str | None = None,
    settled_fraction: float = DEFAULT_SETTLED_FRACTION,
) -> MonitoringResult:
    """:func:`summarise_monitoring` from per-stage statistics of a stream read in passes.

    The stream itself is never held: per stage its sample count, reading range, the two middle
    readings of its settled window, and the two middle readings of the baseline stage (equal for
    an odd count) are enough for Table 4. The result equals :func:`summarise_monitoring` of the
    same samples exactly: δ − δ_ref and the scaling to µm are monotone, so min and max commute
    with them, and a median is the mean of the middle pair as numpy computes it.

    Parameters
    ----------
    stages, direction, baseline_stage, settled_fraction
        As :func:`summarise_monitoring`.
    n_samples, d_min_mm, d_max_mm : sequence, one per stage
        Samples in the stage and their min and max reading δ [mm] (NaN when empty).
    settled_count : sequence of int, one per stage
        Samples in the stage's settled window.
    settled_middle_mm : array, shape (n_stages, 2)
        The middle readings of each settled window [mm] (NaN when empty).
    baseline_middle_mm : array, shape (2,)
        The middle readings of the baseline stage [mm].

    Raises
    ------
    ValueError
        As :func:`summarise_monitoring`.
    """
    checked = check_stages(stages)
    t = check_direction(direction)
    if not 0.0 < settled_fraction <= 1.0:
        raise ValueError(f"settled_fraction must be in (0, 1], got {settled_fraction!r}")
    names = [stage.name for stage in checked]
    baseline = names[0] if baseline_stage is None else baseline_stage
    if baseline not in names:
        raise ValueError(f"baseline stage '{baseline}' is not a stage; known stages: {names}")
    if n_samples[names.index(baseline)] == 0:
        raise ValueError(f"baseline stage '{baseline}' has no samples: δ_ref is undefined")
    delta_ref = float(np.median(np.asarray(baseline_middle_mm, dtype=np.float64)))  # δ_ref (§6)
    middle = np.asarray(settled_middle_mm, dtype=np.float64).reshape(len(checked), 2)
    summaries = []
    for k, stage in enumerate(checked):
        if n_samples[k] == 0:
            summaries.append(_summarise_stage(stage, np.empty(0), np.empty(0), t))
            continue
        after_um = (
            float(np.median((middle[k] - delta_ref) * UM_PER_MM)) if settled_count[k] else math.nan
        )
        summaries.append(
            StageSummary(
                stage=stage,
                n_samples=int(n_samples[k]),
                d_min_um=float((d_min_mm[k] - delta_ref) * UM_PER_MM),  # d (Dur.) min
                d_max_um=float((d_max_mm[k] - delta_ref) * UM_PER_MM),  # d (Dur.) max
                offset_after_um=after_um,
                displacement_um=after_um * t,  # D (Aft.) = offset_after · t^W
                n_settled=int(settled_count[k]),
            )
        )
    return MonitoringResult(
        delta_ref_mm=delta_ref, baseline_stage=baseline, stages=tuple(summaries)
    )
