"""Known-truth tests of projection errors, box statistics, hold-out and repeatability (§7)."""

import math
import subprocess
import sys

import numpy as np
import pytest
from numpy.typing import NDArray

from pipelines.accuracy import (
    BoxStats,
    box_stats,
    holdout_errors_um,
    projection_errors_um,
    repeatability,
)
from pipelines.calibration import pose_planes
from pipelines.geometry.planes import Plane
from pipelines.simulation.forward import exact_readings_mm
from pipelines.simulation.poses import paper_pose_grid

ATOL_EXACT_UM = 1e-9  # same quantity computed two ways
ATOL_HOLDOUT_NOISE_FREE_UM = 1e-6  # hold-out errors on noise-free data (achieved ≈ 2e-12)
REL_TOL_NOISE_RMS = 0.10  # hold-out RMS vs the reading noise σ (525 samples: ±3 % 1σ)
ATOL_SD_DEG = 1e-12
ATOL_SD_UM = 1e-9

ORIGIN_TRUE_MM = np.array([4.0, -3.0, 2.6])
DIRECTION_TRUE = np.array([0.02, -0.015, -1.0]) / np.linalg.norm([0.02, -0.015, -1.0])
PLANE0 = Plane.from_coefficients([0.0, 0.0, 1.0], 0.0)  # z = 0 in CPCS at pose 0


