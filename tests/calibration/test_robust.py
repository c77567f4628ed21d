"""Known-answer tests of method `robust`: characteristic, surface, losses, identifiability."""

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pipelines.calibration.characteristic import powers
from pipelines.calibration.irls import mad_scale_mm, psi, psi_prime, rho, weights
from pipelines.calibration.robust import RobustSettings, calibrate_robust
from pipelines.calibration.surface import fit_surface
from pipelines.geometry import Plane

sys.path.insert(0, str(Path(__file__).parent))
from robust_twin import DIRECTION, ORIGIN_MM, WINDOW_MM, large_tilt_samples

ATOL_ORIGIN_MM = 1e-9
ATOL_DIRECTION = 1e-10
ATOL_COEFFICIENT = 1e-9
ATOL_HEIGHT_MM = 1e-12
CENTRE_MM = 2.0
TRUE_COEFFICIENTS = np.array([2e-3, -1.5e-3, 2.5e-3])  # gain 0.2 %, then mm⁻¹, mm⁻²


def _reading_for(true_delta: np.ndarray, coefficients: np.ndarray) -> np.ndarray:
    """δ with δ + Σ c_k (δ − δ_c)^k = δ_true, by Newton (the characteristic is monotone)."""
    delta = true_delta.copy()
    for _ in range(50):
        basis = powers(delta, CENTRE_MM, coefficients.size)
        value = delta + basis @ coefficients - true_delta
        slope = 1.0 + sum(
            (k + 1) * c * (delta - CENTRE_MM) ** k for k, c in enumerate(coefficients)
        )
        delta = delta - value / slope
    return delta


def test_noise_free_twin_recovers_characteristic_and_surface_exactly() -> None:
    exact = large_tilt_samples(
        3, n_poses=600, form_um=3.0, sigma_um=0.0, cmm_sigma_um=0.0
    )  # readings = true distance to the real (formed) surface
    delta = _reading_for(exact.delta_mm, TRUE_COEFFICIENTS)
    result = calibrate_robust(
        exact.normals,
        exact.offsets_mm,
        delta,
        range_mm=(-np.inf, np.inf),
        geometry=exact.geometry,
        centre_mm=CENTRE_MM,
    )
    assert result.characteristic is not None
    np.testing.assert_allclose(result.origin_mm, ORIGIN_MM, atol=ATOL_ORIGIN_MM)
    np.testing.assert_allclose(result.direction, DIRECTION, atol=ATOL_DIRECTION)
    np.testing.assert_allclose(
        result.characteristic.coefficients, TRUE_COEFFICIENTS, atol=ATOL_COEFFICIENT
    )
    assert result.n_outliers == 0
    surface = exact.geometry.surface
    assert surface is not None and surface.order == 3  # the twin's form has degrees 2 and 3
    assert surface.rms_um < 1e-9


def test_surface_reproduces_a_polynomial_and_screens_a_blunder_point() -> None:
    plane = Plane(np.array([0.0, 0.0, 1.0]), -100.0)
    grid = np.linspace(-50.0, 50.0, 7)
    x, y = (g.ravel() for g in np.meshgrid(grid, grid, indexing="ij"))
    form = 2e-3 * (x / 50) ** 2 - 1e-3 * (x / 50) * (y / 50) + 1.5e-3 * (y / 50) ** 3
    points = np.column_stack([x, y, 100.0 + form])
    points[10, 2] += 1.0  # one point 1 mm off
    surface = fit_surface(points, plane)
    assert surface.n_outliers == 1 and bool(surface.outlier_mask[10])
    assert surface.order == 3
    probe = np.array([[12.0, -7.0, 100.0], [-30.0, 44.0, 100.0]])
    expected = 2e-3 * (probe[:, 0] / 50) ** 2 - 1e-3 * (probe[:, 0] / 50) * (probe[:, 1] / 50)
    expected += 1.5e-3 * (probe[:, 1] / 50) ** 3
    np.testing.assert_allclose(surface.height_mm(probe), expected, atol=ATOL_HEIGHT_MM)


def test_flat_noise_free_robust_equals_the_truth_without_a_surface() -> None:
    exact = large_tilt_samples(5, n_poses=300, sigma_um=0.0, cmm_sigma_um=0.0)
    result = calibrate_robust(exact.normals, exact.offsets_mm, exact.delta_mm, range_mm=WINDOW_MM)
    np.testing.assert_allclose(result.origin_mm, ORIGIN_MM, atol=ATOL_ORIGIN_MM)
    assert result.characteristic is not None
    assert np.all(np.abs(result.characteristic.coefficients) < ATOL_COEFFICIENT)


def test_gain_is_refused_when_the_plane_does_not_move_along_its_normal() -> None:
    tilts_only = large_tilt_samples(
        1, n_poses=400, sigma_um=0.0, rotation_limit_deg=0.6, translate_normal=False
    )
    result = calibrate_robust(
        tilts_only.normals,
        tilts_only.offsets_mm,
        tilts_only.delta_mm,
        geometry=replace(tilts_only.flat_geometry, surface=None),
        settings=RobustSettings(max_order=2),
    )
    assert result.characteristic is not None
    assert result.characteristic.order == 0
    assert any(
        "gain c_1 is confounded with O across the beam" in reason
        for reason in result.characteristic.refused
    )


def test_losses_match_their_definitions() -> None:
    z = np.array([-10.0, -3.0, -1.0, 0.0, 0.5, 2.0, 4.0, 6.0])
    huber = weights(z, "huber")
    np.testing.assert_allclose(huber, np.minimum(1.0, 1.345 / np.maximum(np.abs(z), 1e-300)))
    tukey = weights(z, "tukey")
    assert tukey[0] == 0.0 and tukey[-1] == 0.0 and tukey[3] == 1.0
    step = 1e-6
    for loss in ("huber", "tukey"):
        numeric = (rho(z + step, loss) - rho(z - step, loss)) / (2 * step)  # type: ignore[arg-type]
        np.testing.assert_allclose(numeric, psi(z, loss), atol=1e-6)  # type: ignore[arg-type]
        inner = np.array([0.3, 1.0, 2.5])
        numeric_prime = (psi(inner + step, loss) - psi(inner - step, loss)) / (2 * step)  # type: ignore[arg-type]
        np.testing.assert_allclose(numeric_prime, psi_prime(inner, loss), atol=1e-5)  # type: ignore[arg-type]


def test_mad_scale_is_the_gaussian_sigma() -> None:
    sample = np.random.default_rng(0).normal(0.0, 2e-3, size=200_000)
    assert mad_scale_mm(sample) == pytest.approx(2e-3, rel=0.01)
