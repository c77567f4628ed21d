"""Invariance through registration: re-expressing the whole CPCS set-up (plane, sensor, datum
holes) by a rigid motion moves the CPCS result with it and leaves the WCS result unchanged."""

import numpy as np

from pipelines.calibration import calibrate, pose_planes
from pipelines.geometry import Plane
from pipelines.geometry.rigid import RigidTransform
from pipelines.geometry.rotation import rotation_matrices
from pipelines.registration import register_station, to_wcs
from pipelines.simulation.forward import exact_readings_mm
from pipelines.simulation.poses import paper_pose_grid

ATOL_WCS_ORIGIN_UM = 1e-6  # re-expression is exact up to float rounding
ATOL_WCS_DIRECTION = 1e-10
SENSOR_NOISE_MM = 0.002
TRACKER_NOISE_MM = 0.02


def test_moving_cpcs_leaves_the_wcs_result_unchanged() -> None:
    rng = np.random.default_rng(21)
    origin_cpcs = np.array([18.351, -132.296, 131.764])
    direction_cpcs = np.array([-0.001, 0.307, -0.949]) / np.linalg.norm([-0.001, 0.307, -0.949])
    plane0 = Plane.from_coefficients([0.0, 0.0, 1.0], -(origin_cpcs + 2.0 * direction_cpcs)[2])
    pivot = np.array([5.0, -3.0, 120.0])
    poses = paper_pose_grid()
    normals, offsets = pose_planes(plane0, poses[:, :3], poses[:, 3:], pivot)
    delta = exact_readings_mm(origin_cpcs, direction_cpcs, normals, offsets)
    delta = delta + rng.normal(0.0, SENSOR_NOISE_MM, delta.size)

    holes_cpcs = rng.uniform(-150.0, 150.0, size=(5, 3))
    cpcs2wcs = RigidTransform(
        rotation=rotation_matrices(np.radians([12.0, -7.0, 95.0]))[0],
        translation_mm=np.array([-1680.0, -750.0, 120.0]),
    )
    holes_wcs = cpcs2wcs.apply_points(holes_cpcs) + rng.normal(0, TRACKER_NOISE_MM, (5, 3))
    ids = [f"H{k}" for k in range(5)]

    def wcs_result(
        motion: RigidTransform,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        # the CPCS set-up seen in another CPCS: planes n' = Q n, d' = d − n'·s; holes p' = Q p + s
        moved_normals = normals @ motion.rotation.T
        moved_offsets = offsets - moved_normals @ motion.translation_mm
        fit = calibrate(moved_normals, moved_offsets, delta, method="weighted")
        registration = register_station(motion.apply_points(holes_cpcs), holes_wcs, hole_ids=ids)
        origin_wcs, direction_wcs = to_wcs(fit.origin_mm, fit.direction, registration)
        return fit.origin_mm, fit.direction, origin_wcs, direction_wcs

    motion = RigidTransform(
        rotation=rotation_matrices(np.radians([31.0, 18.0, -64.0]))[0],
        translation_mm=np.array([400.0, -25.0, 60.0]),
    )
    o_cp, t_cp, o_w, t_w = wcs_result(RigidTransform.identity())
    o_cp2, t_cp2, o_w2, t_w2 = wcs_result(motion)

    np.testing.assert_allclose(o_cp2, motion.apply_points(o_cp[None])[0], atol=1e-9)
    np.testing.assert_allclose(t_cp2, motion.apply_directions(t_cp[None])[0], atol=1e-10)
    np.testing.assert_allclose(o_w2, o_w, rtol=0, atol=ATOL_WCS_ORIGIN_UM * 1e-3)
    np.testing.assert_allclose(t_w2, t_w, rtol=0, atol=ATOL_WCS_DIRECTION)
