"""Planes, their transport by the hexapod (Eq. 13 with a pivot, method.md §2) and plane fits."""

import numpy as np
import pytest

from pipelines.errors import DegenerateGeometryError
from pipelines.geometry.planes import Plane, fit_plane, transport_plane
from pipelines.geometry.rotation import rotation_matrices

ATOL_DISTANCE_MM = 1e-12  # 1 fm: points moved with the plane stay on it
ATOL_NORMAL = 1e-12  # [-]
ATOL_FIT_OFFSET_MM = 1e-9


def _points_on(plane: Plane, count: int, rng: np.random.Generator) -> np.ndarray:
    """Points of the plane: a foot point plus in-plane combinations of two tangent vectors."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(plane.normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    first = np.cross(plane.normal, helper)
    first /= np.linalg.norm(first)
    second = np.cross(plane.normal, first)
    foot = -plane.offset_mm * plane.normal
    coefficients = rng.uniform(-50, 50, size=(count, 2))
    return np.asarray(foot + coefficients[:, :1] * first + coefficients[:, 1:] * second)


def test_from_coefficients_normalises_any_scale() -> None:
    plane = Plane.from_coefficients([0.0, 0.0, 2.0], -10.0)
    np.testing.assert_allclose(plane.normal, [0.0, 0.0, 1.0])
    assert plane.offset_mm == pytest.approx(-5.0)
    assert plane.signed_distance_mm([[0.0, 0.0, 7.0]])[0] == pytest.approx(2.0)


def test_zero_normal_is_refused() -> None:
    with pytest.raises(DegenerateGeometryError, match=r"plane normal \(nx, ny, nz\) is zero"):
        Plane.from_coefficients([0.0, 0.0, 0.0], 1.0)


@pytest.mark.parametrize("pivot_mm", [(0.0, 0.0, 0.0), (5.0, -3.0, 120.0)])
def test_moved_points_lie_on_the_transported_plane(pivot_mm: tuple[float, float, float]) -> None:
    rng = np.random.default_rng(13)
    plane0 = Plane.from_coefficients([0.1, -0.2, 1.0], -129.9)
    points0 = _points_on(plane0, 40, rng)
    angles_rad = np.radians(rng.uniform(-0.6, 0.6, size=(30, 3)))
    translations_mm = rng.uniform(-1.0, 1.0, size=(30, 3))
    rotations = rotation_matrices(angles_rad)
    normals, offsets_mm = transport_plane(plane0, rotations, translations_mm, pivot_mm)
    pivot = np.asarray(pivot_mm)
    # p_i = R (p0 − c) + c + T for every point and pose, shape (poses, points, 3).
    moved = np.einsum("pij,kj->pki", rotations, points0 - pivot) + pivot + translations_mm[:, None]
    distances_mm = np.einsum("pki,pi->pk", moved, normals) + offsets_mm[:, None]
    np.testing.assert_allclose(distances_mm, 0.0, atol=ATOL_DISTANCE_MM)
    np.testing.assert_allclose(
        normals, np.einsum("pij,j->pi", rotations, plane0.normal), atol=ATOL_NORMAL
    )


def test_zero_pivot_is_the_paper_eq_13() -> None:
    # N_i = N_0 [R⁻¹, −R⁻¹T; 0, 1] with N = (n, d) as a row vector.
    rng = np.random.default_rng(3)
    plane0 = Plane.from_coefficients([0.0, 0.3, 1.0], -50.0)
    rotations = rotation_matrices(np.radians(rng.uniform(-5, 5, size=(10, 3))))
    translations_mm = rng.uniform(-2, 2, size=(10, 3))
    normals, offsets_mm = transport_plane(plane0, rotations, translations_mm)
    row0 = np.append(plane0.normal, plane0.offset_mm)
    for rotation, translation, normal, offset in zip(
        rotations, translations_mm, normals, offsets_mm, strict=True
    ):
        inverse = rotation.T
        block = np.block([[inverse, -(inverse @ translation)[:, None]], [np.zeros((1, 3)), 1.0]])
        expected = row0 @ block
        # Row-vector convention: n_i = R n_0 ⇔ n_iᵀ = n_0ᵀ Rᵀ = n_0ᵀ R⁻¹.
        np.testing.assert_allclose(normal, expected[:3], atol=ATOL_NORMAL)
        assert offset == pytest.approx(expected[3], abs=ATOL_DISTANCE_MM)


def test_fit_plane_recovers_a_known_plane() -> None:
    rng = np.random.default_rng(21)
    truth = Plane.from_coefficients([0.2, -0.1, 1.0], -131.0)
    plane = fit_plane(_points_on(truth, 100, rng))
    sign = np.sign(plane.normal @ truth.normal)
    np.testing.assert_allclose(sign * plane.normal, truth.normal, atol=ATOL_NORMAL)
    assert sign * plane.offset_mm == pytest.approx(truth.offset_mm, abs=ATOL_FIT_OFFSET_MM)


def test_fit_plane_normal_sign_puts_largest_component_positive() -> None:
    rng = np.random.default_rng(2)
    truth = Plane.from_coefficients([0.0, 0.0, -1.0], 10.0)
    plane = fit_plane(_points_on(truth, 20, rng))
    np.testing.assert_allclose(plane.normal, [0.0, 0.0, 1.0], atol=ATOL_NORMAL)
    assert plane.offset_mm == pytest.approx(-10.0, abs=ATOL_FIT_OFFSET_MM)


def test_fit_plane_refuses_too_few_points() -> None:
    with pytest.raises(DegenerateGeometryError, match="a plane needs at least 3 points, got 2"):
        fit_plane([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])


def test_fit_plane_refuses_collinear_points() -> None:
    line = np.outer(np.linspace(0, 10, 7), [1.0, 2.0, 3.0]) + np.array([4.0, 5.0, 6.0])
    with pytest.raises(
        DegenerateGeometryError, match="plane points are collinear: no unique plane"
    ):
        fit_plane(line)


def test_fit_plane_refuses_wrong_shape() -> None:
    with pytest.raises(ValueError, match=r"points must have shape \(n, 3\), got \(4, 2\)"):
        fit_plane(np.zeros((4, 2)))
