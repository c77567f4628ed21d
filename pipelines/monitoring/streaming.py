"""Stage statistics of long reading streams in bounded memory, batch by batch (method.md §6).

numpy only: the caller (pipelines.iotools.streams) reads the files and feeds batches of
(sensor code, time [s], δ [mm]); nothing here touches a file. Memory is bounded by the number of
sensors × stages, never by the stream length:

- :class:`ScanStatistics` — one pass: per sensor and stage the sample count and δ range, per
  sensor the count and time span.
- :class:`MedianSelection` — the exact medians of the settled windows and of the baseline stage
  by histogram refinement: every pass counts the members of each window in B bins between known
  bounds and keeps only the bins holding the median's rank(s); when few candidates are left they
  are collected and sorted. Typically two passes; the result equals ``numpy.median`` of the window
  bit for bit (the same middle values, averaged the same way).
- :class:`Decimation` — the series for the report: every sample of a short stream, else per
  sensor the min and max reading in each of ``buckets`` time buckets (with their times).
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pipelines.monitoring.stages import Stage

#: Bins per window and refinement pass, and the collect threshold, are bounded by these totals.
HISTOGRAM_CELLS = 1 << 22
COLLECT_VALUES = 1 << 23
MAX_LEVELS = 8


def stage_of(stages: Sequence[Stage], time_s: NDArray[np.float64]) -> NDArray[np.int64]:
    """Index of the stage each sample belongs to, −1 outside every stage.

    Half-open [start_s, end_s) per stage, the last stage closed (as
    :func:`~pipelines.monitoring.summarise_monitoring`); stages in time order, not overlapping.
    """
    starts = np.array([s.start_s for s in stages])
    ends = np.array([s.end_s for s in stages])
    index = np.searchsorted(starts, time_s, side="right") - 1
    safe = np.maximum(index, 0)
    inside = (index >= 0) & (time_s < ends[safe])
    last = len(stages) - 1
    inside |= (index == last) & (time_s == ends[last])
    return np.where(inside, index, -1)


def settled_starts(stages: Sequence[Stage], settled_fraction: float) -> NDArray[np.float64]:
    """Start of each stage's settled window [s]: end − fraction · (end − start), as in §6."""
    starts = np.array([s.start_s for s in stages])
    ends = np.array([s.end_s for s in stages])
    settled: NDArray[np.float64] = ends - settled_fraction * (ends - starts)
    return settled


def grouped(key: NDArray[np.int64]) -> tuple[NDArray[np.int64] | None, NDArray[np.int64]]:
    """Runs of equal consecutive keys: (an order that makes them few, or None, run starts).

    A stream written per sensor (or per hour, per sensor) has long runs already; rows interleaved
    sample by sample are stably sorted by key first (a radix sort for small keys)."""
    if key.size == 0:
        return None, np.zeros(0, dtype=np.int64)
    change = np.flatnonzero(key[1:] != key[:-1]) + 1
    if change.size <= key.size // 16:
        return None, np.concatenate([[0], change])
    small = key.astype(np.int16) if key.max() < (1 << 15) else key
    order = np.argsort(small, kind="stable")
    sorted_key = key[order]
    change = np.flatnonzero(sorted_key[1:] != sorted_key[:-1]) + 1
    return order, np.concatenate([[0], change])


def group_min_max(
    key: NDArray[np.int64],
    value: NDArray[np.float64],
    out_min: NDArray[np.float64],
    out_max: NDArray[np.float64],
) -> None:
    """out_min[k] = min(out_min[k], values with key k), and the max likewise (vectorised)."""
    if key.size == 0:
        return
    order, starts = grouped(key)
    if order is not None:
        key, value = key[order], value[order]
    keys = key[starts]
    np.minimum.at(out_min, keys, np.minimum.reduceat(value, starts))
    np.maximum.at(out_max, keys, np.maximum.reduceat(value, starts))


