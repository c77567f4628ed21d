"""Known-truth tests of stream → displacement conversion and stage summaries (method.md §6)."""

import math
import subprocess
import sys

import numpy as np
import pytest
from numpy.typing import NDArray

from pipelines.monitoring import Stage, displacements_um, summarise_monitoring

ATOL_D_AFTER_UM = 0.5  # D (Aft.) per component vs the known settled offset, with 2 µm vibration
ATOL_EXACT_UM = 1e-9  # quantities that are the same arithmetic done independently

RATE_HZ = 10.0
DELTA_REF_TRUE_MM = 1.85
DIRECTION_WCS = np.array([0.3, -0.4, 0.5]) / np.linalg.norm([0.3, -0.4, 0.5])
STAGES = (
    Stage("Prewrite", 0.0, 100.0),
    Stage("Drilling", 100.0, 250.0),
    Stage("Riveting", 250.0, 400.0),
    Stage("Release", 400.0, 500.0),
)
SETTLED_OFFSET_UM = np.array([0.0, -12.0, 25.0, 6.0])  # level each stage settles at [µm]


def synthetic_stream(
    rng: np.random.Generator,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Each stage ramps from the previous level to its own over its first 40 %, then holds;
    vibration: 2 µm at 3.7 Hz plus 0.5 µm white noise."""
    time_s = np.arange(int(500.0 * RATE_HZ) + 1) / RATE_HZ  # 0 … 500 s inclusive, exact grid
    level_um = np.zeros_like(time_s)
    previous = 0.0
    for stage, target in zip(STAGES, SETTLED_OFFSET_UM, strict=True):  # per stage, vectorised
        inside = (time_s >= stage.start_s) & (time_s <= stage.end_s)
        ramp_s = 0.4 * (stage.end_s - stage.start_s)
        progress = np.clip((time_s[inside] - stage.start_s) / ramp_s, 0.0, 1.0)
        level_um[inside] = previous + (target - previous) * progress
        previous = target
    vibration_um = 2.0 * np.sin(2 * np.pi * 3.7 * time_s) + rng.normal(0.0, 0.5, time_s.size)
    return time_s, DELTA_REF_TRUE_MM + (level_um + vibration_um) / 1000.0


def reference_summary(
    time_s: NDArray[np.float64],
    delta_mm: NDArray[np.float64],
    stages: tuple[Stage, ...],
    baseline: int,
    fraction: float,
) -> list[tuple[int, float, float, float]]:
    """Independent computation with boolean masks: (n, d_min, d_max, offset_after) per stage."""
    last = len(stages) - 1

    def mask(stage: Stage, start: float, k: int) -> NDArray[np.bool_]:
        upper = time_s <= stage.end_s if k == last else time_s < stage.end_s
        return (time_s >= start) & upper

    ref = np.median(delta_mm[mask(stages[baseline], stages[baseline].start_s, baseline)])
    rows: list[tuple[int, float, float, float]] = []
    for k, stage in enumerate(stages):
        offsets = 1000.0 * (delta_mm[mask(stage, stage.start_s, k)] - ref)
        settled_start = stage.end_s - fraction * (stage.end_s - stage.start_s)
        settled = 1000.0 * (delta_mm[mask(stage, settled_start, k)] - ref)
        rows.append(
            (offsets.size, float(offsets.min()), float(offsets.max()), float(np.median(settled)))
        )
    return rows


def test_settled_offsets_recovered_despite_vibration() -> None:
    rng = np.random.default_rng(21)
    time_s, delta_mm = synthetic_stream(rng)
    result = summarise_monitoring(time_s, delta_mm, STAGES, DIRECTION_WCS)
    assert result.baseline_stage == "Prewrite"
    assert result.delta_ref_mm == pytest.approx(DELTA_REF_TRUE_MM, abs=ATOL_D_AFTER_UM / 1000.0)
    assert [s.stage.name for s in result.stages] == [s.name for s in STAGES]
    for summary, offset_um in zip(result.stages, SETTLED_OFFSET_UM, strict=True):
        np.testing.assert_allclose(
            summary.displacement_um, offset_um * DIRECTION_WCS, atol=ATOL_D_AFTER_UM
        )
        assert summary.offset_after_um == pytest.approx(offset_um, abs=ATOL_D_AFTER_UM)
    # During Riveting the offset ramps from −12 to +25 µm and vibrates by ±2 µm (+ noise).
    riveting = result.stages[2]
    assert -16.0 < riveting.d_min_um < -13.0
    assert 27.0 < riveting.d_max_um < 30.0


def test_stage_ranges_equal_an_independent_computation() -> None:
    rng = np.random.default_rng(22)
    time_s, delta_mm = synthetic_stream(rng)
    for baseline, fraction in ((0, 0.25), (3, 0.1), (1, 1.0)):
        result = summarise_monitoring(
            time_s,
            delta_mm,
            STAGES,
            DIRECTION_WCS,
            baseline_stage=STAGES[baseline].name,
            settled_fraction=fraction,
        )
        reference = reference_summary(time_s, delta_mm, STAGES, baseline, fraction)
        for summary, (n, d_min, d_max, after) in zip(result.stages, reference, strict=True):
            assert summary.n_samples == n
            assert summary.d_min_um == pytest.approx(d_min, abs=ATOL_EXACT_UM)
            assert summary.d_max_um == pytest.approx(d_max, abs=ATOL_EXACT_UM)
            assert summary.offset_after_um == pytest.approx(after, abs=ATOL_EXACT_UM)
    # 10 Hz over [0, 100) is 1000 samples; the last stage [400, 500] includes its end: 1001.
    assert [s.n_samples for s in result.stages] == [1000, 1500, 1500, 1001]


def test_boundaries_half_open_and_last_stage_closed() -> None:
    time_s = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0])
    delta_mm = np.array([1.0, 1.002, 1.004, 1.001, 1.003, 1.010])
    stages = (Stage("A", 0.0, 2.0), Stage("B", 2.0, 4.0))
    result = summarise_monitoring(time_s, delta_mm, stages, [0.0, 0.0, 1.0], settled_fraction=0.5)
    a, b = result.stages
    assert result.delta_ref_mm == pytest.approx(1.001)  # median of 1.000, 1.002
    assert (a.n_samples, b.n_samples) == (2, 3)  # t = 2 goes to B; t = 4 closes B; t = 5 is out
    assert a.d_min_um == pytest.approx(-1.0) and a.d_max_um == pytest.approx(1.0)
    assert b.d_min_um == pytest.approx(0.0) and b.d_max_um == pytest.approx(3.0)
    assert a.offset_after_um == pytest.approx(1.0)  # settled window [1, 2): the 1.002 sample
    assert b.offset_after_um == pytest.approx(1.0)  # settled window [3, 4]: 1.001, 1.003
    assert b.n_settled == 2
    np.testing.assert_allclose(b.displacement_um, [0.0, 0.0, 1.0], atol=1e-9)
    assert not b.displacement_um.flags.writeable


def test_unsorted_stream_is_sorted_first() -> None:
    rng = np.random.default_rng(23)
    time_s, delta_mm = synthetic_stream(rng)
    order = rng.permutation(time_s.size)
    shuffled = summarise_monitoring(time_s[order], delta_mm[order], STAGES, DIRECTION_WCS)
    plain = summarise_monitoring(time_s, delta_mm, STAGES, DIRECTION_WCS)
    assert shuffled.delta_ref_mm == plain.delta_ref_mm
    for x, y in zip(shuffled.stages, plain.stages, strict=True):
        assert (x.n_samples, x.d_min_um, x.d_max_um) == (y.n_samples, y.d_min_um, y.d_max_um)
        assert x.offset_after_um == y.offset_after_um
        np.testing.assert_array_equal(x.displacement_um, y.displacement_um)


def test_baseline_selection_and_unknown_name() -> None:
    rng = np.random.default_rng(24)
    time_s, delta_mm = synthetic_stream(rng)
    result = summarise_monitoring(time_s, delta_mm, STAGES, DIRECTION_WCS, baseline_stage="Release")
    assert result.baseline_stage == "Release"
    # δ_ref is the median of the whole Release stage (its ramp down from 25 µm included).
    release = (time_s >= 400.0) & (time_s <= 500.0)
    assert result.delta_ref_mm == float(np.median(delta_mm[release]))
    ref_level_um = 1000.0 * (result.delta_ref_mm - DELTA_REF_TRUE_MM)
    assert 6.0 < ref_level_um < 10.0
    # Settled levels are now relative to that reference.
    for summary, offset_um in zip(result.stages, SETTLED_OFFSET_UM, strict=True):
        assert summary.offset_after_um == pytest.approx(
            offset_um - ref_level_um, abs=ATOL_D_AFTER_UM
        )
    with pytest.raises(
        ValueError,
        match=r"baseline stage 'Sealing' is not a stage; known stages: "
        r"\['Prewrite', 'Drilling', 'Riveting', 'Release'\]",
    ):
        summarise_monitoring(time_s, delta_mm, STAGES, DIRECTION_WCS, baseline_stage="Sealing")


def test_empty_stage_gives_nan_not_a_crash() -> None:
    time_s = np.linspace(0.0, 10.0, 101)
    delta_mm = np.full(101, 2.0)
    stages = (Stage("A", 0.0, 10.0), Stage("Gap", 20.0, 30.0))
    result = summarise_monitoring(time_s, delta_mm, stages, [1.0, 0.0, 0.0])
    gap = result.stages[1]
    assert gap.n_samples == 0 and gap.n_settled == 0
    assert math.isnan(gap.d_min_um) and math.isnan(gap.d_max_um)
    assert math.isnan(gap.offset_after_um)
    assert gap.displacement_um.shape == (3,) and np.all(np.isnan(gap.displacement_um))
    with pytest.raises(ValueError, match="baseline stage 'Gap' has no samples: δ_ref is undefined"):
        summarise_monitoring(time_s, delta_mm, stages, [1.0, 0.0, 0.0], baseline_stage="Gap")


def test_samples_but_none_in_the_settled_window() -> None:
    time_s = np.array([0.0, 1.0, 2.0, 3.0])
    stages = (Stage("A", 0.0, 4.0), Stage("B", 4.0, 100.0))
    result = summarise_monitoring(np.append(time_s, 4.5), np.full(5, 1.0), stages, [0.0, 1.0, 0.0])
    b = result.stages[1]
    assert b.n_samples == 1 and b.d_min_um == 0.0
    assert b.n_settled == 0 and math.isnan(b.offset_after_um)


@pytest.mark.parametrize(
    ("stages", "message"),
    [
        (
            (Stage("A", 0.0, 10.0), Stage("B", 8.0, 20.0)),
            r"stages 'A' and 'B' overlap: 'B' starts at 8 s before 'A' ends at 10 s",
        ),
        (
            (Stage("A", 10.0, 20.0), Stage("B", 0.0, 5.0)),
            r"stages are not in time order: 'B' \(starts 0 s\) comes after 'A' \(starts 10 s\)",
        ),
        ((Stage("A", 5.0, 5.0),), r"stage 'A': start_s 5 s must be before end_s 5 s"),
        ((Stage("A", 0.0, 1.0), Stage("A", 1.0, 2.0)), r"unique, got duplicates \['A'\]"),
        ((), "at least one stage is needed, got none"),
        ((Stage("A", 0.0, math.inf),), r"stage 'A': start_s and end_s must be finite"),
    ],
)
def test_bad_stages_are_refused(stages: tuple[Stage, ...], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        summarise_monitoring([0.0, 1.0], [1.0, 1.0], stages, [1.0, 0.0, 0.0])


def test_bad_stream_direction_and_fraction() -> None:
    stages = (Stage("A", 0.0, 10.0),)
    with pytest.raises(ValueError, match=r"delta_mm must be finite, got np.float64\(nan\)|nan"):
        summarise_monitoring([0.0, 1.0], [1.0, math.nan], stages, [1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"same length, got \(2,\) and \(3,\)"):
        summarise_monitoring([0.0, 1.0], [1.0, 1.0, 1.0], stages, [1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="direction must be a unit vector, got norm 2"):
        summarise_monitoring([0.0, 1.0], [1.0, 1.0], stages, [2.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"settled_fraction must be in \(0, 1\], got 0.0"):
        summarise_monitoring([0.0, 1.0], [1.0, 1.0], stages, [1.0, 0.0, 0.0], settled_fraction=0.0)


def test_displacements_equal_the_component_formula() -> None:
    rng = np.random.default_rng(25)
    delta_mm = 2.0 + rng.normal(0, 0.01, 50)
    d_um = displacements_um(delta_mm, 2.0, DIRECTION_WCS)
    assert d_um.shape == (50, 3)
    for axis in range(3):
        expected = (delta_mm - 2.0) * 1000.0 * DIRECTION_WCS[axis]
        np.testing.assert_allclose(d_um[:, axis], expected, atol=ATOL_EXACT_UM)
    np.testing.assert_allclose(
        np.linalg.norm(d_um, axis=1), np.abs(delta_mm - 2.0) * 1000.0, atol=ATOL_EXACT_UM
    )
    assert np.all(displacements_um(np.full(5, 3.3), 3.3, DIRECTION_WCS) == 0.0)


def test_import_does_not_load_polars_or_prefect() -> None:
    code = (
        "import sys, pipelines.monitoring; "
        "print(sorted(m for m in ('polars', 'prefect') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
