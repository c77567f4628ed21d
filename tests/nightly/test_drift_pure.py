"""Drift logic on synthetic parameters with known shifts (no files)."""

from __future__ import annotations

import numpy as np
import pytest

from pipelines.nightly.drift import (
    ParameterSet,
    angle_deg,
    compare,
    noise_factor,
    pool_repeatability,
)
from pipelines.nightly.settings import NightlySettings

ATOL_UM = 1e-6  # 1 pm: exact arithmetic on synthetic numbers
T0 = np.array([0.0, 0.0, 1.0])


def _run(o_um: tuple[float, float, float], *, tilt_deg: float = 0.0, sd_um: float = 2.0,
         sd_t_deg: float = 0.01, repeats: int = 5) -> ParameterSet:  # fmt: skip
    tilt = np.radians(tilt_deg)
    direction = np.array([np.sin(tilt), 0.0, np.cos(tilt)])
    return ParameterSet(
        origin_mm=np.array([100.0, 200.0, 300.0]) + np.array(o_um) / 1000.0,
        direction=direction,
        sd_origin_um=np.array([sd_um, sd_um, sd_um]),
        sd_direction_deg=sd_t_deg,
        n_repeats=repeats,
    )


def test_shift_from_previous_and_median_with_known_values() -> None:
    history = [_run((0, 0, 0)), _run((1, 0, 0)), _run((2, 0, 0)), _run((100, 0, 0))]
    tonight = _run((30, 0, 0), tilt_deg=0.5)
    (previous, median), pooled = compare(tonight, history, NightlySettings(median_window=3))
    assert previous.reference == "previous" and previous.n_history == 1
    np.testing.assert_allclose(previous.shift_o_xyz_um, [-70.0, 0.0, 0.0], atol=ATOL_UM)
    assert previous.shift_o_um == pytest.approx(70.0, abs=ATOL_UM)
    # median of the last 3 (1, 2, 100 µm) is 2 µm: robust to the one outlier
    assert median.n_history == 3
    np.testing.assert_allclose(median.shift_o_xyz_um, [28.0, 0.0, 0.0], atol=ATOL_UM)
    assert median.shift_t_deg == pytest.approx(0.5, abs=1e-9)
    # pooled over tonight + 3 earlier runs, 4 dof each; equal SDs pool to themselves
    assert pooled.dof == 16 and pooled.n_runs == 4
    assert pooled.sd_origin_3d_um == pytest.approx(2.0 * np.sqrt(3))
    # threshold = max(10 µm floor, 3 × 1 × 3.46 µm) = 10.39 µm; t: max(0.07, 0.03) = 0.07°
    assert median.threshold_o_um == pytest.approx(3 * 2.0 * np.sqrt(3))
    assert median.threshold_t_deg == pytest.approx(0.07)
    assert previous.flagged and median.flagged


def test_repeat_level_scatter_is_not_flagged() -> None:
    rng = np.random.default_rng(7)
    history = [_run(tuple(rng.normal(0, 2.0, 3))) for _ in range(5)]
    tonight = _run(tuple(rng.normal(0, 2.0, 3)))
    (previous, median), _ = compare(tonight, history, NightlySettings())
    assert not previous.flagged and not median.flagged
    assert previous.shift_o_um < previous.threshold_o_um


def test_no_history_gives_nan_shifts_and_floors() -> None:
    (previous, median), pooled = compare(_run((0, 0, 0)), [], NightlySettings())
    for d in (previous, median):
        assert d.n_history == 0 and np.isnan(d.shift_o_um) and not d.flagged
        assert (d.threshold_o_um, d.threshold_t_deg) == (10.0, 0.07)
    assert pooled.dof == 4


def test_single_repeat_nights_use_floors_without_repeatability() -> None:
    runs = [_run((0, 0, 0), sd_um=np.nan, repeats=1), _run((12, 0, 0), sd_um=np.nan, repeats=1)]
    (previous, _), pooled = compare(runs[1], runs[:1], NightlySettings())
    assert pooled.dof == 0
    assert previous.threshold_o_um == 10.0 and previous.flagged  # 12 µm > 10 µm floor


def test_threshold_grows_with_pooled_repeatability_and_k() -> None:
    noisy = [_run((0, 0, 0), sd_um=20.0) for _ in range(3)]
    (previous, _), _ = compare(_run((50, 0, 0), sd_um=20.0), noisy, NightlySettings(drift_k=2.0))
    assert previous.threshold_o_um == pytest.approx(2.0 * 20.0 * np.sqrt(3))
    assert not previous.flagged  # 50 µm < 69.3 µm


def test_noise_factor_is_never_below_one() -> None:
    assert noise_factor(5, [5], median=False) == 1.0
    assert noise_factor(1, [1], median=False) == pytest.approx(np.sqrt(2.0))
    assert noise_factor(1, [1, 1, 1], median=True) == pytest.approx(np.sqrt(1 + np.pi / 6))


def test_pooling_weights_by_degrees_of_freedom() -> None:
    pooled = pool_repeatability([_run((0, 0, 0), sd_um=1.0, repeats=2),
                                 _run((0, 0, 0), sd_um=3.0, repeats=4)])  # fmt: skip
    expected = np.sqrt((1 * 1.0**2 + 3 * 3.0**2) / 4)
    np.testing.assert_allclose(pooled.sd_origin_um, [expected] * 3)
    assert pooled.dof == 4


def test_angle_is_accurate_for_tiny_angles() -> None:
    tiny = np.radians(1e-6)
    assert angle_deg(T0, np.array([np.sin(tiny), 0, np.cos(tiny)])) == pytest.approx(1e-6)
    with pytest.raises(ValueError, match="finite non-zero vector"):
        angle_deg(T0, np.zeros(3))


def test_settings_reject_bad_values() -> None:
    with pytest.raises(ValueError, match="median_window must be >= 1, got 0"):
        NightlySettings(median_window=0)
    with pytest.raises(ValueError, match="readiness must be 'settle' or 'marker'"):
        NightlySettings(readiness="later")  # type: ignore[arg-type]
