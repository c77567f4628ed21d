"""Known-truth recovery and agreement with an independent constrained least-squares solution."""

import importlib
from typing import Any

import numpy as np
import pytest
from calibration_twin import (
    PAPER_BUDGET,
    SENSORS,
    Sensor,
    angle_deg,
    constrained_least_squares,
    simulate,
)

from pipelines.calibration import Method, SolverSettings, calibrate
from pipelines.errors import CalibrationError
from pipelines.simulation.poses import paper_pose_grid, random_pose_design

calibrate_module = importlib.import_module("pipelines.calibration.calibrate")  # not the function

ATOL_ORIGIN_UM = 0.01  # noise-free recovery of O, and LM vs independent solution [µm]
ATOL_DIRECTION_DEG = 1e-5  # noise-free recovery of t [deg]
ATOL_REFERENCE_DIRECTION_DEG = 1e-6  # LM vs independent solution of the same problem [deg]
PIVOTS_MM = [(0.0, 0.0, 0.0), (5.0, -3.0, 120.0)]
RANGE_MM = (0.0, 4.0)  # the KD2306-4SB's 4 mm window


@pytest.mark.parametrize("method", ["unweighted", "weighted"])
@pytest.mark.parametrize("pivot_mm", PIVOTS_MM)
def test_noise_free_recovers_truth(
    sensor: Sensor, method: Method, pivot_mm: tuple[float, float, float]
) -> None:
    normals, offsets, delta = simulate(
        sensor, paper_pose_grid(), np.random.default_rng(0), pivot_mm=pivot_mm
    )
    result = calibrate(normals, offsets, delta, method=method)
    np.testing.assert_allclose(
        result.origin_mm, sensor.origin_mm, rtol=0, atol=ATOL_ORIGIN_UM * 1e-3
    )
    assert angle_deg(result.direction, sensor.direction) < ATOL_DIRECTION_DEG
    assert result.converged
    assert result.jacobian_rank == 5
    assert result.residual_rms_um < 1e-6  # exact data: residuals at round-off [µm]
    assert result.n_samples == 525 and result.n_filtered == 0 and result.n_used == 525


@pytest.mark.parametrize("pivot_mm", PIVOTS_MM)
def test_noise_free_from_a_poor_nominal_seed(
    sensor: Sensor,
    pivot_mm: tuple[float, float, float],
) -> None:
    normals, offsets, delta = simulate(
        sensor, paper_pose_grid(), np.random.default_rng(0), pivot_mm=pivot_mm
    )
    tilt = np.array([0.05, -0.04, 0.0])  # ≈ 3.7° off, O 2 mm off
    seed = (sensor.origin_mm + np.array([2.0, -1.0, 1.5]), sensor.direction + tilt)
    result = calibrate(normals, offsets, delta, method="unweighted", seed=seed)
    np.testing.assert_allclose(
        result.origin_mm, sensor.origin_mm, rtol=0, atol=ATOL_ORIGIN_UM * 1e-3
    )
    assert angle_deg(result.direction, sensor.direction) < ATOL_DIRECTION_DEG


@pytest.mark.parametrize("pivot_mm", PIVOTS_MM)
def test_unweighted_is_the_exact_constrained_least_squares_solution(
    sensor: Sensor,
    pivot_mm: tuple[float, float, float],
) -> None:
    rng = np.random.default_rng(2021)
    normals, offsets, delta = simulate(sensor, paper_pose_grid(), rng, PAPER_BUDGET, pivot_mm)
    result = calibrate(normals, offsets, delta, method="unweighted", range_mm=RANGE_MM)
    inside = (delta >= RANGE_MM[0]) & (delta <= RANGE_MM[1])
    origin_mm, direction = constrained_least_squares(
        normals[inside], offsets[inside], delta[inside]
    )
    np.testing.assert_allclose(result.origin_mm, origin_mm, rtol=0, atol=ATOL_ORIGIN_UM * 1e-3)
    assert angle_deg(result.direction, direction) < ATOL_REFERENCE_DIRECTION_DEG
    assert result.n_filtered == int(np.count_nonzero(~inside))
    # The budget's errors are visible: residuals of a few µm, not round-off.
    assert 1.0 < result.residual_rms_um < 20.0


def test_default_epsilon_is_the_unweighted_rms(sensor: Sensor) -> None:
    normals, offsets, delta = simulate(
        sensor, paper_pose_grid(), np.random.default_rng(5), PAPER_BUDGET
    )
    unweighted = calibrate(normals, offsets, delta, method="unweighted")
    weighted = calibrate(normals, offsets, delta, method="weighted")
    assert weighted.epsilon_mm == pytest.approx(unweighted.residual_rms_um * 1e-3, rel=1e-12)
    assert unweighted.epsilon_mm == 0.0
    np.testing.assert_array_equal(unweighted.weights, 1.0)
    assert weighted.weights.max() == 1.0


def test_epsilon_zero_makes_weighted_identical_to_unweighted(sensor: Sensor) -> None:
    normals, offsets, delta = simulate(
        sensor, paper_pose_grid(), np.random.default_rng(8), PAPER_BUDGET
    )
    unweighted = calibrate(normals, offsets, delta, method="unweighted")
    weighted = calibrate(normals, offsets, delta, method="weighted", epsilon_mm=0.0)
    np.testing.assert_allclose(weighted.origin_mm, unweighted.origin_mm, rtol=0, atol=1e-12)
    np.testing.assert_allclose(weighted.direction, unweighted.direction, rtol=0, atol=1e-14)
    np.testing.assert_allclose(weighted.residuals_um, unweighted.residuals_um, rtol=0, atol=1e-9)
    assert weighted.epsilon_mm == 0.0


