"""Drift logic on synthetic parameters with known shifts (no files)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipelines.nightly.drift import (
    ParameterSet,
    angle_deg,
    compare,
    noise_factor,
    pool_repeatability,
    reference_u,
    unit,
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


# --- the test against the combined uncertainty of the two results (issue 8 part 8) -----------

U_UM = 2.0  # u of each night's mean O per axis [µm]
U_T_DEG = 0.01  # u of each night's mean t [deg]


def _u_run(o_um: tuple[float, float, float], *, tilt_deg: float = 0.0, u_um: float = U_UM,
           u_t_deg: float = U_T_DEG, sd_um: float = 2.0) -> ParameterSet:  # fmt: skip
    run = _run(o_um, tilt_deg=tilt_deg, sd_um=sd_um)
    return dataclasses.replace(
        run, u_origin_um=np.full(3, u_um, dtype=np.float64), u_direction_deg=u_t_deg
    )


def test_a_shift_along_one_axis_beyond_k_u_is_flagged_that_the_norm_threshold_misses() -> None:
    # O_z moves by 10 µm: the repeatability threshold on |ΔO| is 3 × 1 × √3 × 2 µm = 10.39 µm,
    # which 10 µm does not exceed; the u test's limit on z alone is 3 × √(2² + 2²) = 8.49 µm.
    tonight = _u_run((0, 0, 10.0))
    (previous, _), _ = compare(tonight, [_u_run((0, 0, 0))], NightlySettings())
    assert previous.threshold_o_um == pytest.approx(3 * 2.0 * np.sqrt(3))
    assert not previous.flagged_repeatability
    np.testing.assert_allclose(previous.u_shift_o_xyz_um, [U_UM * np.sqrt(2)] * 3)
    assert previous.ratio_u == pytest.approx(10.0 / (U_UM * np.sqrt(2)))
    assert previous.flagged_u and previous.flagged
    assert previous.flag_reason == "uncertainty"
    assert previous.u_test == "applied" and previous.k == 3.0


def test_a_shift_of_half_the_combined_u_is_not_flagged() -> None:
    u_shift_um = U_UM * np.sqrt(2)
    tonight = _u_run((0.5 * u_shift_um, 0.5 * u_shift_um, 0.5 * u_shift_um))
    (previous, _), _ = compare(tonight, [_u_run((0, 0, 0))], NightlySettings())
    assert previous.ratio_u == pytest.approx(0.5)
    assert not previous.flagged_u and not previous.flagged and previous.flag_reason == ""


def test_a_tilt_beyond_k_u_t_is_flagged_by_both_tests() -> None:
    # 0.1° > 0.07° floor, and > 3 × √(0.01² + 0.01²) = 0.042°
    (previous, median), _ = compare(
        _u_run((0, 0, 0), tilt_deg=0.1), [_u_run((0, 0, 0))] * 3, NightlySettings()
    )
    assert previous.u_shift_t_deg == pytest.approx(U_T_DEG * np.sqrt(2))
    assert previous.flag_reason == "repeatability+uncertainty"
    # the median of 3 runs: u_ref² = (π/2) · u² / 3
    assert median.u_shift_t_deg == pytest.approx(U_T_DEG * np.sqrt(1 + np.pi / 6))
    np.testing.assert_allclose(median.u_shift_o_xyz_um, [U_UM * np.sqrt(1 + np.pi / 6)] * 3)


def test_median_reference_u_follows_the_stated_rule() -> None:
    assert reference_u([_u_run((0, 0, 0), u_um=3.0)], median=False)[0] == pytest.approx([3.0] * 3)
    # two runs: the median is their mean, u² = mean(u²) / 2
    two = [_u_run((0, 0, 0), u_um=1.0), _u_run((0, 0, 0), u_um=3.0)]
    np.testing.assert_allclose(reference_u(two, median=True)[0], [np.sqrt(5.0 / 2.0)] * 3)
    five = [_u_run((0, 0, 0), u_um=2.0) for _ in range(5)]
    u_o, u_t = reference_u(five, median=True)
    np.testing.assert_allclose(u_o, [2.0 * np.sqrt(np.pi / 10.0)] * 3)
    assert u_t == pytest.approx(U_T_DEG * np.sqrt(np.pi / 10.0))


def test_without_u_the_test_does_not_apply_and_says_why() -> None:
    old = _run((0, 0, 0))  # a history row recorded before u existed: NaN
    (previous, median), _ = compare(_u_run((0, 0, 50.0)), [old, old], NightlySettings())
    for d in (previous, median):
        assert d.u_test == "not applied: no u in the reference"
        assert not d.flagged_u and np.isnan(d.ratio_u) and np.all(np.isnan(d.u_shift_o_xyz_um))
        assert d.flagged_repeatability and d.flag_reason == "repeatability"  # 50 µm > 10 µm
    (previous, _), _ = compare(_run((0, 0, 0)), [_u_run((0, 0, 0))], NightlySettings())
    assert previous.u_test == "not applied: no u in tonight's results"
    (previous, _), _ = compare(_u_run((0, 0, 0)), [], NightlySettings())
    assert previous.u_test == "not applied: no earlier run to compare with"


def test_false_flag_rate_of_the_u_test_on_noise_matches_the_normal_law() -> None:
    # Both nights scatter about the same truth with exactly their stated u: per comparison the
    # chance of a flag is 1 − (1 − p₁)³ · (1 − p_t), p₁ = P(|z| > 3) = 0.27 % per axis and
    # p_t = exp(−k²) = 0.012 % (t's angle is Rayleigh with RMS u_shift_t: P(> 3 RMS) = e^−9).
    rng = np.random.default_rng(2021)
    n = 4000
    flags = 0
    for _ in range(n):
        a = _u_run(tuple(rng.normal(0.0, U_UM, 3)), sd_um=50.0)
        b = _u_run(tuple(rng.normal(0.0, U_UM, 3)), sd_um=50.0)
        tilt = rng.normal(0.0, U_T_DEG / np.sqrt(2), 2)  # 2-D, RMS angle U_T_DEG
        b = dataclasses.replace(b, direction=unit(np.array([*np.radians(tilt), 1.0])))
        (previous, _), _ = compare(a, [b], NightlySettings())
        flags += previous.flagged_u
    p_axis = 0.0026998
    expected = 1.0 - (1.0 - p_axis) ** 3 * (1.0 - np.exp(-9.0))
    sigma = np.sqrt(expected * (1 - expected) / n)
    assert abs(flags / n - expected) < 4 * sigma, (flags / n, expected)


def test_default_drift_methods_are_every_method_of_the_pipeline() -> None:
    from pipelines.run.record import METHODS

    assert NightlySettings().drift_methods == METHODS
