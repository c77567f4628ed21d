"""A run's pose quantities are computed once on its RunGeometry and shared by every method's
budget: shared or fresh, the budgets are the same, and the cached arrays are those of
pose_planes / pose_groups, read-only. The budget's own pseudo-inverse is numpy's, bit for bit."""

from dataclasses import replace

import numpy as np
import pytest
from coverage_twin import INPUTS, run_trial

from pipelines.calibration import calibrate
from pipelines.calibration.constraint import tangent_basis
from pipelines.calibration.poses import pose_planes
from pipelines.uncertainty.budget import (
    Budget,
    _hermitian_pinv,
    _hexapod_sensitivities,
    _linearise,
    pose_groups,
    run_budget,
)


def _same(a: Budget, b: Budget) -> None:
    np.testing.assert_array_equal(a.covariance, b.covariance)
    for parts_a, parts_b in ((a.random, b.random), (a.common, b.common)):
        assert parts_a.keys() == parts_b.keys()
        for name in parts_a:
            np.testing.assert_array_equal(parts_a[name], parts_b[name])


def test_the_cached_pose_quantities_are_pose_planes_and_pose_groups() -> None:
    geometry = run_trial(np.random.default_rng(11), "weighted").geometry
    normals, offsets = pose_planes(
        geometry.plane0, geometry.angles_deg, geometry.translations_mm, geometry.pivot_mm
    )
    np.testing.assert_array_equal(geometry.pose_planes[0], normals)
    np.testing.assert_array_equal(geometry.pose_planes[1], offsets)
    np.testing.assert_array_equal(geometry.pose_normals, normals)
    np.testing.assert_array_equal(
        geometry.pose_ids, pose_groups(geometry.angles_deg, geometry.translations_mm)
    )
    np.testing.assert_array_equal(geometry.plane_basis, tangent_basis(geometry.plane0.normal))
    for shared in (geometry.rotations, geometry.pose_normals, geometry.pose_ids):
        with pytest.raises(ValueError):
            shared[0] = 0


def test_one_geometry_shared_by_the_methods_gives_each_method_its_own_budget() -> None:
    trial = run_trial(np.random.default_rng(12), "weighted")
    shared = trial.geometry
    normals, offsets = shared.pose_planes
    delta = np.asarray(trial.result.delta_mm)
    for method in ("unweighted", "weighted"):
        result = calibrate(normals, offsets, delta, method=method)
        fresh = replace(shared)  # a new geometry: nothing cached
        _same(run_budget(result, shared, INPUTS), run_budget(result, fresh, INPUTS))


def test_the_same_pose_correlation_is_the_sum_over_each_pose() -> None:
    # random["hexapod"] = S (Σ_poses g_k g_kᵀ − Σ_i g_i g_iᵀ) Sᵀ with g = (W J)_iᵀ s_i summed
    # over a pose's samples (module docstring of budget), written out pose by pose here
    trial = run_trial(np.random.default_rng(13), "weighted", samples_per_pose=4)
    lin = _linearise(trial.result, trial.geometry)
    u_rot, u_tr = INPUTS.hexapod_rotation_urad * 1e-6, INPUTS.hexapod_translation_um * 1e-3
    per_pose = _hexapod_sensitivities(lin, trial.geometry.plane0.normal, u_rot, u_tr)
    ids = trial.geometry.pose_ids
    full = np.zeros((lin.weighted.shape[1],) * 2)
    own = np.zeros_like(full)
    for pose in np.unique(ids):
        parts = [np.outer(lin.weighted[i], per_pose[i]) for i in np.flatnonzero(ids == pose)]
        g = np.sum(parts, axis=0)
        full += g @ g.T
        own += np.sum([part @ part.T for part in parts], axis=0)
    expected = lin.solve_map @ (full - own) @ lin.solve_map.T
    values, vectors = np.linalg.eigh(0.5 * (expected + expected.T))
    expected = (vectors * np.clip(values, 0.0, None)) @ vectors.T
    found = trial.budget.random["hexapod"]
    np.testing.assert_allclose(found, expected, rtol=1e-9, atol=1e-12 * np.abs(expected).max())
    single = run_trial(np.random.default_rng(13), "weighted", samples_per_pose=1)
    assert "hexapod" not in single.budget.random  # one sample per pose: nothing to add
    assert "hexapod" in single.budget.in_type_a


def test_the_structure_pseudo_inverse_is_numpys_bit_for_bit() -> None:
    rng = np.random.default_rng(14)
    for size in range(1, 7):
        for collinear in (False, True):
            x = rng.normal(size=(40, size))
            if collinear and size > 1:  # a shape the fit made collinear with another
                x[:, -1] = 2.0 * x[:, 0] + 1e-10 * rng.normal(size=40)
            m = x.T @ x
            m = m / np.outer(np.sqrt(np.diag(m)), np.sqrt(np.diag(m)))
            expected = np.linalg.pinv(m, rcond=1e-8, hermitian=True)
            np.testing.assert_array_equal(_hermitian_pinv(m, 1e-8), expected)
