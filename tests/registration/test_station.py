"""Known-truth tests of the CPCS → WCS registration (method.md §5)."""

import subprocess
import sys

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from pipelines.errors import DegenerateGeometryError
from pipelines.geometry.rigid import RigidTransform, fit_rigid
from pipelines.registration import register_station, to_wcs

ATOL_EXACT_UM = 0.01  # noise-free registration: residuals and mapped O
ATOL_DIRECTION = 1e-12  # [-] noise-free mapped t
REL_TOL_MEAN_SQUARE = 0.10  # Monte-Carlo mean of rms² vs its expectation (≈ 4 standard errors)

# Laser-tracker MPE ±(15 µm + 6 µm/m · range) (Leica AT500 transverse spec, research notes §4.1).
# Chosen here: MPE ≈ 2σ, so σ = MPE / 2 per coordinate, isotropic.
TRACKER_MPE_CONST_UM = 15.0
TRACKER_MPE_PER_M_UM = 6.0
TRACKER_WCS_MM = np.array([-4000.0, 1500.0, 800.0])  # tracker station [mm]

HOLES_CPCS_MM = np.array(
    [
        [-150.0, -100.0, 0.0],
        [150.0, -100.0, 0.0],
        [150.0, 100.0, 0.0],
        [-150.0, 100.0, 0.0],
        [0.0, 0.0, 60.0],
        [0.0, 140.0, 30.0],
    ]
)
HOLE_IDS = ("H1", "H2", "H3", "H4", "H5", "H6")
ORIGIN_CPCS_MM = np.array([10.0, -5.0, 120.0])
DIRECTION_CPCS = np.array([0.1, -0.2, -1.0]) / np.linalg.norm([0.1, -0.2, -1.0])


def station_truth() -> RigidTransform:
    rotation = Rotation.from_euler("zyx", [35.0, -8.0, 4.0], degrees=True).as_matrix()
    return RigidTransform(rotation=rotation, translation_mm=np.array([2500.0, -1200.0, 950.0]))


def tracker_sigma_mm(points_wcs_mm: NDArray[np.float64]) -> NDArray[np.float64]:
    """σ per hole = MPE / 2, MPE = 15 µm + 6 µm/m × distance to the tracker [mm]."""
    range_m = np.linalg.norm(points_wcs_mm - TRACKER_WCS_MM, axis=1) / 1000.0
    mpe_um: NDArray[np.float64] = TRACKER_MPE_CONST_UM + TRACKER_MPE_PER_M_UM * range_m
    return mpe_um / 2.0 / 1000.0


def expected_mean_square_um2(
    holes_wcs_mm: NDArray[np.float64], sigma_mm: NDArray[np.float64]
) -> float:
    """E[mean ‖e‖²] of an unweighted rigid fit, linearised: tr((I − P) Σ) / n.

    P = J (JᵀJ)⁻¹ Jᵀ projects onto the six rigid motions; the rows of J for hole i are
    [−[q_i]×, I] with q_i the hole in WCS (derivatives of R s + T w.r.t. a small rotation ω and T).
    """
    n = holes_wcs_mm.shape[0]
    jacobian = np.zeros((3 * n, 6))
    for i, q in enumerate(holes_wcs_mm - holes_wcs_mm.mean(axis=0)):
        skew = np.array([[0.0, -q[2], q[1]], [q[2], 0.0, -q[0]], [-q[1], q[0], 0.0]])
        jacobian[3 * i : 3 * i + 3, :3] = -skew
        jacobian[3 * i : 3 * i + 3, 3:] = np.eye(3)
    projection = jacobian @ np.linalg.solve(jacobian.T @ jacobian, jacobian.T)
    covariance = np.diag(np.repeat(sigma_mm**2, 3))
    return float(np.trace((np.eye(3 * n) - projection) @ covariance) / n * 1e6)


