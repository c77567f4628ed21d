"""Known answers for the linear propagation and the sandwich, and a Monte Carlo check of the
weighted (dead-band) fit's covariance."""

import numpy as np
import pytest
from calibration_twin import SENSORS, ErrorBudget, simulate

from pipelines.calibration import calibrate
from pipelines.calibration.solver import dead_band
from pipelines.simulation.poses import paper_pose_grid, random_pose_design
from pipelines.uncertainty import point_to_plane_jacobian, propagate, sandwich_covariance
from pipelines.uncertainty.jacobian import to_origin_direction


def test_propagate_matches_a_case_solved_by_hand() -> None:
    # y1 = 2 x1 + x2, y2 = x1 − 3 x2; u(x1) = 0.1, u(x2) = 0.2, r(x1, x2) = 0.5, so
    # cov(x1, x2) = 0.01. By hand: u²(y1) = 4·0.01 + 0.04 + 2·2·1·0.01 = 0.12,
    # u²(y2) = 0.01 + 9·0.04 − 2·3·0.01 = 0.31, cov(y1, y2) = 2·0.01 − 6·0.01 + 0.01 − 3·0.04
    # = −0.15.
    sensitivity = np.array([[2.0, 1.0], [1.0, -3.0]])
    inputs = np.array([[0.01, 0.01], [0.01, 0.04]])
    np.testing.assert_allclose(
        propagate(sensitivity, inputs), [[0.12, -0.15], [-0.15, 0.31]], rtol=0, atol=1e-15
    )


def test_sandwich_of_least_squares_on_a_straight_line_by_hand() -> None:
    # y = a + b x at x = (−1, 0, 1), residuals (1, −2, 1): A = JᵀJ = diag(3, 2),
    # B = Σ r² J Jᵀ = [[6, 0], [0, 2]], n/(n − p) = 3: C = 3 A⁻¹ B A⁻¹ = diag(2, 1.5).
    jacobian = np.array([[1.0, -1.0], [1.0, 0.0], [1.0, 1.0]])
    covariance = sandwich_covariance(jacobian, np.array([1.0, -2.0, 1.0]), np.ones(3))
    np.testing.assert_allclose(covariance, np.diag([2.0, 1.5]), rtol=0, atol=1e-14)


def test_sandwich_refuses_too_few_samples() -> None:
    with pytest.raises(ValueError, match="more samples than parameters, got n=2, p=2"):
        sandwich_covariance(np.eye(2), np.ones(2), np.ones(2))


def _weighted_case(
    seed: int, poses: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    sensor = SENSORS["table2"]
    poses = random_pose_design(120, np.random.default_rng(100)) if poses is None else poses
    budget = ErrorBudget(sensor_noise_mm=2e-3)
    return simulate(sensor, poses, np.random.default_rng(seed), budget)


def test_weighted_covariance_is_the_sandwich_of_the_dead_band() -> None:
    normals, offsets, delta = _weighted_case(5)
    result = calibrate(normals, offsets, delta, method="weighted")
    residuals = result.residuals_um * 1e-3
    psi, mask = dead_band(residuals, result.weights * result.epsilon_mm)
    assert mask is not None
    np.testing.assert_array_equal(result.effective_weights, mask)
    jacobian = point_to_plane_jacobian(normals, delta, result.direction)
    expected = to_origin_direction(sandwich_covariance(jacobian, psi, mask), result.direction)
    np.testing.assert_allclose(result.covariance, expected, rtol=1e-9, atol=1e-20)


def test_unweighted_effective_weights_are_one() -> None:
    normals, offsets, delta = _weighted_case(6)
    result = calibrate(normals, offsets, delta, method="unweighted")
    np.testing.assert_array_equal(result.effective_weights, np.ones(result.n_used))


TRIALS = 300
#: SD of an SD estimated from 300 trials ≈ 1/√600 = 4.1 %; ±12 % is ≈ 3 of those. On the paper's
#: 525-pose grid the least-squares formula the weighted fit used before is 9–13 % too small
#: (measured over 400 trials: observed/predicted 1.09, 1.13, 1.10; the sandwich: 1.02, 0.99, 0.99).
SD_RATIO_LIMITS = (0.88, 1.12)


@pytest.mark.slow
def test_weighted_sd_matches_monte_carlo() -> None:
    sensor = SENSORS["table2"]
    grid = paper_pose_grid()
    errors = np.empty((TRIALS, 3))
    predicted = np.empty((TRIALS, 3))
    for trial in range(TRIALS):  # trials, not samples: each calibration is vectorised
        normals, offsets, delta = _weighted_case(1000 + trial, grid)
        result = calibrate(normals, offsets, delta, method="weighted")
        errors[trial] = (result.origin_mm - sensor.origin_mm) * 1e3
        predicted[trial] = result.sd_origin_um
    ratio = errors.std(axis=0, ddof=1) / np.sqrt(np.mean(predicted**2, axis=0))
    assert np.all((SD_RATIO_LIMITS[0] < ratio) & (ratio < SD_RATIO_LIMITS[1])), ratio
