"""Eq. 6: R = Rx(α) · Ry(β) · Rz(γ), against an independent product of the printed matrices."""

import numpy as np
import pytest

from pipelines.geometry.rotation import rotation_matrices

ATOL_ROTATION = 1e-15  # [-], entries of a rotation matrix


def _rx(a: float) -> np.ndarray:
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def _ry(b: float) -> np.ndarray:
    return np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])


def _rz(g: float) -> np.ndarray:
    return np.array([[np.cos(g), -np.sin(g), 0], [np.sin(g), np.cos(g), 0], [0, 0, 1]])


def test_matches_independent_product_of_the_three_axis_rotations() -> None:
    rng = np.random.default_rng(6)
    angles_rad = rng.uniform(-np.pi, np.pi, size=(50, 3))
    expected = np.stack([_rx(a) @ _ry(b) @ _rz(g) for a, b, g in angles_rad])
    np.testing.assert_allclose(
        rotation_matrices(angles_rad), expected, rtol=0, atol=4 * ATOL_ROTATION
    )


def test_single_axis_rotation_turns_the_right_way() -> None:
    # Right-handed: +90° about Z takes X to Y, about X takes Y to Z, about Y takes Z to X.
    quarter = np.pi / 2
    turns = rotation_matrices([[0, 0, quarter], [quarter, 0, 0], [0, quarter, 0]])
    np.testing.assert_allclose(turns[0] @ [1, 0, 0], [0, 1, 0], atol=ATOL_ROTATION)
    np.testing.assert_allclose(turns[1] @ [0, 1, 0], [0, 0, 1], atol=ATOL_ROTATION)
    np.testing.assert_allclose(turns[2] @ [0, 0, 1], [1, 0, 0], atol=ATOL_ROTATION)


def test_orthonormal_with_determinant_plus_one() -> None:
    rng = np.random.default_rng(7)
    rotations = rotation_matrices(rng.uniform(-np.pi, np.pi, size=(200, 3)))
    identity = np.broadcast_to(np.eye(3), rotations.shape)
    np.testing.assert_allclose(rotations @ rotations.transpose(0, 2, 1), identity, atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(rotations), 1.0, atol=1e-14)


def test_single_pose_of_shape_3_gives_one_matrix() -> None:
    assert rotation_matrices([0.1, 0.2, 0.3]).shape == (1, 3, 3)


def test_wrong_shape_is_refused_with_the_shape_quoted() -> None:
    with pytest.raises(
        ValueError, match=r"angles must have shape \(n, 3\) or \(3,\), got \(4, 2\)"
    ):
        rotation_matrices(np.zeros((4, 2)))
