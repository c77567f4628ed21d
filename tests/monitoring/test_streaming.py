"""Stage statistics read in passes equal the in-memory summary exactly (pipelines.monitoring)."""

import numpy as np
import pytest

from pipelines.monitoring import MonitoringResult, Stage, summarise_monitoring, summarise_statistics
from pipelines.monitoring.streaming import Decimation, MedianSelection, ScanStatistics

STAGES = (Stage("base", 0.0, 10.0), Stage("press", 10.0, 20.0), Stage("rest", 25.0, 30.0))
DIRECTION = np.array([0.0, 0.6, -0.8])


def streamed(
    code: np.ndarray,
    time_s: np.ndarray,
    delta: np.ndarray,
    n_sensors: int,
    batch: int,
    fraction: float = 0.25,
    baseline: int = 0,
) -> tuple[ScanStatistics, MedianSelection, int]:
    scan = ScanStatistics(n_sensors, STAGES)
    for lo in range(0, code.size, batch):
        scan.update(code[lo : lo + batch], time_s[lo : lo + batch], delta[lo : lo + batch])
    low, high = np.full(n_sensors, 0.5), np.full(n_sensors, 3.5)  # the sensors' ranges [mm]
    selection = MedianSelection(STAGES, baseline, fraction, low, high)
    passes = 0
    while not selection.done:
        for lo in range(0, code.size, batch):
            selection.update(code[lo : lo + batch], time_s[lo : lo + batch], delta[lo : lo + batch])
        selection.end_pass()
        passes += 1
    return scan, selection, passes


def summary(
    scan: ScanStatistics, selection: MedianSelection, sensor: int, fraction: float
) -> MonitoringResult:
    medians = selection.result()
    return summarise_statistics(
        STAGES,
        DIRECTION,
        n_samples=scan.stage_count[sensor],
        d_min_mm=scan.stage_min_mm[sensor],
        d_max_mm=scan.stage_max_mm[sensor],
        settled_count=medians.settled_count[sensor],
        settled_middle_mm=medians.settled_middle_mm[sensor],
        baseline_middle_mm=medians.baseline_middle_mm[sensor],
        settled_fraction=fraction,
    )


def assert_same(got: MonitoringResult, expected: MonitoringResult) -> None:
    """Every figure equal (NaN equal to NaN), not merely close."""
    assert got.delta_ref_mm == expected.delta_ref_mm
    for a, b in zip(got.stages, expected.stages, strict=True):
        assert (a.n_samples, a.n_settled) == (b.n_samples, b.n_settled)
        np.testing.assert_array_equal(
            [a.d_min_um, a.d_max_um, a.offset_after_um], [b.d_min_um, b.d_max_um, b.offset_after_um]
        )
        np.testing.assert_array_equal(a.displacement_um, b.displacement_um)


@pytest.mark.parametrize("quantum_mm", [0.0, 1e-4])
@pytest.mark.parametrize("fraction", [0.25, 0.4, 1.0])
def test_passes_equal_the_in_memory_summary_bit_for_bit(quantum_mm: float, fraction: float) -> None:
    """Random streams (continuous, and ADC-quantised with many ties), odd and even windows,
    interleaved sensors, small batches: every figure equals summarise_monitoring's exactly."""
    rng = np.random.default_rng(7)
    n_sensors = 3
    parts = []
    for sensor, n in enumerate((4001, 3000, 257)):
        time_s = np.sort(rng.uniform(-1.0, 31.0, n))
        delta = 2.0 + 0.01 * np.sin(time_s) + rng.normal(0, 2e-4, n)
        if quantum_mm:
            delta = np.round(delta / quantum_mm) * quantum_mm
        parts.append((np.full(n, sensor), time_s, delta))
    code = np.concatenate([p[0] for p in parts])
    time_s = np.concatenate([p[1] for p in parts])
    delta = np.concatenate([p[2] for p in parts])
    order = np.argsort(time_s, kind="stable")  # sensors interleaved as a DAQ writes them
    scan, selection, passes = streamed(
        code[order], time_s[order], delta[order], n_sensors, 500, fraction
    )
    assert passes <= 3
    for sensor, (_, t, d) in enumerate(parts):
        expected = summarise_monitoring(t, d, STAGES, DIRECTION, settled_fraction=fraction)
        assert_same(summary(scan, selection, sensor, fraction), expected)


def test_constant_and_tiny_windows() -> None:
    """A constant reading and one-sample windows resolve (no division by a zero span)."""
    time_s = np.array([1.0, 9.5, 12.0, 19.0, 26.0, 29.0])
    delta = np.array([1.5, 1.5, 1.7, 1.7, 1.6, 1.8])
    scan, selection, _ = streamed(np.zeros(6, dtype=np.int64), time_s, delta, 1, 2)
    got = summary(scan, selection, 0, 0.25)
    expected = summarise_monitoring(time_s, delta, STAGES, DIRECTION)
    assert_same(got, expected)


def test_baseline_without_samples_is_refused_as_in_memory() -> None:
    time_s, delta = np.array([12.0, 13.0]), np.array([1.0, 1.1])
    scan, selection, _ = streamed(np.zeros(2, dtype=np.int64), time_s, delta, 1, 10)
    with pytest.raises(ValueError, match="baseline stage 'base' has no samples"):
        summary(scan, selection, 0, 0.25)


def test_decimation_keeps_short_series_and_each_buckets_extremes() -> None:
    rng = np.random.default_rng(3)
    short_t, long_t = np.arange(50.0), np.linspace(0.0, 30.0, 10_000)
    long_d = rng.normal(2.0, 0.01, long_t.size)
    code = np.concatenate([np.zeros(50, dtype=np.int64), np.ones(long_t.size, dtype=np.int64)])
    time_s, delta = np.concatenate([short_t, long_t]), np.concatenate([short_t * 0.01, long_d])
    decimation = Decimation(2, 0.0, 30.0, buckets=100)
    for lo in range(0, code.size, 777):
        decimation.update(code[lo : lo + 777], time_s[lo : lo + 777], delta[lo : lo + 777])
    t0, d0 = decimation.series(0)
    np.testing.assert_array_equal(t0, short_t)
    np.testing.assert_array_equal(d0, short_t * 0.01)
    t1, d1 = decimation.series(1)
    assert t1.size <= 200 and np.all(np.diff(t1) > 0)
    assert d1.min() == long_d.min() and d1.max() == long_d.max()
    bucket = np.minimum((long_t / 30.0 * 100).astype(int), 99)
    for b in (0, 42, 99):
        inside = (t1 >= long_t[bucket == b][0]) & (t1 <= long_t[bucket == b][-1])
        assert set(d1[inside]) == {long_d[bucket == b].min(), long_d[bucket == b].max()}