class ScanStatistics:
    """Per sensor: count and time span; per sensor and stage: count and δ min/max (one pass)."""

    def __init__(self, n_sensors: int, stages: Sequence[Stage]) -> None:
        self.stages = tuple(stages)
        n_stages = max(len(self.stages), 1)
        self.count = np.zeros(n_sensors, dtype=np.int64)
        self.stage_count = np.zeros((n_sensors, n_stages), dtype=np.int64)
        self.stage_min_mm = np.full((n_sensors, n_stages), np.inf)
        self.stage_max_mm = np.full((n_sensors, n_stages), -np.inf)
        #: First and last sample time per sensor [s] (±inf before any sample).
        self.time_min_s = np.full(n_sensors, np.inf)
        self.time_max_s = np.full(n_sensors, -np.inf)
        #: Samples per sensor before the first stage starts, and after the last one ends.
        self.before_count = np.zeros(n_sensors, dtype=np.int64)
        self.after_count = np.zeros(n_sensors, dtype=np.int64)

    def update(
        self,
        code: NDArray[np.int64],
        time_s: NDArray[np.float64],
        delta_mm: NDArray[np.float64],
        stage: NDArray[np.int64] | None = None,
    ) -> None:
        """Add one batch of valid samples (codes index the sensors)."""
        if code.size == 0:
            return
        self.count += np.bincount(code, minlength=self.count.size)
        group_min_max(code, time_s, self.time_min_s, self.time_max_s)
        if not self.stages:
            return
        stage = stage_of(self.stages, time_s) if stage is None else stage
        inside = stage >= 0
        if not inside.all():  # between stages is usual (transitions); beyond them is not
            early = time_s < self.stages[0].start_s
            late = time_s > self.stages[-1].end_s
            self.before_count += np.bincount(code[early], minlength=self.count.size)
            self.after_count += np.bincount(code[late], minlength=self.count.size)
        flat = code[inside] * self.stage_count.shape[1] + stage[inside]
        values = delta_mm[inside]
        self.stage_count += np.bincount(flat, minlength=self.stage_count.size).reshape(
            self.stage_count.shape
        )
        group_min_max(flat, values, self.stage_min_mm.reshape(-1), self.stage_max_mm.reshape(-1))


@dataclass(frozen=True)
class WindowMedians:
    """The medians :class:`MedianSelection` found, per sensor.

    Attributes
    ----------
    settled_count : array (n_sensors, n_stages)
        Samples in each stage's settled window.
    settled_middle_mm : array (n_sensors, n_stages, 2)
        The two middle readings of each settled window (equal for an odd count; NaN if empty).
    baseline_middle_mm : array (n_sensors, 2)
        The two middle readings of the baseline stage (NaN if empty).
    """

    settled_count: NDArray[np.int64]
    settled_middle_mm: NDArray[np.float64]
    baseline_middle_mm: NDArray[np.float64]


_Level = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]]


