"""The Type B budget: known answers, sensitivities against refits, and coverage on a twin with only
declared error sources (CPCS and WCS, both methods)."""

from dataclasses import replace

import numpy as np
import pytest
from calibration_twin import angle_deg
from coverage_twin import (
    DIRECTION,
    INPUTS,
    ORIGIN_MM,
    register_trial,
    run_trial,
    true_transform,
)

from pipelines.calibration import calibrate
from pipelines.calibration.poses import pose_planes
from pipelines.calibration.result import Method
from pipelines.geometry.planes import Plane
from pipelines.uncertainty.budget import (
    Budget,
    TypeBInputs,
    direction_u_deg,
    mean_budget,
    origin_u_um,
    repeat_consistency,
    run_budget,
    wcs_budget,
)


@pytest.mark.parametrize("method", ["unweighted", "weighted"])
def test_a_reading_offset_moves_o_along_t_by_hand(method: Method) -> None:
    # A constant reading error c is absorbed exactly by O → O − c t (Eq. 15: n·(O + (δ + c) t)
    # = n·((O + c t) + δ t)), t unchanged, for any weights: the offset column of the linearity
    # loading must be ∓ (a/√3) t in O and 0 in t.
    trial = run_trial(np.random.default_rng(3), method)
    inputs = TypeBInputs(linearity_um=6.0)
    budget = run_budget(trial.result, trial.geometry, inputs)
    offset_column = budget.common["linearity"][:, 0]
    u_mm = 6.0e-3 / np.sqrt(3.0)
    sign = np.sign(offset_column[:3] @ trial.result.direction)
    np.testing.assert_allclose(offset_column[:3], sign * u_mm * trial.result.direction, atol=1e-12)
    np.testing.assert_allclose(offset_column[3:], 0.0, atol=1e-12)


@pytest.mark.parametrize("method", ["unweighted", "weighted"])
def test_plane_sensitivity_matches_a_refit(method: Method) -> None:
    # Shift the pose-0 plane by h along its normal and refit: the change of (O, t) equals the
    # loading's offset column scaled by h / u_d (linearisation, implicit-function theorem).
    trial = run_trial(np.random.default_rng(4), method)
    geometry = trial.geometry
    budget = run_budget(trial.result, geometry, TypeBInputs(plane_offset_um=1.0))
    shift_mm = 1e-3  # 1 µm: well above the solver's resolution along weak directions
    plane = geometry.plane0
    moved = Plane(normal=plane.normal, offset_mm=plane.offset_mm - shift_mm)
    normals, offsets = pose_planes(moved, geometry.angles_deg, geometry.translations_mm)
    refit = calibrate(
        normals,
        offsets,
        np.asarray(trial.result.delta_mm),
        method=method,
        epsilon_mm=trial.result.epsilon_mm if method == "weighted" else None,
    )
    change = np.hstack(
        [refit.origin_mm - trial.result.origin_mm, refit.direction - trial.result.direction]
    )
    predicted = budget.common["plane"][:, 2] * shift_mm / 1e-3
    sign = np.sign(change @ predicted)
    np.testing.assert_allclose(sign * change, predicted, rtol=0.05, atol=1e-9)


def test_mean_of_repeats_averages_random_parts_but_not_common_mode() -> None:
    type_a = np.diag([4.0, 4.0, 4.0, 1.0, 1.0, 0.0])
    loading = np.zeros((6, 1))
    loading[2, 0] = 3.0
    single = Budget(type_a=type_a, random={"hexapod": type_a}, common={"plane": loading})
    mean = mean_budget([single, single, single, single])
    np.testing.assert_allclose(mean.type_a, type_a / 4)
    np.testing.assert_allclose(mean.random["hexapod"], type_a / 4)
    np.testing.assert_allclose(mean.common["plane"], loading)
    assert mean.covariance[2, 2] == pytest.approx(4.0 / 4 + 4.0 / 4 + 9.0)


def test_repeat_consistency_is_chi2_distributed_for_honest_runs() -> None:
    rng = np.random.default_rng(8)
    trials = [
        run_trial(rng, "unweighted", inputs=replace(INPUTS, plane_normal_urad=0.0))
        for _ in range(4)
    ]
    # Runs of the same set-up with independent plane draws are not "repeats"; use plane-free
    # inputs so the runs differ only by their random errors.
    test = repeat_consistency(
        [t.result.origin_mm for t in trials],
        [t.result.direction for t in trials],
        [t.budget for t in trials],
    )
    assert test is not None and test.dof == 15
    assert test.consistent, test


def test_repeat_consistency_flags_scatter_beyond_the_prediction() -> None:
    rng = np.random.default_rng(9)
    trials = [run_trial(rng, "unweighted") for _ in range(4)]
    shifted = [t.result.origin_mm + np.array([0.0, 0.0, 0.05 * i]) for i, t in enumerate(trials)]
    test = repeat_consistency(
        shifted, [t.result.direction for t in trials], [t.budget for t in trials]
    )
    assert test is not None and not test.consistent


FITS = 400  # ≥ 200 as the issue asks; 400 halves the coverage estimate's variance (SE 1.1 %)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["unweighted", "weighted"])
def test_coverage_with_only_declared_sources(method: Method) -> None:
    truth = true_transform()
    origin_w, direction_w = truth.apply_points(ORIGIN_MM), truth.apply_directions(DIRECTION)
    covered = {"cpcs": np.zeros(3), "wcs": np.zeros(3)}
    t_covered = {"cpcs": 0, "wcs": 0}
    for seed in range(FITS):
        rng = np.random.default_rng(seed)
        trial = run_trial(rng, method)
        registration = register_trial(rng)
        budgets = {
            "cpcs": (trial.budget, trial.result.origin_mm, trial.result.direction),
            "wcs": (
                wcs_budget(
                    trial.budget,
                    trial.result.origin_mm,
                    trial.result.direction,
                    registration.cpcs2wcs,
                    registration.covariance,
                ),
                registration.cpcs2wcs.apply_points(trial.result.origin_mm),
                registration.cpcs2wcs.apply_directions(trial.result.direction),
            ),
        }
        truths = {"cpcs": (ORIGIN_MM, DIRECTION), "wcs": (origin_w, direction_w)}
        for frame, (budget, origin, direction) in budgets.items():
            covariance = budget.covariance
            error_um = np.abs(origin - truths[frame][0]) * 1e3
            covered[frame] += error_um <= 1.96 * origin_u_um(covariance)
            angle = angle_deg(direction, truths[frame][1])
            t_covered[frame] += angle <= 1.73 * direction_u_deg(covariance)
    for frame in ("cpcs", "wcs"):
        fraction = covered[frame] / FITS
        assert np.all((fraction >= 0.93) & (fraction <= 0.97)), (frame, fraction)
        assert 0.91 <= t_covered[frame] / FITS <= 0.98, (frame, t_covered[frame] / FITS)
