"""Metamorphic relations: a rigid motion of the whole set-up moves the result with it; sample order
does not matter."""

import numpy as np
import pytest
from calibration_twin import PAPER_BUDGET, SENSORS, angle_deg, simulate

from pipelines.calibration import Method, calibrate
from pipelines.geometry.rotation import rotation_matrices
from pipelines.simulation.poses import paper_pose_grid

ATOL_INVARIANT_ORIGIN_MM = 1e-9  # 1 pm
ATOL_INVARIANT_DIRECTION_DEG = 1e-9
ATOL_PERMUTED_MM = 1e-9


@pytest.mark.parametrize("method", ["unweighted", "weighted"])
@pytest.mark.parametrize("name", sorted(SENSORS))
def test_rigid_motion_of_the_set_up_moves_the_result(method: Method, name: str) -> None:
    sensor = SENSORS[name]
    normals, offsets, delta = simulate(
        sensor,
        paper_pose_grid(),
        np.random.default_rng(9),
        PAPER_BUDGET,
        pivot_mm=(5.0, -3.0, 120.0),
    )
    before = calibrate(normals, offsets, delta, method=method)
    rotation = rotation_matrices(np.radians([23.0, -41.0, 117.0]))[0]
    translation_mm = np.array([250.0, -80.0, 35.0])
    # p' = R p + T: a plane n·p + d = 0 becomes (R n)·p' + d − (R n)·T = 0; readings are unchanged.
    moved_normals = normals @ rotation.T
    moved_offsets = offsets - moved_normals @ translation_mm
    after = calibrate(moved_normals, moved_offsets, delta, method=method)
    np.testing.assert_allclose(
        after.origin_mm,
        rotation @ before.origin_mm + translation_mm,
        rtol=0,
        atol=ATOL_INVARIANT_ORIGIN_MM,
    )
    assert angle_deg(after.direction, rotation @ before.direction) < ATOL_INVARIANT_DIRECTION_DEG
    np.testing.assert_allclose(after.residuals_um, before.residuals_um, rtol=0, atol=1e-6)
    np.testing.assert_allclose(
        after.sd_origin_um,
        np.sqrt(np.diag(rotation @ before.covariance[:3, :3] @ rotation.T)) * 1e3,
        rtol=1e-6,
    )
    assert after.sd_direction_deg == pytest.approx(before.sd_direction_deg, rel=1e-6)
    assert after.epsilon_mm == pytest.approx(before.epsilon_mm, rel=1e-9)


@pytest.mark.parametrize("method", ["unweighted", "weighted"])
def test_sample_order_changes_nothing(method: Method) -> None:
    sensor = SENSORS["table2"]
    normals, offsets, delta = simulate(
        sensor, paper_pose_grid(), np.random.default_rng(4), PAPER_BUDGET
    )
    order = np.random.default_rng(5).permutation(delta.size)
    first = calibrate(normals, offsets, delta, method=method)
    second = calibrate(normals[order], offsets[order], delta[order], method=method)
    np.testing.assert_allclose(second.origin_mm, first.origin_mm, rtol=0, atol=ATOL_PERMUTED_MM)
    assert angle_deg(second.direction, first.direction) < 1e-9
    np.testing.assert_array_equal(second.weights, first.weights[order])
    np.testing.assert_allclose(second.residuals_um, first.residuals_um[order], rtol=0, atol=1e-6)
