"""Known-truth tests of the weighted rigid fit (method.md §5) and of RigidTransform."""

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from pipelines.errors import DegenerateGeometryError
from pipelines.geometry.rigid import RigidTransform, fit_rigid

ATOL_POSITION_MM = 1e-9  # 1 pm: exact recovery on noise-free points
ATOL_ROTATION = 1e-12  # [-] matrix entries, noise-free
ATOL_REFERENCE_MM = 1e-9  # agreement with an independent reference solution


def random_transform(rng: np.random.Generator) -> RigidTransform:
    rotation = Rotation.random(random_state=rng).as_matrix()
    return RigidTransform(rotation=rotation, translation_mm=rng.uniform(-3000.0, 3000.0, 3))


def datum_holes(rng: np.random.Generator, n: int = 6) -> NDArray[np.float64]:
    """Holes on a 300 mm end effector, 1 m from the CPCS origin [mm]."""
    return np.array([0.0, 0.0, 1000.0]) + rng.uniform(-150.0, 150.0, size=(n, 3))


def test_exact_recovery_noise_free() -> None:
    rng = np.random.default_rng(1)
    truth = random_transform(rng)
    source = datum_holes(rng, 8)
    fitted = fit_rigid(source, truth.apply_points(source))
    np.testing.assert_allclose(fitted.rotation, truth.rotation, atol=ATOL_ROTATION, rtol=0)
    np.testing.assert_allclose(
        fitted.translation_mm, truth.translation_mm, atol=ATOL_POSITION_MM, rtol=0
    )
    assert np.linalg.det(fitted.rotation) == pytest.approx(1.0, abs=1e-12)


def test_exact_recovery_three_points() -> None:
    rng = np.random.default_rng(2)
    truth = random_transform(rng)
    source = datum_holes(rng, 3)  # three points are always coplanar: reflection fix needed
    fitted = fit_rigid(source, truth.apply_points(source))
    np.testing.assert_allclose(fitted.rotation, truth.rotation, atol=ATOL_ROTATION, rtol=0)
    np.testing.assert_allclose(
        fitted.translation_mm, truth.translation_mm, atol=ATOL_POSITION_MM, rtol=0
    )


def test_weighted_fit_equals_duplicated_points() -> None:
    """Integer weights w_i are the same as repeating point i w_i times (independent reference)."""
    rng = np.random.default_rng(3)
    truth = random_transform(rng)
    source = datum_holes(rng, 6)
    target = truth.apply_points(source) + rng.normal(0.0, 0.05, size=source.shape)  # 50 µm noise
    counts = np.array([1, 5, 2, 7, 1, 3])
    weighted = fit_rigid(source, target, weights=counts.astype(float))
    duplicated = fit_rigid(np.repeat(source, counts, axis=0), np.repeat(target, counts, axis=0))
    unweighted = fit_rigid(source, target)
    np.testing.assert_allclose(weighted.rotation, duplicated.rotation, atol=ATOL_ROTATION, rtol=0)
    np.testing.assert_allclose(
        weighted.translation_mm, duplicated.translation_mm, atol=ATOL_REFERENCE_MM, rtol=0
    )
    # ... and the weights matter: the unweighted fit is measurably different.
    shift_mm = np.abs(unweighted.apply_points(source) - weighted.apply_points(source)).max()
    assert shift_mm > 1e-3


def test_weights_scale_invariant() -> None:
    rng = np.random.default_rng(4)
    source = datum_holes(rng, 5)
    target = random_transform(rng).apply_points(source) + rng.normal(0, 0.02, source.shape)
    w = rng.uniform(0.5, 2.0, 5)
    a = fit_rigid(source, target, weights=w)
    b = fit_rigid(source, target, weights=1e6 * w)
    np.testing.assert_allclose(a.rotation, b.rotation, atol=ATOL_ROTATION, rtol=0)
    np.testing.assert_allclose(a.translation_mm, b.translation_mm, atol=ATOL_REFERENCE_MM, rtol=0)


def test_noisy_fit_matches_scipy_align_vectors() -> None:
    """An independent weighted Wahba solver on the weighted-centred points gives the same R."""
    rng = np.random.default_rng(5)
    source = datum_holes(rng, 7)
    target = random_transform(rng).apply_points(source) + rng.normal(0, 0.1, source.shape)
    w = rng.uniform(0.1, 3.0, 7)
    fitted = fit_rigid(source, target, weights=w)
    s_bar = w @ source / w.sum()
    q_bar = w @ target / w.sum()
    reference, _ = Rotation.align_vectors(target - q_bar, source - s_bar, weights=w)
    np.testing.assert_allclose(fitted.rotation, reference.as_matrix(), atol=1e-10, rtol=0)
    np.testing.assert_allclose(
        fitted.translation_mm, q_bar - reference.as_matrix() @ s_bar, atol=1e-7, rtol=0
    )