class MedianSelection:
    """Exact medians of each sensor's settled windows and baseline stage, pass after pass.

    Windows: ``w < n_stages`` is the settled window of stage w (time ≥ its settled start); window
    ``n_stages`` is the whole baseline stage. Call :meth:`update` with every batch of the stream,
    then :meth:`end_pass`; repeat while :attr:`done` is False; then :meth:`result`.
    """

    def __init__(
        self,
        stages: Sequence[Stage],
        baseline_index: int,
        settled_fraction: float,
        low_mm: NDArray[np.float64],
        high_mm: NDArray[np.float64],
    ) -> None:
        """``low_mm``/``high_mm`` (one per sensor) bound every reading of that sensor (its
        measurable range: readings outside it were quarantined)."""
        self.stages = tuple(stages)
        self.n_stages = len(self.stages)
        self.n_sensors = int(np.asarray(low_mm).size)
        self.baseline = baseline_index
        self.settled_start_s = settled_starts(self.stages, settled_fraction)
        self.n_windows = self.n_stages + 1
        groups = self.n_sensors * self.n_windows
        self.bins = int(min(1 << 16, max(1 << 10, HISTOGRAM_CELLS // max(groups, 1))))
        self.collect_limit = max(1 << 12, COLLECT_VALUES // max(groups, 1))
        lo = np.repeat(np.asarray(low_mm, dtype=np.float64), self.n_windows)
        hi = np.repeat(np.asarray(high_mm, dtype=np.float64), self.n_windows)
        self.levels: list[_Level] = []
        span = hi - lo
        self._lo = lo
        self._inv = np.where(span > 0, self.bins / np.where(span > 0, span, 1.0), 0.0)
        self.count = np.full(groups, -1, dtype=np.int64)  # members of the window, once known
        self.below = np.zeros(groups, dtype=np.int64)  # window members below the candidates
        self.candidates = np.zeros(groups, dtype=np.int64)
        self.value = np.full((groups, 2), np.nan)
        self.resolved = np.zeros(groups, dtype=bool)
        self.collecting = np.zeros(groups, dtype=bool)
        self._start_pass()

    # -- the passes --------------------------------------------------------------------------

    def _start_pass(self) -> None:
        self._hist = np.zeros(self.count.size * self.bins, dtype=np.int64)
        self._min = np.full(self.count.size, np.inf)
        self._max = np.full(self.count.size, -np.inf)
        self._collected: list[tuple[NDArray[np.int64], NDArray[np.float64]]] = []

    @property
    def done(self) -> bool:
        """Every window's median is known."""
        return bool(np.all(self.resolved))

    def update(
        self,
        code: NDArray[np.int64],
        time_s: NDArray[np.float64],
        delta_mm: NDArray[np.float64],
        stage: NDArray[np.int64] | None = None,
    ) -> None:
        """Feed one batch of valid samples of the stream (the same batches every pass);
        ``stage`` is :func:`stage_of` the times, if the caller has it."""
        if code.size == 0 or not self.n_stages:
            return
        stage = stage_of(self.stages, time_s) if stage is None else stage
        safe = np.maximum(stage, 0)
        settled = (time_s >= self.settled_start_s[safe]) & (stage >= 0)
        base = stage == self.baseline
        first = code * self.n_windows
        self._feed(first[settled] + safe[settled], delta_mm[settled])
        self._feed(first[base] + self.n_stages, delta_mm[base])

    def _feed(self, group: NDArray[np.int64], value: NDArray[np.float64]) -> None:
        """One window's samples: keep the candidates, then count or collect them."""
        if group.size == 0:
            return
        if self.levels:
            member = ~self.resolved[group] if self.resolved.any() else np.ones(group.size, bool)
            for lo, inv, first, last in self.levels:
                index = self._bin(value, group, lo, inv)
                member &= (index >= first[group]) & (index <= last[group])
            group, value = group[member], value[member]
        if self.collecting.any():
            collect = self.collecting[group]
            if collect.any():
                self._collected.append((group[collect], value[collect]))
                group, value = group[~collect], value[~collect]
        if group.size:
            cell = group * self.bins + self._bin(value, group, self._lo, self._inv)
            if cell.size > self._hist.size // 8:
                self._hist += np.bincount(cell, minlength=self._hist.size)
            else:
                np.add.at(self._hist, cell, 1)
            group_min_max(group, value, self._min, self._max)

    def _bin(
        self,
        value: NDArray[np.float64],
        group: NDArray[np.int64],
        lo: NDArray[np.float64],
        inv: NDArray[np.float64],
    ) -> NDArray[np.int64]:
        raw = np.floor((value - lo[group]) * inv[group])
        return np.clip(raw, 0, self.bins - 1).astype(np.int64)

    def end_pass(self) -> None:
        """Narrow each unresolved window to the bins holding its middle rank(s)."""
        self._finish_collected()
        hist = self._hist.reshape(self.count.size, self.bins)
        first_pass = self.count < 0
        self.count = np.where(first_pass, hist.sum(axis=1), self.count)
        active = ~self.resolved & ~self.collecting
        n = self.count
        rank_lo = np.maximum((n - 1) // 2, 0) - self.below  # ranks within the candidates
        rank_hi = n // 2 - self.below
        cumulative = np.cumsum(hist, axis=1)
        first = np.zeros(n.size, dtype=np.int64)  # a level passes every bin of other windows
        last = np.full(n.size, self.bins - 1, dtype=np.int64)
        for g in np.flatnonzero(active):  # one step per window, not per sample
            if n[g] == 0:
                self.resolved[g] = True
                continue
            if self._min[g] == self._max[g]:  # every candidate is the same reading
                self.value[g] = self._min[g]
                self.resolved[g] = True
                continue
            first[g] = int(np.searchsorted(cumulative[g], rank_lo[g], side="right"))
            last[g] = int(np.searchsorted(cumulative[g], rank_hi[g], side="right"))
            before = int(cumulative[g, first[g] - 1]) if first[g] > 0 else 0
            self.below[g] += before
            self.candidates[g] = int(cumulative[g, last[g]]) - before
        lo_next = self._lo + first / np.where(self._inv > 0, self._inv, 1.0)
        width = (last - first + 1).astype(np.float64)
        inv_next = self._inv * self.bins / width
        self.levels.append((self._lo.copy(), self._inv.copy(), first.copy(), last.copy()))
        self._lo, self._inv = np.where(active, lo_next, self._lo), np.where(active, inv_next, 0.0)
        small = active & ~self.resolved & (self.candidates <= self.collect_limit)
        if len(self.levels) >= MAX_LEVELS:
            small = active & ~self.resolved
        self.collecting |= small
        self._start_pass()

    def _finish_collected(self) -> None:
        if not self._collected:
            return
        group = np.concatenate([g for g, _ in self._collected])
        value = np.concatenate([v for _, v in self._collected])
        order = np.lexsort((value, group))
        group, value = group[order], value[order]
        starts = np.searchsorted(group, np.arange(self.count.size), side="left")
        n = self.count
        for g in np.flatnonzero(self.collecting & ~self.resolved):
            lo = (n[g] - 1) // 2 - self.below[g]
            hi = n[g] // 2 - self.below[g]
            self.value[g] = (value[starts[g] + lo], value[starts[g] + hi])
            self.resolved[g] = True

    def result(self) -> WindowMedians:
        """The middle readings per window (call once :attr:`done`)."""
        if not self.done:
            raise RuntimeError("median selection has passes left")
        n_sensors = self.n_sensors
        values = self.value.reshape(n_sensors, self.n_windows, 2)
        counts = np.maximum(self.count, 0).reshape(n_sensors, self.n_windows)
        return WindowMedians(
            settled_count=counts[:, : self.n_stages].copy(),
            settled_middle_mm=values[:, : self.n_stages].copy(),
            baseline_middle_mm=values[:, self.n_stages].copy(),
        )


def median_of_middle(middle: NDArray[np.float64]) -> float:
    """The median from a window's two middle values, as numpy.median computes it (their mean)."""
    if not np.all(np.isfinite(middle)):
        return math.nan
    return float(np.median(middle))


class Decimation:
    """The report's series: every sample of a sensor while it has ≤ 2·buckets of them; beyond,
    per time bucket of [t0, t1] the samples with the smallest and the largest reading (first of
    equals; samples outside the span fall in the edge buckets with their own times)."""

    def __init__(self, n_sensors: int, t0_s: float, t1_s: float, buckets: int) -> None:
        self.buckets = buckets
        self.t0 = float(t0_s)
        span = float(t1_s) - float(t0_s)
        self.scale = buckets / span if span > 0 else 0.0
        self.kept_count = np.zeros(n_sensors, dtype=np.int64)
        self.bucketed = np.zeros(n_sensors, dtype=bool)
        n = n_sensors * buckets
        self.min_mm = np.full(n, np.inf)
        self.max_mm = np.full(n, -np.inf)
        self.min_time_s = np.full(n, np.nan)
        self.max_time_s = np.full(n, np.nan)
        self._kept: list[tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]] = []

    def update(
        self, code: NDArray[np.int64], time_s: NDArray[np.float64], delta_mm: NDArray[np.float64]
    ) -> None:
        """Feed one batch of valid samples (in stream order)."""
        counts = np.bincount(code, minlength=self.kept_count.size)
        over = np.flatnonzero(~self.bucketed & (self.kept_count + counts > 2 * self.buckets))
        if over.size:  # these sensors have too many samples to keep: bucket them from now on
            self._to_buckets(over)
        full = ~self.bucketed[code]
        if np.any(full):
            self._kept.append((code[full], time_s[full], delta_mm[full]))
            self.kept_count += np.where(self.bucketed, 0, counts)
        bucketed = ~full
        if np.any(bucketed):
            self._bucket(code[bucketed], time_s[bucketed], delta_mm[bucketed])

    def _to_buckets(self, sensors: NDArray[np.int64]) -> None:
        """Sensors past 2·buckets samples: their kept samples go into the buckets."""
        self.bucketed[sensors] = True
        kept, self._kept = self._kept, []
        for c, t, v in kept:
            move = np.isin(c, sensors)
            if np.any(move):
                self._bucket(c[move], t[move], v[move])
            if not np.all(move):
                self._kept.append((c[~move], t[~move], v[~move]))

    def _bucket(
        self, code: NDArray[np.int64], time_s: NDArray[np.float64], delta_mm: NDArray[np.float64]
    ) -> None:
        bucket = np.clip(np.floor((time_s - self.t0) * self.scale), 0, self.buckets - 1)
        cell = code * self.buckets + bucket.astype(np.int64)
        order, starts = grouped(cell)
        if order is not None:
            cell, time_s, delta_mm = cell[order], time_s[order], delta_mm[order]
        run = np.repeat(np.arange(starts.size), np.diff(np.append(starts, cell.size)))
        run_cell = cell[starts]
        for extreme, ufunc, when in (
            (self.min_mm, np.minimum, self.min_time_s),
            (self.max_mm, np.maximum, self.max_time_s),
        ):
            best = ufunc.reduceat(delta_mm, starts)  # per run
            hits = np.flatnonzero(delta_mm == best[run])
            first = hits[np.concatenate([[True], run[hits][1:] != run[hits][:-1]])]
            best_time = time_s[first]  # the first sample of the run with its extreme
            cells, at = np.unique(run_cell, return_index=True)  # runs of one cell: first wins
            if cells.size != run_cell.size:
                merged = np.full(extreme.size, np.inf if ufunc is np.minimum else -np.inf)
                ufunc.at(merged, run_cell, best)
                winner = np.flatnonzero(best == merged[run_cell])
                cells, at = np.unique(run_cell[winner], return_index=True)
                at = winner[at]
            value, stamp = best[at], best_time[at]
            better = (ufunc(value, extreme[cells]) == value) & (value != extreme[cells])
            extreme[cells[better]] = value[better]
            when[cells[better]] = stamp[better]

    def series(self, code: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(time [s], δ [mm]) of one sensor's decimated series, in stream (time) order."""
        if not self.bucketed[code]:
            kept = [(t[c == code], v[c == code]) for c, t, v in self._kept]
            if not kept:
                return np.empty(0), np.empty(0)
            return np.concatenate([t for t, _ in kept]), np.concatenate([v for _, v in kept])
        cells = slice(code * self.buckets, (code + 1) * self.buckets)
        time_s = np.concatenate([self.min_time_s[cells], self.max_time_s[cells]])
        delta = np.concatenate([self.min_mm[cells], self.max_mm[cells]])
        keep = np.isfinite(time_s)
        time_s, delta = time_s[keep], delta[keep]
        order = np.lexsort((delta, time_s))
        time_s, delta = time_s[order], delta[order]
        unique = np.ones(time_s.size, dtype=bool)
        unique[1:] = (time_s[1:] != time_s[:-1]) | (delta[1:] != delta[:-1])
        return time_s[unique], delta[unique]


#: A stage holding fewer than this share of the samples its sensor's mean sampling step predicts
#: is reported as losing samples (a cut file, a gap in the acquisition).
MIN_EXPECTED_FRACTION = 0.5


def coverage_warnings(scan: ScanStatistics, sensors: Sequence[str], source: str) -> list[str]:
    """What the stream lost per sensor and stage, in words (empty when nothing was lost).

    Per sensor: samples before the first stage or after the last (between stages is usual: the
    transitions); per stage, ``n_samples`` against the expected
    count, the stage's duration over the sensor's mean sampling step
    ``(t_last − t_first) / (n − 1)`` over the whole stream, when it is below
    :data:`MIN_EXPECTED_FRACTION` of it.

    Parameters
    ----------
    scan : ScanStatistics
        The ingest pass's counts (stages must be given).
    sensors : sequence of str, (n_sensors,)
        Sensor ids in the order of the scan's codes.
    source : str
        The stream's file(s), named in the sentences.
    """
    out: list[str] = []
    if not scan.stages:
        return out
    durations = np.array([s.end_s - s.start_s for s in scan.stages])
    span = (scan.stages[0].start_s, scan.stages[-1].end_s)
    for k, sid in enumerate(sensors):
        n = int(scan.count[k])
        if n == 0:
            continue
        beyond = int(scan.before_count[k] + scan.after_count[k])
        first, last = float(scan.time_min_s[k]), float(scan.time_max_s[k])
        if beyond:
            out.append(
                f"monitoring: sensor {sid}: {beyond} of {n} samples lie before or after every "
                f"stage of monitoring/stages.csv ({int(scan.before_count[k])} before, "
                f"{int(scan.after_count[k])} after; samples from {first:g} s to {last:g} s, "
                f"stages from {span[0]:g} s to {span[1]:g} s; {source}): they are not used"
            )
        if n < 2 or not last > first:
            continue
        step_s = (last - first) / (n - 1)
        expected = durations / step_s
        for stage, got, wanted in zip(scan.stages, scan.stage_count[k], expected, strict=True):
            if got < MIN_EXPECTED_FRACTION * wanted:
                out.append(
                    f"monitoring: sensor {sid}, stage {stage.name}: {int(got)} samples, about "
                    f"{wanted:.0f} expected (one every {step_s:.3g} s over "
                    f"{stage.end_s - stage.start_s:g} s; "
                    f"{source}): samples are missing"
                )
    return out