def test_noise_free_registration_is_exact() -> None:
    truth = station_truth()
    holes_wcs = truth.apply_points(HOLES_CPCS_MM)
    registration = register_station(HOLES_CPCS_MM, holes_wcs, hole_ids=HOLE_IDS)
    assert registration.hole_ids == HOLE_IDS
    assert registration.residuals_um.shape == (6, 3)
    np.testing.assert_allclose(registration.residuals_um, 0.0, atol=ATOL_EXACT_UM)
    assert registration.rms_um < ATOL_EXACT_UM
    assert registration.n_holes == 6
    assert not registration.residuals_um.flags.writeable  # frozen result, arrays read-only

    origin_wcs, direction_wcs = to_wcs(ORIGIN_CPCS_MM, DIRECTION_CPCS, registration)
    expected_origin = truth.rotation @ ORIGIN_CPCS_MM + truth.translation_mm  # O^W = R O + T
    expected_direction = truth.rotation @ DIRECTION_CPCS  # t^W = R t
    np.testing.assert_allclose((origin_wcs - expected_origin) * 1000.0, 0.0, atol=ATOL_EXACT_UM)
    np.testing.assert_allclose(direction_wcs, expected_direction, atol=ATOL_DIRECTION)
    assert np.linalg.norm(direction_wcs) == pytest.approx(1.0, abs=1e-14)
    # The measured point moves with the frame: O^W + δ t^W is the image of O^CP + δ t^CP.
    delta_mm = 1.7
    np.testing.assert_allclose(
        origin_wcs + delta_mm * direction_wcs,
        truth.apply_points(ORIGIN_CPCS_MM + delta_mm * DIRECTION_CPCS),
        atol=ATOL_EXACT_UM / 1000.0,
    )


def test_residuals_are_measured_minus_transformed() -> None:
    rng = np.random.default_rng(11)
    truth = station_truth()
    holes_wcs = truth.apply_points(HOLES_CPCS_MM) + rng.normal(0.0, 0.02, (6, 3))
    registration = register_station(HOLES_CPCS_MM, holes_wcs, hole_ids=HOLE_IDS)
    transformed = HOLES_CPCS_MM @ registration.cpcs2wcs.rotation.T
    expected_um = (holes_wcs - transformed - registration.cpcs2wcs.translation_mm) * 1000.0
    np.testing.assert_allclose(registration.residuals_um, expected_um, atol=1e-9)
    norms = np.sqrt((expected_um**2).sum(axis=1))
    np.testing.assert_allclose(registration.residual_norm_um, norms, rtol=1e-12)
    assert registration.rms_um == pytest.approx(np.sqrt(np.mean(norms**2)), rel=1e-12)
    # At the least-squares optimum the residuals sum to zero (unweighted: Σ e_i = 0).
    np.testing.assert_allclose(registration.residuals_um.sum(axis=0), 0.0, atol=1e-8)


def test_tracker_noise_gives_residual_rms_of_the_expected_size() -> None:
    rng = np.random.default_rng(12)
    truth = station_truth()
    holes_wcs = truth.apply_points(HOLES_CPCS_MM)
    sigma_mm = tracker_sigma_mm(holes_wcs)
    expected_ms = expected_mean_square_um2(holes_wcs, sigma_mm)
    trials = 400
    mean_square = np.empty(trials)
    for k in range(trials):  # Monte-Carlo over tracker noise, not a per-sample hot path
        noisy = holes_wcs + rng.normal(size=(6, 3)) * sigma_mm[:, np.newaxis]
        mean_square[k] = register_station(HOLES_CPCS_MM, noisy, hole_ids=HOLE_IDS).rms_um ** 2
    assert np.mean(mean_square) == pytest.approx(expected_ms, rel=REL_TOL_MEAN_SQUARE)
    # Cross-check of the expectation: with σ nearly equal for all holes (≈ 7 m from the tracker,
    # MPE ≈ 57 µm, σ ≈ 28.5 µm) it is σ² (3 − 6/n): 3n coordinates minus 6 fitted DOF, per hole.
    sigma_um = 1000.0 * float(np.sqrt(np.mean(sigma_mm**2)))
    assert np.sqrt(expected_ms) == pytest.approx(sigma_um * np.sqrt(3.0 - 6.0 / 6), rel=0.02)


