"""Per-axis and full-covariance tracker u in the registration: the generalised least-squares
rigid fit (pipelines.geometry.rigid_anisotropic, Eqs. A1–A3) against known truth."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipelines.geometry.rigid import fit_rigid
from pipelines.geometry.rigid_anisotropic import fit_rigid_anisotropic, per_axis_covariance
from pipelines.registration import register_station

# Noise-free: the fit is exact to float rounding of ~2 m coordinates.
ATOL_EXACT_MM = 1e-9
# At the GLS optimum the gradient of χ² vanishes: relative to its size at the Kabsch start.
GRADIENT_RATIO = 1e-9

RNG = np.random.default_rng(20)
HOLES = RNG.uniform(-300.0, 300.0, (7, 3))
ROTATION = Rotation.from_rotvec([0.2, -0.4, 1.3]).as_matrix()
TRANSLATION = np.array([-1800.0, 450.0, 95.0])
U_XYZ_MM = RNG.uniform(0.005, 0.06, (7, 3))


def _measured(noise: bool) -> np.ndarray:
    exact = HOLES @ ROTATION.T + TRANSLATION
    return exact + (RNG.normal(size=exact.shape) * U_XYZ_MM if noise else 0.0)


def _gradient(rotation: np.ndarray, translation: np.ndarray, target: np.ndarray, cov: np.ndarray):
    """∂χ²/∂(ω, T) of (A1) at (R, T) (A2, A3)."""
    mapped = HOLES @ rotation.T
    residual = mapped + translation - target
    info = np.linalg.inv(cov)
    weighted = np.einsum("nij,nj->ni", info, residual)
    grad_t = weighted.sum(axis=0)
    grad_w = -np.cross(mapped, weighted).sum(
        axis=0
    )  # −[Rs]×ᵀ Σ⁻¹ r = −(Rs) × Σ⁻¹r ... sign-free test
    return np.concatenate([grad_w, grad_t])


def test_noise_free_holes_give_the_exact_transform_whatever_the_u() -> None:
    fit = register_station(HOLES, _measured(False), hole_ids=list("ABCDEFG"), u_mm=U_XYZ_MM)
    assert fit.u_source == "u_xyz_mm"
    np.testing.assert_allclose(fit.cpcs2wcs.rotation, ROTATION, atol=1e-12)
    np.testing.assert_allclose(fit.cpcs2wcs.translation_mm, TRANSLATION, atol=ATOL_EXACT_MM)


def test_the_anisotropic_fit_is_the_gls_optimum_and_differs_from_kabsch() -> None:
    target = _measured(True)
    cov = per_axis_covariance(U_XYZ_MM)
    fit = fit_rigid_anisotropic(HOLES, target, cov)
    kabsch = fit_rigid(HOLES, target, weights=3.0 / np.sum(U_XYZ_MM**2, axis=1))
    at_fit = np.abs(_gradient(fit.rotation, fit.translation_mm, target, cov)).max()
    at_kabsch = np.abs(_gradient(kabsch.rotation, kabsch.translation_mm, target, cov)).max()
    assert at_fit < GRADIENT_RATIO * at_kabsch, (at_fit, at_kabsch)
    assert np.abs(fit.translation_mm - kabsch.translation_mm).max() > 1e-4  # > 0.1 µm apart


def test_a_full_covariance_rotated_with_the_axes_gives_the_same_fit_as_per_axis() -> None:
    target = _measured(True)
    turn = Rotation.from_rotvec([0.0, 0.0, 0.7]).as_matrix()
    # frame invariance: rotate the WCS and each covariance with it (Σ' = Q Σ Qᵀ, full 3 × 3)
    cov = np.einsum("ij,njk,lk->nil", turn, per_axis_covariance(U_XYZ_MM), turn)
    rotated = register_station(HOLES, target @ turn.T, hole_ids=list("ABCDEFG"), cov_mm2=cov)
    plain = register_station(HOLES, target, hole_ids=list("ABCDEFG"), u_mm=U_XYZ_MM)
    np.testing.assert_allclose(
        rotated.cpcs2wcs.rotation, turn @ plain.cpcs2wcs.rotation, atol=1e-12
    )
    np.testing.assert_allclose(
        rotated.cpcs2wcs.translation_mm, turn @ plain.cpcs2wcs.translation_mm, atol=ATOL_EXACT_MM
    )
    assert rotated.covariance is not None


def test_isotropic_u_keeps_the_kabsch_fit_bit_for_bit() -> None:
    target = _measured(True)
    u = U_XYZ_MM[:, 0]
    by_u = register_station(HOLES, target, hole_ids=list("ABCDEFG"), u_mm=u)
    by_axes = register_station(HOLES, target, hole_ids=list("ABCDEFG"), u_mm=np.c_[u, u, u])
    kabsch = fit_rigid(HOLES, target, weights=1.0 / u**2)
    assert np.array_equal(by_u.cpcs2wcs.rotation, kabsch.rotation)
    np.testing.assert_allclose(by_axes.cpcs2wcs.translation_mm, kabsch.translation_mm, atol=1e-12)


def test_bad_covariances_are_refused_naming_the_point() -> None:
    cov = per_axis_covariance(U_XYZ_MM)
    cov[2, 0, 0] = -1e-6
    with pytest.raises(ValueError, match=r"^covariance_mm2 of point 2 is not positive definite"):
        register_station(HOLES, _measured(False), hole_ids=list("ABCDEFG"), cov_mm2=cov)
    with pytest.raises(ValueError, match="give u_mm or cov_mm2, not both"):
        register_station(HOLES, _measured(False), hole_ids=list("ABCDEFG"), u_mm=0.01, cov_mm2=cov)
