"""pose_planes: Eq. 6 and Eq. 13 with a pivot, composed; checked against moving points by hand."""

import numpy as np
import pytest

from pipelines.calibration import pose_planes
from pipelines.geometry.planes import Plane
from pipelines.simulation.poses import paper_pose_grid

ATOL_DISTANCE_MM = 1e-12


def _rotation_deg(alpha: float, beta: float, gamma: float) -> np.ndarray:
    a, b, g = np.radians([alpha, beta, gamma])
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(g), -np.sin(g), 0], [np.sin(g), np.cos(g), 0], [0, 0, 1]])
    return np.asarray(rx @ ry @ rz)


@pytest.mark.parametrize("pivot_mm", [(0.0, 0.0, 0.0), (5.0, -3.0, 120.0)])
def test_points_of_plane0_moved_by_each_pose_lie_on_its_plane(pivot_mm: tuple[float, ...]) -> None:
    plane0 = Plane.from_coefficients([0.0, 0.0, 1.0], -129.866)
    points0 = np.array([[18.0, -132.0, 129.866], [-40.0, 10.0, 129.866], [5.0, 70.0, 129.866]])
    poses = np.vstack([paper_pose_grid()[::37], [[0.4, -0.2, 0.5, 0.3, -0.7, 0.9]]])
    normals, offsets = pose_planes(plane0, poses[:, :3], poses[:, 3:], pivot_mm)
    pivot = np.asarray(pivot_mm)
    for pose, normal, offset in zip(poses, normals, offsets, strict=True):
        rotation = _rotation_deg(*pose[:3])
        moved = (points0 - pivot) @ rotation.T + pivot + pose[3:]  # p = R (p0 − c) + c + T
        np.testing.assert_allclose(moved @ normal + offset, 0.0, atol=ATOL_DISTANCE_MM)
        np.testing.assert_allclose(normal, rotation @ plane0.normal, atol=1e-15)


def test_translation_along_the_normal_moves_the_offset() -> None:
    plane0 = Plane.from_coefficients([0.0, 0.0, 1.0], -100.0)
    normals, offsets = pose_planes(plane0, np.zeros((2, 3)), [[0.0, 0.0, 0.0], [0.0, 0.0, 0.5]])
    np.testing.assert_allclose(offsets, [-100.0, -100.5])  # plane z = 100 → z = 100.5
    np.testing.assert_allclose(normals, [[0.0, 0.0, 1.0]] * 2)


def test_shapes_are_checked() -> None:
    plane0 = Plane.from_coefficients([0.0, 0.0, 1.0], 0.0)
    with pytest.raises(ValueError, match=r"angles_deg must have shape \(n, 3\), got \(3,\)"):
        pose_planes(plane0, np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match=r"translations_mm must have the shape of angles_deg"):
        pose_planes(plane0, np.zeros((2, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"pivot_mm must have shape \(3,\), got \(2,\)"):
        pose_planes(plane0, np.zeros((2, 3)), np.zeros((2, 3)), (0.0, 0.0))