def test_weights_pull_the_fit_toward_precise_holes() -> None:
    """One hole measured 20× worse: with u given, O^W is far closer to the truth."""
    rng = np.random.default_rng(13)
    truth = station_truth()
    holes_wcs = truth.apply_points(HOLES_CPCS_MM)
    u_mm = np.full(6, 0.005)
    u_mm[2] = 0.1
    origin_truth = truth.apply_points(ORIGIN_CPCS_MM)
    trials = 200
    error_weighted = np.empty(trials)
    error_unweighted = np.empty(trials)
    for k in range(trials):
        noisy = holes_wcs + rng.normal(size=(6, 3)) * u_mm[:, np.newaxis]
        weighted = register_station(HOLES_CPCS_MM, noisy, hole_ids=HOLE_IDS, u_mm=u_mm)
        plain = register_station(HOLES_CPCS_MM, noisy, hole_ids=HOLE_IDS)
        error_weighted[k] = np.linalg.norm(
            weighted.cpcs2wcs.apply_points(ORIGIN_CPCS_MM) - origin_truth
        )
        error_unweighted[k] = np.linalg.norm(
            plain.cpcs2wcs.apply_points(ORIGIN_CPCS_MM) - origin_truth
        )
    rms_weighted_um = 1000.0 * np.sqrt(np.mean(error_weighted**2))
    rms_unweighted_um = 1000.0 * np.sqrt(np.mean(error_unweighted**2))
    assert rms_weighted_um < 0.5 * rms_unweighted_um
    assert rms_weighted_um < 15.0  # ≈ 5 µm-class holes, 6 of them, O 120 mm from the holes


def test_weights_are_inverse_variances() -> None:
    rng = np.random.default_rng(14)
    holes_wcs = station_truth().apply_points(HOLES_CPCS_MM) + rng.normal(0, 0.03, (6, 3))
    u_mm = rng.uniform(0.005, 0.05, 6)
    registration = register_station(HOLES_CPCS_MM, holes_wcs, hole_ids=HOLE_IDS, u_mm=u_mm)
    reference = fit_rigid(HOLES_CPCS_MM, holes_wcs, weights=1.0 / u_mm**2)
    np.testing.assert_allclose(registration.cpcs2wcs.rotation, reference.rotation, atol=1e-14)
    # A common u is the same as no weights.
    common = register_station(HOLES_CPCS_MM, holes_wcs, hole_ids=HOLE_IDS, u_mm=0.01)
    plain = register_station(HOLES_CPCS_MM, holes_wcs, hole_ids=HOLE_IDS)
    np.testing.assert_allclose(common.residuals_um, plain.residuals_um, atol=1e-9)
    assert not np.allclose(registration.residuals_um, plain.residuals_um, atol=1e-3)


def test_degenerate_and_bad_inputs() -> None:
    with pytest.raises(DegenerateGeometryError, match="rigid fit needs at least 3 points, got 2"):
        register_station(HOLES_CPCS_MM[:2], HOLES_CPCS_MM[:2], hole_ids=HOLE_IDS[:2])
    line = np.outer([0.0, 1.0, 2.0], [100.0, 50.0, 0.0])
    with pytest.raises(DegenerateGeometryError, match="points are collinear"):
        register_station(line, line, hole_ids=("a", "b", "c"))
    with pytest.raises(ValueError, match="hole_ids must have 6 entries, got 5"):
        register_station(HOLES_CPCS_MM, HOLES_CPCS_MM, hole_ids=HOLE_IDS[:5])
    with pytest.raises(ValueError, match=r"hole_ids must be unique, got duplicates \['H1'\]"):
        register_station(HOLES_CPCS_MM, HOLES_CPCS_MM, hole_ids=("H1", *HOLE_IDS[:5]))
    with pytest.raises(ValueError, match=r"u_mm must be positive and finite, got 0.0 at index 3"):
        register_station(
            HOLES_CPCS_MM, HOLES_CPCS_MM, hole_ids=HOLE_IDS, u_mm=[0.01, 0.01, 0.01, 0, 0.01, 0.01]
        )
    with pytest.raises(ValueError, match=r"same shape, got \(6, 3\) and \(5, 3\)"):
        register_station(HOLES_CPCS_MM, HOLES_CPCS_MM[:5], hole_ids=HOLE_IDS)
    registration = register_station(HOLES_CPCS_MM, HOLES_CPCS_MM, hole_ids=HOLE_IDS)
    with pytest.raises(ValueError, match=r"direction_cpcs must be 3 finite .*, got \[1.0, 0.0\]"):
        to_wcs(ORIGIN_CPCS_MM, [1.0, 0.0], registration)


def test_import_does_not_load_polars_or_prefect() -> None:
    code = (
        "import sys, pipelines.registration; "
        "print(sorted(m for m in ('polars', 'prefect') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