def calibration_samples(
    noise_um: float, seed: int = 31
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The paper's 525-pose grid, exact readings plus Gaussian reading noise of σ = noise_um."""
    poses = paper_pose_grid()
    normals, offsets = pose_planes(PLANE0, poses[:, :3], poses[:, 3:])
    delta = exact_readings_mm(ORIGIN_TRUE_MM, DIRECTION_TRUE, normals, offsets)
    delta = delta + np.random.default_rng(seed).normal(0.0, noise_um / 1000.0, delta.size)
    return normals, offsets, delta


# ---------------------------------------------------------------- projection errors


def test_projection_errors_recover_known_distances() -> None:
    """Planes built so that P_i = O + δ_i t lies at a chosen signed distance s_i."""
    rng = np.random.default_rng(32)
    origin, direction = rng.normal(size=3) * 10.0, rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    delta = rng.uniform(0.5, 4.0, 40)
    normals = rng.normal(size=(40, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    distance_um = rng.uniform(-50.0, 50.0, 40)
    points = origin + delta[:, None] * direction
    offsets = -np.sum(normals * points, axis=1) + distance_um / 1000.0  # n·P + d = s
    errors = projection_errors_um(origin, direction, delta, normals, offsets)
    np.testing.assert_allclose(errors, distance_um, atol=1e-7)
    # Second route: distance along n from a point on the plane, p0 = −d n.
    on_plane = -offsets[:, None] * normals
    np.testing.assert_allclose(
        errors, 1000.0 * np.sum((points - on_plane) * normals, axis=1), atol=ATOL_EXACT_UM * 1e3
    )


def test_projection_errors_zero_for_exact_readings_and_shape_checks() -> None:
    normals, offsets, delta = calibration_samples(noise_um=0.0)
    errors = projection_errors_um(ORIGIN_TRUE_MM, DIRECTION_TRUE, delta, normals, offsets)
    np.testing.assert_allclose(errors, 0.0, atol=1e-9)
    with pytest.raises(ValueError, match=r"normals must have shape \(525, 3\) .* got \(524, 3\)"):
        projection_errors_um(ORIGIN_TRUE_MM, DIRECTION_TRUE, delta, normals[1:], offsets)
    with pytest.raises(ValueError, match=r"origin_mm must be 3 finite numbers, got \[1.0, 2.0\]"):
        projection_errors_um([1.0, 2.0], DIRECTION_TRUE, delta, normals, offsets)


# ---------------------------------------------------------------- box statistics


def test_box_stats_hand_computed_odd() -> None:
    # sorted −3, 1, 2, 4, 10; linear quantiles at positions 1, 2, 3 of 0…4
    stats = box_stats([4.0, -3.0, 10.0, 1.0, 2.0])
    assert (stats.n, stats.min_um, stats.q1_um, stats.median_um) == (5, -3.0, 1.0, 2.0)
    assert (stats.q3_um, stats.max_um) == (4.0, 10.0)
    assert stats.rms_um == pytest.approx(math.sqrt(26.0))  # (9 + 1 + 4 + 16 + 100) / 5 = 26
    assert isinstance(stats, BoxStats)


def test_box_stats_hand_computed_interpolated() -> None:
    # 0, 1, 2, 10: Q1 at position 0.75 → 0.75; median at 1.5 → 1.5; Q3 at 2.25 → 2 + 0.25·8 = 4
    stats = box_stats(np.array([10.0, 0.0, 2.0, 1.0]))
    assert (stats.q1_um, stats.median_um, stats.q3_um) == pytest.approx((0.75, 1.5, 4.0))
    assert stats.rms_um == pytest.approx(math.sqrt(105.0 / 4.0))
    assert (stats.n, stats.min_um, stats.max_um) == (4, 0.0, 10.0)


def test_box_stats_single_value_and_refusals() -> None:
    single = box_stats([-2.5])
    assert (single.min_um, single.q1_um, single.median_um, single.q3_um, single.max_um) == (
        -2.5,
        -2.5,
        -2.5,
        -2.5,
        -2.5,
    )
    assert single.rms_um == 2.5
    with pytest.raises(ValueError, match="box statistics need at least one error, got an empty"):
        box_stats([])
    with pytest.raises(
        ValueError, match=r"must be finite, got 1 non-finite of 3 \(first at index 1\)"
    ):
        box_stats([1.0, math.nan, 2.0])


# ---------------------------------------------------------------- hold-out


def test_holdout_noise_free_gives_zero_errors() -> None:
    normals, offsets, delta = calibration_samples(noise_um=0.0)
    for method in ("unweighted", "weighted"):
        errors = holdout_errors_um(normals, offsets, delta, method=method)
        assert errors.shape == delta.shape
        assert np.all(np.isfinite(errors))
        np.testing.assert_allclose(errors, 0.0, atol=ATOL_HOLDOUT_NOISE_FREE_UM)


def test_holdout_errors_have_the_size_of_the_reading_noise() -> None:
    noise_um = 2.0
    normals, offsets, delta = calibration_samples(noise_um=noise_um)
    errors = holdout_errors_um(normals, offsets, delta, method="unweighted", folds=5, seed=3)
    # e ≈ (n·t) × reading noise, |n·t| ≈ 0.9997 here; the fit adds ≈ √(1 + 5/420) − 1 ≈ 0.6 %.
    rms = box_stats(errors).rms_um
    assert rms == pytest.approx(noise_um, rel=REL_TOL_NOISE_RMS)
    assert abs(float(np.mean(errors))) < 4 * noise_um / math.sqrt(errors.size)


def test_holdout_keeps_the_original_sample_order() -> None:
    """A single reading 80 µm off shows up as a ≈ 80 µm error at its own index."""
    normals, offsets, delta = calibration_samples(noise_um=0.5)
    spoiled = 137
    delta = delta.copy()
    delta[spoiled] += 0.080
    errors = holdout_errors_um(normals, offsets, delta, method="unweighted", seed=1)
    assert int(np.argmax(np.abs(errors))) == spoiled
    # Moving δ by +80 µm moves P by 80 µm along t: e changes by 80 (n·t) µm ≈ −80 µm.
    assert errors[spoiled] == pytest.approx(-80.0, abs=5.0)


def test_holdout_seed_folds_and_range() -> None:
    normals, offsets, delta = calibration_samples(noise_um=1.0)
    a = holdout_errors_um(normals, offsets, delta, method="unweighted", seed=7)
    b = holdout_errors_um(normals, offsets, delta, method="unweighted", seed=7)
    c = holdout_errors_um(normals, offsets, delta, method="unweighted", seed=8)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c, atol=1e-6)
    low, high = np.quantile(delta, [0.05, 0.95])
    ranged = holdout_errors_um(
        normals, offsets, delta, method="weighted", folds=3, range_mm=(low, high)
    )
    outside = (delta < low) | (delta > high)
    assert np.all(np.isnan(ranged[outside]))
    assert np.all(np.isfinite(ranged[~outside]))
    with pytest.raises(ValueError, match="folds must be an integer ≥ 2, got 1"):
        holdout_errors_um(normals, offsets, delta, method="unweighted", folds=1)
    with pytest.raises(ValueError, match="5-fold hold-out needs at least 5 samples inside"):
        holdout_errors_um(normals[:4], offsets[:4], delta[:4], method="unweighted")


def test_holdout_passes_the_calibration_start() -> None:
    normals, offsets, delta = calibration_samples(noise_um=1.0)
    nominal = (ORIGIN_TRUE_MM + 0.05, DIRECTION_TRUE)
    started = holdout_errors_um(
        normals, offsets, delta, method="unweighted", calibration_start=nominal
    )
    plain = holdout_errors_um(normals, offsets, delta, method="unweighted")
    np.testing.assert_allclose(started, plain, atol=1e-3)  # same optimum from another start


# ---------------------------------------------------------------- repeatability


def test_repeatability_known_spread() -> None:
    """Four directions 0.05° from z at azimuths 0, 90, 180, 270°: mean z, each θ = 0.05°."""
    theta = math.radians(0.05)
    azimuth = np.radians([0.0, 90.0, 180.0, 270.0])
    directions = np.column_stack(
        [
            np.sin(theta) * np.cos(azimuth),
            np.sin(theta) * np.sin(azimuth),
            np.full(4, np.cos(theta)),
        ]
    )
    origins = np.array(
        [[1.000, 2.000, 3.000], [1.004, 2.000, 3.001], [0.996, 2.010, 2.999], [1.000, 1.990, 3.000]]
    )
    rep = repeatability(origins, directions)
    assert rep.n_repeats == 4
    assert not rep.sd_origin_um.flags.writeable
    np.testing.assert_allclose(rep.direction_mean, [0.0, 0.0, 1.0], atol=1e-15)
    assert rep.sd_direction_deg == pytest.approx(0.05 * math.sqrt(4.0 / 3.0), abs=ATOL_SD_DEG)
    np.testing.assert_allclose(rep.origin_mean_mm, [1.0, 2.0, 3.0], atol=1e-12)
    # x: deviations 0, 4, −4, 0 µm → sqrt(32/3); y: 0, 0, 10, −10 → sqrt(200/3); z: 0, 1, −1, 0
    np.testing.assert_allclose(
        rep.sd_origin_um, np.sqrt([32.0 / 3.0, 200.0 / 3.0, 2.0 / 3.0]), atol=ATOL_SD_UM
    )


def test_repeatability_equals_independent_computation() -> None:
    rng = np.random.default_rng(33)
    r = 25
    origins = ORIGIN_TRUE_MM + rng.normal(0.0, 0.005, (r, 3))
    directions = DIRECTION_TRUE + rng.normal(0.0, 0.001, (r, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    rep = repeatability(origins, directions)
    mean = origins.sum(axis=0) / r
    sd = [math.sqrt(sum((o[k] - mean[k]) ** 2 for o in origins) / (r - 1)) for k in range(3)]
    np.testing.assert_allclose(rep.sd_origin_um, 1000.0 * np.array(sd), atol=ATOL_SD_UM)
    mean_t = directions.sum(axis=0)
    mean_t /= math.sqrt(float(mean_t @ mean_t))
    angles = [math.acos(min(1.0, float(t @ mean_t))) for t in directions]  # fine at ~0.06°
    expected_deg = math.degrees(math.sqrt(sum(a * a for a in angles) / (r - 1)))
    assert rep.sd_direction_deg == pytest.approx(expected_deg, rel=1e-6)
    np.testing.assert_allclose(rep.direction_mean, mean_t, atol=1e-15)


def test_repeatability_single_run_and_refusals() -> None:
    single = repeatability([ORIGIN_TRUE_MM], [DIRECTION_TRUE])
    assert single.n_repeats == 1
    np.testing.assert_allclose(single.origin_mean_mm, ORIGIN_TRUE_MM)
    np.testing.assert_allclose(single.direction_mean, DIRECTION_TRUE, atol=1e-15)
    assert np.all(np.isnan(single.sd_origin_um)) and math.isnan(single.sd_direction_deg)
    with pytest.raises(ValueError, match="repeatability needs at least one calibration run, got 0"):
        repeatability(np.empty((0, 3)), np.empty((0, 3)))
    with pytest.raises(ValueError, match=r"both have shape \(r, 3\), got \(2, 3\) and \(3, 3\)"):
        repeatability(np.zeros((2, 3)), np.ones((3, 3)))


def test_import_does_not_load_polars_or_prefect() -> None:
    code = (
        "import sys, pipelines.registration, pipelines.monitoring, pipelines.accuracy; "
        "print(sorted(m for m in ('polars', 'prefect') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