def test_reflected_target_gives_proper_rotation() -> None:
    """A mirror image cannot be reached by a rotation: the fit must still return det = +1,
    the best proper rotation (same as scipy's), not the reflection."""
    rng = np.random.default_rng(6)
    source = datum_holes(rng, 6)
    mirror = np.diag([1.0, 1.0, -1.0])
    target = source @ mirror.T
    fitted = fit_rigid(source, target)
    assert np.linalg.det(fitted.rotation) == pytest.approx(1.0, abs=1e-12)
    s_bar, q_bar = source.mean(axis=0), target.mean(axis=0)
    reference, _ = Rotation.align_vectors(target - q_bar, source - s_bar)
    np.testing.assert_allclose(fitted.rotation, reference.as_matrix(), atol=1e-9, rtol=0)
    # The unconstrained (reflecting) optimum would have zero residual; a rotation cannot.
    residual = np.linalg.norm(fitted.apply_points(source) - target, axis=1)
    assert residual.max() > 1.0


def test_too_few_points_message() -> None:
    with pytest.raises(DegenerateGeometryError, match="rigid fit needs at least 3 points, got 2"):
        fit_rigid(np.zeros((2, 3)), np.zeros((2, 3)))


def test_collinear_points_message() -> None:
    line = np.outer(np.array([0.0, 100.0, 250.0, 400.0]), [1.0, 2.0, 2.0]) / 3.0 + [5.0, 6.0, 7.0]
    with pytest.raises(
        DegenerateGeometryError,
        match="points are collinear: rotation about their line is undetermined",
    ):
        fit_rigid(line, line + 1.0)


def test_coincident_points_are_degenerate() -> None:
    points = np.full((4, 3), 12.0)
    with pytest.raises(DegenerateGeometryError, match="points are collinear"):
        fit_rigid(points, points)


def test_nearly_collinear_above_threshold_is_accepted() -> None:
    """1 mm off the line over a 400 mm spread (ratio ≈ 1e-3) is a valid, if weak, layout."""
    rng = np.random.default_rng(7)
    source = np.array([[0.0, 0.0, 0.0], [200.0, 0.0, 0.0], [400.0, 0.0, 0.0], [200.0, 1.0, 0.0]])
    truth = random_transform(rng)
    fitted = fit_rigid(source, truth.apply_points(source))
    np.testing.assert_allclose(fitted.rotation, truth.rotation, atol=1e-9, rtol=0)


@pytest.mark.parametrize(
    ("source", "target", "weights", "message"),
    [
        (np.zeros((4, 2)), np.zeros((4, 2)), None, r"source_mm must have shape .*, got \(4, 2\)"),
        (np.zeros((4, 3)), np.zeros((5, 3)), None, r"same shape, got \(4, 3\) and \(5, 3\)"),
        (
            np.array([[0.0, 0, 0], [1, 0, 0], [0, np.nan, 0]]),
            np.zeros((3, 3)),
            None,
            r"source_mm must be finite, got \[0.0, nan, 0.0\] in row 2",
        ),
        (np.eye(3), np.eye(3), [1.0, -1.0, 1.0], r"positive and finite, got -1.0 at index 1"),
        (np.eye(3), np.eye(3), [1.0, 1.0], r"weights must have shape \(3,\), got \(2,\)"),
        (np.eye(3), np.eye(3), [1.0, np.inf, 1.0], r"positive and finite, got inf at index 1"),
    ],
)
def test_input_checks_quote_what_they_got(
    source: NDArray[np.float64],
    target: NDArray[np.float64],
    weights: list[float] | None,
    message: str,
) -> None:
    with pytest.raises(ValueError, match=message):
        fit_rigid(source, target, weights=weights)


def test_transform_algebra() -> None:
    rng = np.random.default_rng(8)
    a2b, b2c = random_transform(rng), random_transform(rng)
    points = rng.normal(size=(5, 3))
    a2c = b2c.compose(a2b)
    np.testing.assert_allclose(
        a2c.apply_points(points), b2c.apply_points(a2b.apply_points(points)), atol=1e-9
    )
    back = a2b.inverse().apply_points(a2b.apply_points(points))
    np.testing.assert_allclose(back, points, atol=1e-9)
    identity = a2b.inverse().compose(a2b)
    np.testing.assert_allclose(identity.rotation, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(identity.translation_mm, 0.0, atol=1e-9)
    directions = rng.normal(size=(4, 3))
    np.testing.assert_allclose(
        a2b.apply_directions(directions), directions @ a2b.rotation.T, atol=1e-15
    )
    np.testing.assert_allclose(
        np.linalg.norm(a2b.apply_directions(directions), axis=1),
        np.linalg.norm(directions, axis=1),
        rtol=1e-14,
    )
    single = a2b.apply_points(points[0])
    assert single.shape == (3,)
    np.testing.assert_allclose(a2b.as_matrix() @ np.append(points[0], 1.0), np.append(single, 1.0))


def test_transform_refuses_improper_rotation_and_is_immutable() -> None:
    with pytest.raises(ValueError, match=r"orthonormal with det = \+1, got .* det = -1"):
        RigidTransform(rotation=np.diag([1.0, 1.0, -1.0]), translation_mm=np.zeros(3))
    with pytest.raises(ValueError, match=r"translation_mm must be 3 finite numbers"):
        RigidTransform(rotation=np.eye(3), translation_mm=np.zeros(2))
    transform = RigidTransform.identity()
    with pytest.raises(ValueError, match="read-only"):
        transform.translation_mm[0] = 1.0
