"""Monte Carlo: errors against truth agree with the covariance σ² (JᵀJ)⁻¹ the result reports."""

import numpy as np
import pytest
from calibration_twin import SENSORS, ErrorBudget, Sensor, angle_deg, simulate

from pipelines.calibration import calibrate
from pipelines.simulation.poses import random_pose_design

TRIALS = 200
POSES = 200  # samples per trial: σ̂ from 195 degrees of freedom, so z is close to normal
BOUND_SD = 4.0  # every error within 4 predicted standard deviations
# For a correct covariance, P(any of 600 |z| > 4) ≈ 600 · 6.3e-5 ≈ 4 %. The seeds are fixed, so
# the test is deterministic; if a change trips it, re-examine the covariance before any seed.
# (1000-trial runs of this design gave std(z) = 0.98–1.01 per component and 0.99 for t.)
# The empirical SD of 200 trials scatters by ≈ 1/√(2·200) = 5 % about the truth; allow 25 %.
SD_RATIO_LIMITS = (0.75, 1.25)
NOISE_ONLY = ErrorBudget(sensor_noise_mm=2e-3, pose_angle_rad=3e-6, pose_translation_mm=1.5e-4)


@pytest.mark.parametrize("name", ["table2", "tilted"])
def test_errors_match_the_predicted_covariance(name: str) -> None:
    sensor = SENSORS[name]
    poses = random_pose_design(POSES, np.random.default_rng(100))
    rng = np.random.default_rng(200)
    errors_um = np.empty((TRIALS, 3))
    predicted_um = np.empty((TRIALS, 3))
    angles_deg = np.empty(TRIALS)
    predicted_deg = np.empty(TRIALS)
    traces = np.empty(TRIALS)
    for trial in range(TRIALS):  # trials, not samples: each calibration is vectorised
        normals, offsets, delta = simulate(sensor, poses, rng, NOISE_ONLY)
        result = calibrate(normals, offsets, delta, method="unweighted")
        errors_um[trial] = (result.origin_mm - sensor.origin_mm) * 1e3
        predicted_um[trial] = result.sd_origin_um
        angles_deg[trial] = angle_deg(result.direction, sensor.direction)
        predicted_deg[trial] = result.sd_direction_deg
        traces[trial] = np.trace(result.covariance[3:, 3:])  # tr(C_uu) [rad²]
    assert np.all(np.abs(errors_um) <= BOUND_SD * predicted_um)
    assert np.all(angles_deg <= BOUND_SD * predicted_deg)
    ratio_origin = errors_um.std(axis=0, ddof=1) / predicted_um.mean(axis=0)
    # sd_direction_deg is the RMS angle between estimate and truth (both tangent axes).
    ratio_direction = np.sqrt(np.mean(angles_deg**2)) / predicted_deg.mean()
    assert np.all((SD_RATIO_LIMITS[0] < ratio_origin) & (ratio_origin < SD_RATIO_LIMITS[1])), (
        ratio_origin
    )
    assert SD_RATIO_LIMITS[0] < ratio_direction < SD_RATIO_LIMITS[1], ratio_direction
    # Not unbiased: ‖t‖ = 1 makes the estimator non-linear, and its second-order (Box 1971) bias
    # (JᵀJ)⁻¹ Jᵀ q / 2 with q_i = −tr(C ∇²f_i) = δ_i (n_i · t) tr(C_uu) reaches ~0.15 SD in O
    # for these designs. The mean error agrees with that prediction, not with zero.
    bias_um = _box_bias_um(sensor, poses, float(np.mean(traces)))
    standard_error_um = predicted_um.mean(axis=0) / np.sqrt(TRIALS)
    assert np.all(np.abs(errors_um.mean(axis=0) - bias_um) < 4 * standard_error_um)


def _box_bias_um(sensor: Sensor, poses: np.ndarray, trace_direction: float) -> np.ndarray:
    """Second-order bias of O [µm] from the noise-free Jacobian at the truth (computed here, not
    by the library): ∂f/∂O = n, ∂f/∂u = δ n·B, ∂²f/∂u² = −δ (n·t) I."""
    normals, _, delta = simulate(sensor, poses, np.random.default_rng(0))
    t = sensor.direction
    helper = np.eye(3)[int(np.argmin(np.abs(t)))]
    first = np.cross(t, helper)
    first /= np.linalg.norm(first)
    basis = np.column_stack([first, np.cross(t, first)])
    jacobian = np.column_stack([normals, delta[:, None] * (normals @ basis)])
    curvature = delta * (normals @ t)
    bias = 0.5 * trace_direction * np.linalg.solve(jacobian.T @ jacobian, jacobian.T @ curvature)
    return np.asarray(bias[:3] * 1e3)


def test_covariance_is_symmetric_positive_semidefinite_with_t_null_direction() -> None:
    sensor = SENSORS["table2"]
    normals, offsets, delta = simulate(
        sensor,
        random_pose_design(60, np.random.default_rng(1)),
        np.random.default_rng(2),
        NOISE_ONLY,
    )
    result = calibrate(normals, offsets, delta, method="weighted")
    covariance = result.covariance
    np.testing.assert_array_equal(covariance, covariance.T)
    eigenvalues = np.linalg.eigvalsh(covariance)
    assert eigenvalues.min() > -1e-12 * eigenvalues.max()
    # ‖t‖ = 1: t has no variance along itself.
    assert abs(result.direction @ covariance[3:, 3:] @ result.direction) < 1e-12 * np.trace(
        covariance[3:, 3:]
    )
    assert result.sd_origin_um.shape == (3,)
    np.testing.assert_allclose(result.sd_origin_um, np.sqrt(np.diag(covariance)[:3]) * 1e3)
