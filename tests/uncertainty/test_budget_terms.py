"""The complete budget's terms, each against a known truth in one fit: instrument-class defaults
for what a dataset does not declare, reading shapes and the pivot through the design's own
sensitivities (against refits), and the residual structure the model does not absorb."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from coverage_twin import run_trial

from pipelines.calibration import calibrate, tangent_basis
from pipelines.calibration.poses import pose_planes
from pipelines.calibration.result import CalibrationResult
from pipelines.calibration.robust import calibrate_robust
from pipelines.iotools import read_dataset
from pipelines.run.uncertainty import sensor_type_b_inputs, type_b_inputs
from pipelines.settings import DEFAULT_LINEARITY_FS_FRACTION, DEFAULT_PLANE_FLATNESS_UM
from pipelines.simulation import SCENARIOS, simulate, write_dataset
from pipelines.simulation.forward import exact_readings_mm
from pipelines.uncertainty.budget import (
    LINEAR_RATIO_LIMIT,
    REFIT_CHANGE_LIMIT,
    SHAPE_BOUNDS,
    STRUCTURE_BOUNDS,
    RunGeometry,
    TypeBInputs,
    _linearise,
    mean_budget,
    origin_u_um,
    reading_shapes,
    refit_change,
    refitted_budget,
    run_budget,
    systematics,
)

#: A refit of the random design moves (O, t) within this share of the linear prediction.
REFIT_RTOL = 0.05
#: A fitted structure amplitude lies within this many standard errors of the truth.
STRUCTURE_SDS = 4.0


@pytest.fixture(scope="module")
def realistic_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    scenario = replace(SCENARIOS["realistic"], repeats=1, monitoring=False, n_validation_poses=0)
    folder = tmp_path_factory.mktemp("twin") / "realistic"
    write_dataset(simulate(scenario, 5), folder)
    return folder


def test_undeclared_inputs_take_their_instrument_class_defaults(realistic_dir: Path) -> None:
    dataset = read_dataset(realistic_dir)
    assert dataset.manifest.uncertainty == {}
    sid = sorted(dataset.sensors)[0]
    inputs = sensor_type_b_inputs(dataset, sid)
    full_scale_mm = dataset.sensors[sid].range_mm[1]
    # ±0.25 % of the full scale 3.6 mm: ±9 µm.
    assert inputs.linearity_um == pytest.approx(DEFAULT_LINEARITY_FS_FRACTION * full_scale_mm * 1e3)
    assert inputs.linearity_um == pytest.approx(9.0)
    assert inputs.plane_form_um == pytest.approx(DEFAULT_PLANE_FLATNESS_UM)
    assert set(inputs.defaulted()) == set(inputs.declared())
    assert inputs.sources["linearity_um"].startswith("default: eddy-current sensor class")


def test_a_declared_input_wins_over_its_default(realistic_dir: Path) -> None:
    dataset = read_dataset(realistic_dir)
    sid = sorted(dataset.sensors)[0]
    declared = TypeBInputs(linearity_um=12.0, sources={"linearity_um": "dataset.toml"})
    inputs = sensor_type_b_inputs(dataset, sid, declared)
    assert inputs.linearity_um == 12.0
    assert "linearity_um" not in inputs.defaulted()
    assert "plane_form_um" in inputs.defaulted()
    # the twin that declares its sources declares a switched-off one as 0: nothing defaulted
    noise_only = simulate(replace(SCENARIOS["noise-only"], repeats=1, monitoring=False), 3)
    assert noise_only.manifest["uncertainty"]["linearity_um"] == 0.0


def test_legendre_bounds_are_the_largest_coefficients_of_a_bounded_error() -> None:
    # b_k = (2k + 1)/2 ∫|P_k|: 1, 3/2, 1.9245 (= 10/(3√3)), 2.275; a sign-of-P_k error reaches it.
    np.testing.assert_allclose(SHAPE_BOUNDS, [1.0, 1.5, 10 / (3 * np.sqrt(3)), 2.275], rtol=1e-4)
    w = np.linspace(-1.0, 1.0, 400_001)
    shapes = reading_shapes(w, (-1.0, 1.0))
    for k in range(4):
        error = np.sign(shapes[:, k])  # |e| ≤ 1
        coefficient = (2 * k + 1) / 2 * np.trapezoid(error * shapes[:, k], w)
        assert coefficient == pytest.approx(SHAPE_BOUNDS[k], rel=1e-3)


def exact_fit(seed: int) -> tuple[CalibrationResult, RunGeometry]:
    """A random-design run refitted on its exact readings (no residuals: dθ/dp is exact)."""
    trial = run_trial(np.random.default_rng(seed), "unweighted")
    geometry = trial.geometry
    normals, offsets = pose_planes(geometry.plane0, geometry.angles_deg, geometry.translations_mm)
    delta = exact_readings_mm(trial.result.origin_mm, trial.result.direction, normals, offsets)
    return calibrate(normals, offsets, delta, method="unweighted"), geometry


@pytest.mark.parametrize("order", [1, 2, 3])
def test_reading_shape_sensitivity_matches_a_refit(order: int) -> None:
    # Add the shape P_k at amplitude c to the readings and refit: (O, t) moves by the linearity
    # loading's column k scaled by c / (b_k a/√3).
    base, geometry = exact_fit(10 + order)
    budget = run_budget(base, geometry, TypeBInputs(linearity_um=3.0))
    amplitude_mm = 1e-4  # 0.1 µm: the estimate is linear in it to 1 %; at 1 µm no longer
    delta = np.asarray(base.delta_mm)
    shape = reading_shapes(delta, geometry.reading_window_mm)[:, order]
    normals, offsets = pose_planes(geometry.plane0, geometry.angles_deg, geometry.translations_mm)
    refit = calibrate(normals, offsets, delta + amplitude_mm * shape, method="unweighted")
    change = np.hstack([refit.origin_mm - base.origin_mm, refit.direction - base.direction])
    column = budget.common["linearity"][:, order]
    predicted = column * amplitude_mm / (SHAPE_BOUNDS[order] * 3e-3 / np.sqrt(3.0))
    sign = np.sign(change @ predicted)
    np.testing.assert_allclose(sign * change, predicted, rtol=REFIT_RTOL, atol=1e-10)


def test_pivot_sensitivity_matches_a_refit() -> None:
    # Refit with the planes turned about a pivot 10 µm off along x: the pivot loading's x column
    # scaled by 10 µm / u predicts the change.
    base, geometry = exact_fit(21)
    budget = run_budget(base, geometry, TypeBInputs(pivot_um=10.0))
    moved_mm = np.array([0.01, 0.0, 0.0])
    normals, offsets = pose_planes(
        geometry.plane0, geometry.angles_deg, geometry.translations_mm, moved_mm
    )
    refit = calibrate(normals, offsets, np.asarray(base.delta_mm), method="unweighted")
    change = np.hstack([refit.origin_mm - base.origin_mm, refit.direction - base.direction])
    predicted = budget.common["pivot"][:, 0] * 0.01 / 10e-3
    sign = np.sign(change @ predicted)
    np.testing.assert_allclose(sign * change, predicted, rtol=REFIT_RTOL, atol=1e-10)


def test_form_modes_are_bounded_by_the_patch() -> None:
    # The height mode is PV/2 everywhere; a slope over the swept patch s is PV/2 · π s/L at most.
    trial = run_trial(np.random.default_rng(5), "unweighted")
    inputs = TypeBInputs(plane_form_um=2.0, plane_patch_half_mm=50.0)
    found = systematics(trial.result, trial.geometry, inputs)
    modes_um = found.form_modes_mm * 1e3
    np.testing.assert_allclose(modes_um[:, 0], 1.0)
    back = _linearise(trial.result, trial.geometry).back
    arms = (back - back.mean(axis=0)) @ tangent_basis(trial.geometry.plane0.normal)
    spans_mm = np.max(np.abs(arms), axis=0)
    # each slope reaches its bound PV/2 · π s/L at the patch's edge
    np.testing.assert_allclose(np.max(np.abs(modes_um[:, 1:3]), axis=0), np.pi * spans_mm / 50.0)


def test_residual_structure_estimates_a_cubic_the_model_cannot_absorb() -> None:
    # A cubic of 4 µm over the readings' span that no term of the fit holds: the residual
    # structure names order 3 with that amplitude, and the budget carries it.
    rng = np.random.default_rng(31)
    clean = run_trial(rng, "unweighted", inputs=TypeBInputs())
    geometry = clean.geometry
    delta = np.asarray(clean.result.delta_mm)
    span = (float(delta.min()), float(delta.max()))
    truth_um = 4.0
    cubic = reading_shapes(delta, span, 3)[:, 3] * truth_um * 1e-3
    normals, offsets = pose_planes(geometry.plane0, geometry.angles_deg, geometry.translations_mm)
    bent = calibrate(normals, offsets, delta + cubic, method="unweighted")
    found = systematics(bent, geometry, TypeBInputs())
    assert 3 in found.structure_orders
    k = found.structure_orders.index(3)
    assert abs(abs(found.structure_mm[k]) * 1e3 - truth_um) <= STRUCTURE_SDS * (
        found.structure_sd_mm[k] * 1e3
    )
    assert "residual_structure" in run_budget(bent, geometry, TypeBInputs()).common
    # the clean fit has no structure beyond its noise
    assert systematics(clean.result, geometry, TypeBInputs()).structure_orders == ()


def test_the_budget_of_a_dataset_names_its_defaulted_inputs(realistic_dir: Path) -> None:
    dataset = read_dataset(realistic_dir)
    declared = type_b_inputs(dataset)
    assert declared.defaulted() == ()
    sid = sorted(dataset.sensors)[0]
    assert "pivot_um" in sensor_type_b_inputs(dataset, sid, declared).defaulted()


@pytest.mark.parametrize("seed", [30, 47])
def test_residual_structure_is_capped_by_the_class_or_the_residuals(seed: int) -> None:
    # A robust fit of a small random design with a ±12 µm sine non-linearity: a shape seen
    # through a small remainder of itself, or a sample beyond Tukey's inflection (ψ′ < 0),
    # made the structure's amplitude run away (seed 47: u(O) = 126 mm, the true error 0.74 mm).
    # Each amplitude now stays within b_k max(a, the largest |residual| / |n · t|).
    rng = np.random.default_rng(seed)
    poses, per_pose = int(rng.integers(12, 40)), int(rng.integers(1, 4))
    trial = run_trial(
        rng, "unweighted", poses=poses, samples_per_pose=per_pose, inputs=TypeBInputs()
    )
    geometry = trial.geometry
    delta = np.asarray(trial.result.delta_mm)
    phase, cycles = rng.uniform(0, 2 * np.pi), rng.uniform(0.5, 3)
    error_mm = 12e-3 * np.sin(2 * np.pi * cycles * (delta - 0.4) / 3.2 + phase)
    normals, offsets = pose_planes(geometry.plane0, geometry.angles_deg, geometry.translations_mm)
    fitted = calibrate_robust(normals, offsets, delta + error_mm)
    inputs = TypeBInputs(linearity_um=9.0)
    found = systematics(fitted, geometry, inputs)
    along = np.abs(normals @ fitted.direction)
    largest_mm = max(9e-3, float(np.max(np.abs(fitted.residuals_um) * 1e-3 / along)))
    sizes = np.hypot(found.structure_mm, found.structure_sd_mm)
    assert np.all(sizes <= STRUCTURE_BOUNDS[list(found.structure_orders)] * largest_mm * 1.0001)
    budget = run_budget(fitted, geometry, inputs)
    assert np.max(origin_u_um(budget.covariance)) < 1e4  # µm: was 1.3e5 at seed 47


def test_refits_replace_the_linear_loading_where_the_fit_is_not_linear() -> None:
    # A random-design run (exact readings: μ = 0). With a 0.01 µm linearity bound the estimate
    # is linear: the curvature ratio is far below its limit, and the refits' odd parts (over
    # √3) are the linear loading, and u does not move. At 3 µm a shape at its bound adds a
    # multiplier beside t's weakest information (the ratio passes the limit) and a refit with
    # P_2 at its bound moves O by far more than dθ/dp predicts: the refitted loading follows
    # the refit, and u moves by more than REFIT_CHANGE_LIMIT (the design is not linear).
    base, geometry = exact_fit(12)

    def refit(normals: np.ndarray, offsets: np.ndarray, delta: np.ndarray) -> CalibrationResult:
        return calibrate(normals, offsets, delta, method="unweighted")

    tiny = TypeBInputs(linearity_um=0.01)
    linear = run_budget(base, geometry, tiny)
    assert linear.curvature_ratio < 0.01 * LINEAR_RATIO_LIMIT and linear.linear
    refitted = refitted_budget(linear, base, geometry, tiny, refit)
    assert refitted.refitted
    odd, even = np.split(refitted.common["linearity"], 2, axis=1)
    np.testing.assert_allclose(odd, linear.common["linearity"], rtol=REFIT_RTOL, atol=1e-9)
    assert np.linalg.norm(even) < 0.01 * np.linalg.norm(odd)
    assert refit_change(linear, refitted) < 1.01
    wide = TypeBInputs(linearity_um=3.0)
    flagged = run_budget(base, geometry, wide)
    assert flagged.curvature_ratio > LINEAR_RATIO_LIMIT and not flagged.linear
    again = refitted_budget(flagged, base, geometry, wide, refit)
    assert again.linear
    change = refit_change(flagged, again)
    assert change > 2 * REFIT_CHANGE_LIMIT
    # a budget that was not refitted holds on this design only where its refits moved u little
    assert not replace(flagged, refit_change=change).linear
    assert replace(flagged, refit_change=1.1).linear
    normals, offsets = pose_planes(geometry.plane0, geometry.angles_deg, geometry.translations_mm)
    delta = np.asarray(base.delta_mm)
    bound_mm = SHAPE_BOUNDS[2] * 3e-3
    moved = refit(
        normals, offsets, delta + bound_mm * reading_shapes(delta, geometry.reading_window_mm)[:, 2]
    )
    change_mm = np.asarray(moved.origin_mm) - np.asarray(base.origin_mm)
    odd, even = np.split(again.common["linearity"], 2, axis=1)
    predicted_mm = odd[:3, 2] * np.sqrt(3.0) + even[:3, 2] * np.sqrt(5.0)
    np.testing.assert_allclose(change_mm, predicted_mm, rtol=1e-9, atol=1e-12)
    linear_mm = flagged.common["linearity"][:3, 2] * np.sqrt(3.0)
    assert np.max(np.abs(change_mm)) > 10 * np.max(np.abs(linear_mm))
    # the mean of a refitted and a linear run pads the linear loading with zero even parts
    mean = mean_budget([again, flagged])
    assert mean.common["linearity"].shape == (6, 8) and not mean.refitted
    assert np.isnan(mean.refit_change)  # neither run carries a design's refit change
    tagged = mean_budget([replace(again, refit_change=change), flagged])
    assert tagged.refit_change == change