def test_range_filter_keeps_only_samples_inside(sensor: Sensor) -> None:
    normals, offsets, delta = simulate(
        sensor, paper_pose_grid(), np.random.default_rng(1), PAPER_BUDGET
    )
    result = calibrate(normals, offsets, delta, method="unweighted", range_mm=(1.0, 3.0))
    inside = (delta >= 1.0) & (delta <= 3.0)
    np.testing.assert_array_equal(result.delta_mm, delta[inside])
    assert result.n_filtered == delta.size - int(inside.sum()) > 0
    assert result.bin_edges_mm[0] == delta[inside].min()
    assert result.bin_edges_mm[-1] == delta[inside].max()


def test_range_filter_leaving_too_few_samples_is_refused(sensor: Sensor) -> None:
    normals, offsets, delta = simulate(sensor, paper_pose_grid(), np.random.default_rng(1))
    with pytest.raises(
        CalibrationError,
        match=r"^0 of 525 samples inside the range \[10, 20\] mm: "
        r"at least 6 are needed$",
    ):
        calibrate(normals, offsets, delta, range_mm=(10.0, 20.0))


def test_optimizer_failure_raises_with_its_reason() -> None:
    # The dead-band stage iterates (the least-squares stage is closed-form): one iteration
    # allowed is not enough from the least-squares optimum.
    sensor = SENSORS["table2"]
    normals, offsets, delta = simulate(
        sensor,
        random_pose_design(80, np.random.default_rng(3)),
        np.random.default_rng(4),
        PAPER_BUDGET,
    )
    with pytest.raises(
        CalibrationError,
        match=r"optimizer exited unsuccessfully: maximum number "
        r"of iterations \(1\) reached",
    ):
        calibrate(normals, offsets, delta, settings=SolverSettings(max_iterations=1))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"method": "robust"}, r"method must be 'weighted' or 'unweighted', got 'robust'"),
        ({"range_mm": (3.0, 1.0)}, r"range_mm must be \(min, max\) with min ≤ max"),
        ({"epsilon_mm": -1.0}, r"epsilon_mm must be a finite number ≥ 0 or None, got -1.0"),
        ({"seed": ([0.0, 0.0], [0.0, 0.0, 1.0])}, r"seed must be \(origin_mm \(3,\), direction"),
        ({"seed": ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])}, r"seed must be finite with a non-zero"),
    ],
)
def test_bad_arguments_are_refused(kwargs: dict[str, Any], message: str) -> None:
    normals, offsets, delta = simulate(
        SENSORS["table2"], paper_pose_grid(), np.random.default_rng(0)
    )
    with pytest.raises(ValueError, match=message):
        calibrate(normals, offsets, delta, **kwargs)


def test_bad_samples_are_refused_with_what_was_wrong() -> None:
    normals, offsets, delta = simulate(
        SENSORS["table2"], paper_pose_grid(), np.random.default_rng(0)
    )
    with pytest.raises(ValueError, match=r"offsets_mm must have shape \(525,\), got \(524,\)"):
        calibrate(normals, offsets[:-1], delta)
    broken = delta.copy()
    broken[[3, 9]] = np.nan
    with pytest.raises(ValueError, match="delta_mm has 2 samples with NaN or infinite values"):
        calibrate(normals, offsets, broken)
    with pytest.raises(ValueError, match=r"normals must be unit vectors: \| ‖n‖ − 1 \| reaches 1"):
        calibrate(2.0 * normals, offsets, delta)
    with pytest.raises(ValueError, match=r"normals must have shape \(n, 3\), got \(525, 2\)"):
        calibrate(normals[:, :2], offsets, delta)


def test_seed_pointing_the_wrong_way_is_caught_and_restarted(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The closed form needs no start: a seed 162° from the truth changes nothing.
    sensor = SENSORS["table2"]
    normals, offsets, delta = simulate(
        sensor, paper_pose_grid(), np.random.default_rng(3), PAPER_BUDGET
    )
    reference = calibrate(normals, offsets, delta, method="unweighted")
    seeded = calibrate(
        normals, offsets, delta, method="unweighted", seed=(sensor.origin_mm, [0.0, 0.0, 1.0])
    )
    np.testing.assert_array_equal(seeded.origin_mm, reference.origin_mm)
    # The iterative fallback (the closed form's hard case, forced here): LM alone stops at the
    # sphere problem's local minimum, 270 mm away. The global-optimality test (multiplier ≤
    # λ_min) rejects it and the fit restarts from the linear solution of Eq. 15.
    monkeypatch.setattr(calibrate_module, "sphere_least_squares", lambda system: None)
    restarted = calibrate(
        normals, offsets, delta, method="unweighted", seed=(sensor.origin_mm, [0.0, 0.0, 1.0])
    )
    np.testing.assert_allclose(restarted.origin_mm, reference.origin_mm, rtol=0, atol=1e-9)
    assert restarted.message.endswith(
        "; the seed led to a local minimum, restarted from the linear solution of Eq. 15"
    )
    weighted = calibrate(normals, offsets, delta, seed=(sensor.origin_mm, [0.0, 0.0, 1.0]))
    assert angle_deg(weighted.direction, sensor.direction) < 5.0
