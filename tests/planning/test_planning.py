"""Pose planning (issue 9): information, kinematics, limits, exchange, order, validation.

Known truths: independent reference formulas, the calibration's own covariance on twin-like
data, a textbook D-optimal design, and sensors perturbed to the edge of the nominal's error ball.
"""

import numpy as np
import pytest
from numpy.typing import NDArray

from pipelines.calibration import calibrate, pose_planes
from pipelines.geometry.planes import Plane
from pipelines.geometry.rotation import rotation_matrices
from pipelines.planning import (
    NoiseModel,
    PlanError,
    PlanLimits,
    PlanSettings,
    SensorNominal,
    check_plan_limits,
    design_precision,
    fisher_information,
    plan_sensor,
    predicted_precision,
    reading_bounds_mm,
    translation_about_point_mm,
)
from pipelines.planning.exchange import d_optimal_counts, fedorov_exchange, round_design
from pipelines.planning.grid import paper_pose_grid
from pipelines.planning.kinematics import expected_readings_mm, spot_poses
from pipelines.planning.limits import (
    check_readings,
    check_rotation_limits,
    check_tilt_cap,
    check_travel,
)
from pipelines.planning.order import move_lengths_mm, short_tour
from pipelines.planning.validation import detectable_errors, plan_validation

Array = NDArray[np.float64]
WINDOW_TOL_MM = 1e-9  # readings on the window edge count as inside
SD_RATIO_TOL = 0.15  # predicted vs estimated SD (σ estimated from 2,000 residuals, 5 % noise)
PIVOT_MM = np.array([15.0, -60.0, 110.0])


def _unit(v: list[float]) -> Array:
    a = np.asarray(v, dtype=np.float64)
    return a / np.linalg.norm(a)


def _nominal(sensor_id: str = "S1") -> SensorNominal:
    origin = np.array([18.351, -132.296, 131.764])
    direction = _unit([-0.001, 0.307, -0.949])
    normal = _unit([0.0005, -0.0008, 1.0])
    spot = origin + 2.0 * direction
    return SensorNominal(
        sensor_id, origin, direction, Plane(normal, float(-normal @ spot)), (0.4, 3.6)
    )


def _random_perturbations(
    origin: Array, direction: Array, r_mm: float, theta_deg: float, n: int, seed: int
) -> list[tuple[Array, Array]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        shift = rng.normal(size=3)
        shift *= r_mm / np.linalg.norm(shift)
        axis = np.cross(direction, rng.normal(size=3))
        axis /= np.linalg.norm(axis)
        theta = np.radians(theta_deg)
        tilted = np.cos(theta) * direction + np.sin(theta) * axis
        out.append((origin + shift, tilted))
    return out


# --- information ------------------------------------------------------------------------------


def test_fisher_information_equals_explicit_jacobian_sum() -> None:
    rng = np.random.default_rng(1)
    nominal = _nominal()
    poses = np.column_stack(
        [rng.uniform(-1, 1, (50, 2)), np.zeros(50), rng.uniform(-1, 1, (50, 3))]
    )
    normals, offsets = pose_planes(nominal.plane0, poses[:, :3], poses[:, 3:], PIVOT_MM)
    delta = -(normals @ nominal.origin_mm + offsets) / (normals @ nominal.direction)
    noise = NoiseModel(reading_sigma_um=2.0, translation_sigma_um=0.5, rotation_sigma_urad=5.0)
    # Independent reference: finite-difference Jacobian of f over (O, tangent step of t).
    from pipelines.calibration.constraint import tangent_basis

    basis = tangent_basis(nominal.direction)

    def f(params: Array) -> Array:
        t = nominal.direction + basis @ params[3:]
        t = t / np.linalg.norm(t)
        return normals @ params[:3] + delta * (normals @ t) + offsets

    theta0 = np.concatenate([nominal.origin_mm, np.zeros(2)])
    jac = np.column_stack([(f(theta0 + h) - f(theta0 - h)) / 2e-6 for h in np.eye(5) * 1e-6])
    points = nominal.origin_mm + delta[:, None] * nominal.direction
    lever = np.cross(points - PIVOT_MM, normals)
    var = (
        (2e-3 * (normals @ nominal.direction)) ** 2
        + (0.5e-3) ** 2
        + (5e-6) ** 2 * (lever**2).sum(1)
    )
    reference = (jac / var[:, None]).T @ jac
    got = fisher_information(
        normals, delta, nominal.origin_mm, nominal.direction, pivot_mm=PIVOT_MM, noise=noise
    )
    # central differences on f ≈ 100 mm resolve the Jacobian to about 1e-5 relative
    np.testing.assert_allclose(got, reference, rtol=1e-4, atol=1e-4 * np.abs(reference).max())


def test_predicted_sd_matches_the_calibrations_own_covariance() -> None:
    rng = np.random.default_rng(7)
    nominal = _nominal()
    n = 2000
    poses = np.column_stack(
        [rng.uniform(-3, 3, (n, 2)), np.zeros(n), np.zeros((n, 2)), rng.uniform(-1.2, 1.2, n)]
    )
    normals, offsets = pose_planes(nominal.plane0, poses[:, :3], poses[:, 3:])
    delta = -(normals @ nominal.origin_mm + offsets) / (normals @ nominal.direction)
    delta_noisy = delta + rng.normal(0.0, 2e-3, n)
    result = calibrate(normals, offsets, delta_noisy, method="unweighted")
    noise = NoiseModel(reading_sigma_um=2.0, translation_sigma_um=0.0, rotation_sigma_urad=0.0)
    predicted = predicted_precision(
        fisher_information(normals, delta, nominal.origin_mm, nominal.direction, noise=noise),
        nominal.direction,
        n,
    )
    np.testing.assert_allclose(predicted.sd_origin_um, result.sd_origin_um, rtol=SD_RATIO_TOL)
    assert predicted.sd_direction_deg == pytest.approx(result.sd_direction_deg, rel=SD_RATIO_TOL)


def test_pure_translations_give_an_infinite_bound() -> None:
    nominal = _nominal()
    poses = np.column_stack([np.zeros((20, 5)), np.linspace(-1, 1, 20)])
    precision = design_precision(poses, nominal, (0, 0, 0), NoiseModel())
    assert np.isinf(precision.sd_direction_deg)


# --- kinematics -------------------------------------------------------------------------------


def test_rotation_about_a_point_equals_rotation_about_the_pivot_plus_translation() -> None:
    rng = np.random.default_rng(3)
    angles = rng.uniform(-3, 3, (10, 3))
    rotations = rotation_matrices(np.radians(angles))
    q = np.array([20.0, -130.0, 130.0])
    t_q = rng.uniform(-1, 1, (10, 3))
    translations = translation_about_point_mm(rotations, q, PIVOT_MM, t_q)
    p0 = rng.uniform(-100, 100, (7, 3))
    about_q = np.einsum("kij,mj->kmi", rotations, p0 - q) + q + t_q[:, None, :]
    about_c = (
        np.einsum("kij,mj->kmi", rotations, p0 - PIVOT_MM) + PIVOT_MM + translations[:, None, :]
    )
    np.testing.assert_allclose(about_q, about_c, atol=1e-10)


def test_spot_poses_read_the_target_and_keep_the_body_point_under_the_beam() -> None:
    nominal = _nominal()
    angles = np.array([[3.0, -2.0, 0.0], [0.0, 0.0, 0.0], [-1.0, 2.5, 0.0]])
    targets = np.array([0.5, 2.0, 3.5])
    poses = spot_poses(
        angles, targets, nominal.plane0, nominal.origin_mm, nominal.direction, PIVOT_MM
    )
    got = expected_readings_mm(
        nominal.plane0, poses, nominal.origin_mm, nominal.direction, PIVOT_MM
    )
    np.testing.assert_allclose(got, targets, atol=1e-10)
    rotations = rotation_matrices(np.radians(angles))
    hits = nominal.origin_mm + targets[:, None] * nominal.direction
    body = np.einsum("kji,kj->ki", rotations, hits - PIVOT_MM - poses[:, 3:]) + PIVOT_MM
    np.testing.assert_allclose(body, np.broadcast_to(body[1], body.shape), atol=1e-9)


def test_reading_bounds_hold_every_sensor_in_the_error_ball_and_are_reached() -> None:
    nominal = _nominal()
    rng = np.random.default_rng(5)
    poses = np.column_stack(
        [rng.uniform(-3, 3, (30, 2)), np.zeros(30), rng.uniform(-1, 1, (30, 3))]
    )
    normals, offsets = pose_planes(nominal.plane0, poses[:, :3], poses[:, 3:], PIVOT_MM)
    low, high = reading_bounds_mm(normals, offsets, nominal.origin_mm, nominal.direction, 1.0, 2.0)
    seen_low, seen_high = np.full(30, np.inf), np.full(30, -np.inf)
    for origin, direction in _random_perturbations(
        nominal.origin_mm, nominal.direction, 1.0, 2.0, 400, 9
    ):
        delta = -(normals @ origin + offsets) / (normals @ direction)
        assert np.all(delta >= low - WINDOW_TOL_MM) and np.all(delta <= high + WINDOW_TOL_MM)
        seen_low, seen_high = np.minimum(seen_low, delta), np.maximum(seen_high, delta)
    # Tight: random sensors come within 0.1 mm of the bound (the corners are extreme cases).
    assert np.all(seen_low - low < 0.1) and np.all(high - seen_high < 0.1)


# --- limits -----------------------------------------------------------------------------------


LIMITS = PlanLimits(
    max_tilt_deg=0.6, tilt_limits_deg=(10.0, 10.0, 20.0), travel_mm=(17.0, 17.0, 6.5)
)


def test_limit_checks_name_the_first_breach() -> None:
    poses = np.zeros((3, 6))
    poses[1, 0] = 0.7
    with pytest.raises(
        PlanError, match=r"pose 1: \|alpha\| = 0.7000° exceeds the tilt cap 0.6° \(1 poses\)"
    ):
        check_tilt_cap(poses, LIMITS)
    poses = np.zeros((3, 6))
    poses[2, 2] = 25.0
    with pytest.raises(
        PlanError, match=r"pose 2: \|gamma\| = 25.0000° exceeds the hexapod rotation limit 20.0°"
    ):
        check_rotation_limits(poses, LIMITS)
    poses = np.zeros((3, 6))
    poses[0, 5] = -7.0
    with pytest.raises(
        PlanError, match=r"pose 0: \|n\| = 7.0000 mm exceeds the hexapod travel 6.5 mm"
    ):
        check_travel(poses, LIMITS)
    with pytest.raises(
        PlanError,
        match=r"pose 1: readings may reach \[0.3000, 2.0000\] mm, outside the window "
        r"\[0.4500, 3.5500\] mm",
    ):
        check_readings(np.array([1.0, 0.3]), np.array([2.0, 2.0]), LIMITS)


def test_limits_refuse_settings_no_plan_could_meet() -> None:
    with pytest.raises(PlanError, match=r"max_tilt_deg must be a positive number, got 0\.0"):
        PlanLimits(max_tilt_deg=0.0)
    with pytest.raises(PlanError, match="travel_mm along z must be a positive number"):
        PlanLimits(travel_mm=(1.0, 1.0, -1.0))
    with pytest.raises(PlanError, match=r"reading window .* is empty"):
        PlanLimits(range_mm=(1.0, 1.05))
    with pytest.raises(PlanError, match="poses must be at least 12 per run, got 5"):
        PlanSettings(n_poses=5)


def test_a_window_too_narrow_for_the_nominal_error_is_refused() -> None:
    nominal = SensorNominal(
        "N", _nominal().origin_mm, _nominal().direction, _nominal().plane0, (1.5, 2.5)
    )
    with pytest.raises(PlanError, match="sensor N: no reading fits the window"):
        plan_sensor(nominal, PlanSettings(n_poses=100), PlanLimits(range_mm=(1.5, 2.5)))


@pytest.mark.parametrize(
    ("cap_deg", "travel_mm", "pivot_mm", "seed"),
    [
        (0.6, (17.0, 17.0, 6.5), (0.0, 0.0, 0.0), 0),
        (3.0, (17.0, 17.0, 6.5), (15.0, -60.0, 110.0), 1),
        (3.0, (5.0, 5.0, 3.0), (0.0, 0.0, 0.0), 2),
        (1.5, (17.0, 17.0, 6.5), (0.0, 0.0, 200.0), 3),
    ],
)
def test_every_plan_respects_every_limit_and_reads_in_range_with_a_nominal_1mm_2deg_off(
    cap_deg: float,
    travel_mm: tuple[float, float, float],
    pivot_mm: tuple[float, float, float],
    seed: int,
) -> None:
    nominal = _nominal()
    limits = PlanLimits(
        max_tilt_deg=cap_deg, travel_mm=travel_mm, origin_error_mm=1.0, direction_error_deg=2.0
    )
    plan = plan_sensor(nominal, PlanSettings(n_poses=400, seed=seed), limits, pivot_mm)
    assert plan.poses.shape == (400, 6)
    check_plan_limits(plan.poses, plan.reading_low_mm, plan.reading_high_mm, limits)
    # Independently of the checkers: raw comparisons.
    assert np.all(np.abs(plan.poses[:, :2]) <= cap_deg + 1e-9)
    assert np.all(np.abs(plan.poses[:, 3:]) <= np.asarray(travel_mm) + 1e-9)
    normals, offsets = pose_planes(nominal.plane0, plan.poses[:, :3], plan.poses[:, 3:], pivot_mm)
    low, high = limits.window_mm
    for origin, direction in _random_perturbations(
        nominal.origin_mm, nominal.direction, 1.0, 2.0, 50, seed
    ):
        delta = -(normals @ origin + offsets) / (normals @ direction)
        assert delta.min() >= low - WINDOW_TOL_MM and delta.max() <= high + WINDOW_TOL_MM


# --- the design -------------------------------------------------------------------------------


def test_fedorov_exchange_finds_the_textbook_d_optimal_design() -> None:
    # Quadratic regression on [−1, 1]: D-optimal support {−1, 0, 1} with equal weights.
    x = np.linspace(-1, 1, 21)
    rows = np.column_stack([np.ones_like(x), x, x**2])
    start = np.zeros(21, dtype=np.int64)
    start[[3, 8, 12, 17, 19, 20]] = [1, 1, 1, 1, 1, 1]
    counts, swaps = fedorov_exchange(rows, np.zeros((3, 3)), start)
    assert swaps > 0
    assert counts[0] == 2 and counts[10] == 2 and counts[20] == 2
    counts2, _ = d_optimal_counts(rows, np.zeros((3, 3)), 30)
    assert counts2[0] == counts2[10] == counts2[20] == 10
    assert round_design(np.array([0.5, 0.3, 0.2]), 7).tolist() == [4, 2, 1]


def test_planned_design_beats_the_grid_across_the_beam() -> None:
    nominal = _nominal()
    trusted = PlanLimits(max_tilt_deg=0.6, origin_error_mm=0.1, direction_error_deg=2.0)
    plan = plan_sensor(nominal, PlanSettings(n_poses=2500), trusted)
    assert plan.precision.sd_across_um <= 0.7 * plan.grid_precision.sd_across_um
    wide = plan_sensor(
        nominal, PlanSettings(n_poses=2500), PlanLimits(max_tilt_deg=3.0, origin_error_mm=0.1)
    )
    assert np.all(wide.precision.sd_origin_um <= 2.5)
    assert wide.precision.sd_direction_deg <= 0.08
    # Poses rotate about the nominal spot wherever the travel allows (most at ±3°).
    assert np.mean(wide.about_spot) > 0.8


def test_spread_share_covers_the_reading_and_tilt_ranges() -> None:
    nominal = _nominal()
    plan = plan_sensor(
        nominal, PlanSettings(n_poses=500, spread_fraction=0.2), PlanLimits(max_tilt_deg=2.0)
    )
    spread = plan.spread
    assert spread.sum() == 100
    readings = plan.expected_delta_mm[spread]
    low, high = plan.expected_delta_mm.min(), plan.expected_delta_mm.max()
    # Stratified: every tenth of the reading range holds some spread poses.
    histogram, _ = np.histogram(readings, bins=10, range=(low, high))
    assert np.all(histogram > 0)
    assert np.abs(plan.poses[spread, 0]).max() > 1.6 and np.abs(plan.poses[spread, 1]).max() > 1.6


def test_plans_are_seeded() -> None:
    nominal = _nominal()
    a = plan_sensor(nominal, PlanSettings(n_poses=200, seed=4), LIMITS)
    b = plan_sensor(nominal, PlanSettings(n_poses=200, seed=4), LIMITS)
    c = plan_sensor(nominal, PlanSettings(n_poses=200, seed=5), LIMITS)
    np.testing.assert_array_equal(a.poses, b.poses)
    assert not np.array_equal(a.poses, c.poses)


def test_pose_order_is_shorter_than_the_unordered_list() -> None:
    rng = np.random.default_rng(2)
    poses = np.column_stack(
        [rng.uniform(-3, 3, (200, 2)), np.zeros(200), rng.uniform(-5, 5, (200, 3))]
    )
    tour = short_tour(poses)
    assert sorted(tour.tolist()) == list(range(200))
    assert move_lengths_mm(poses[tour]).sum() < 0.5 * move_lengths_mm(poses).sum()
    # 2-opt only ever shortens the nearest-neighbour tour.
    assert (
        move_lengths_mm(poses[tour]).sum()
        <= move_lengths_mm(poses[short_tour(poses, max_passes=0)]).sum()
    )


def test_pose_order_on_a_line_is_the_straight_run() -> None:
    # Poses on one axis, shuffled: the shortest open tour from home runs straight out (length 10).
    rng = np.random.default_rng(0)
    along = rng.permutation(np.linspace(0.1, 10.0, 100))
    poses = np.column_stack([np.zeros((100, 5)), along])
    tour = short_tour(poses)
    assert move_lengths_mm(poses[tour]).sum() == pytest.approx(10.0)


# --- validation -------------------------------------------------------------------------------


def test_detectable_errors_match_the_closed_form() -> None:
    # t = −z, planes tilted ±θ about y: n_x = ±sin θ, σ_e = σ cos θ; MDE_x = k σ cos θ / (√n sin θ).
    theta = np.radians(0.6)
    n = 40
    signs = np.resize([1.0, -1.0], n)
    normals = np.column_stack([signs * np.sin(theta), np.zeros(n), np.full(n, np.cos(theta))])
    delta = np.full(n, 2.0)
    noise = NoiseModel(reading_sigma_um=2.0, translation_sigma_um=0.0, rotation_sigma_urad=0.0)
    got = detectable_errors(normals, delta, [0, 0, 100.0], [0, 0, -1.0], noise=noise)
    expected = 2.801585 * 2.0 * np.cos(theta) / (np.sqrt(n) * np.sin(theta))
    assert got.o_x_um == pytest.approx(expected, rel=1e-5)
    assert np.isinf(got.o_y_um)


def test_validation_poses_sit_on_the_tilt_cap_and_see_lateral_errors_better_when_it_grows() -> None:
    nominal = _nominal()
    small = plan_validation(nominal, PlanLimits(max_tilt_deg=0.6), PIVOT_MM)
    large = plan_validation(nominal, PlanLimits(max_tilt_deg=3.0), PIVOT_MM)
    assert np.max(np.abs(small.poses[:, :2]), axis=1) == pytest.approx(np.full(8, 0.6))
    assert large.detectable.o_x_um < 0.3 * small.detectable.o_x_um
    assert large.detectable.t_deg < 0.3 * small.detectable.t_deg


def test_grid_reference_is_the_papers_525_poses() -> None:
    grid = paper_pose_grid()
    assert grid.shape == (525, 6)
    assert set(np.round(grid[:, 0], 6)) == {-0.6, -0.3, 0.0, 0.3, 0.6}


def test_planning_imports_neither_polars_nor_prefect() -> None:
    import subprocess
    import sys

    code = (
        "import pipelines.planning, sys; "
        "assert 'polars' not in sys.modules and 'prefect' not in sys.modules"
    )
    completed = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=False, timeout=120
    )
    assert completed.returncode == 0, completed.stderr


D_EFFICIENCY_MIN = 0.9  # "near-optimal": det ratio^(1/5) against a plan made for the true sensor


@pytest.mark.parametrize("cap_deg", [0.6, 3.0])
def test_design_stays_near_optimal_with_a_nominal_1mm_2deg_off(cap_deg: float) -> None:
    nominal = _nominal()
    limits = PlanLimits(max_tilt_deg=cap_deg)
    plan = plan_sensor(nominal, PlanSettings(n_poses=300), limits)

    def log_det(poses: Array, origin: Array, direction: Array) -> float:
        normals, offsets = pose_planes(nominal.plane0, poses[:, :3], poses[:, 3:])
        delta = -(normals @ origin + offsets) / (normals @ direction)
        return float(np.linalg.slogdet(fisher_information(normals, delta, origin, direction))[1])

    for origin, direction in _random_perturbations(
        nominal.origin_mm, nominal.direction, 1.0, 2.0, 2, 1
    ):
        truth = SensorNominal("S1", origin, direction, nominal.plane0, nominal.range_mm)
        best = plan_sensor(truth, PlanSettings(n_poses=300), limits)
        efficiency = np.exp(
            (log_det(plan.poses, origin, direction) - log_det(best.poses, origin, direction)) / 5
        )
        assert efficiency >= D_EFFICIENCY_MIN


def test_robust_reading_interval_ends_put_the_bounds_on_the_window_edges() -> None:
    from pipelines.planning.design import robust_reading_interval, tilt_grid

    nominal = _nominal()
    limits = PlanLimits(max_tilt_deg=3.0, origin_error_mm=0.7, direction_error_deg=1.5)
    tilts = tilt_grid(3.0, 5)
    low, high = robust_reading_interval(tilts, nominal, limits, PIVOT_MM)
    normals, _ = pose_planes(nominal.plane0, tilts, np.zeros_like(tilts), PIVOT_MM)
    along = normals @ nominal.direction
    for target, edge, side in ((low, limits.window_mm[0], 0), (high, limits.window_mm[1], 1)):
        offsets = -(normals @ nominal.origin_mm + target * along)  # the plane reading `target`
        bounds = reading_bounds_mm(normals, offsets, nominal.origin_mm, nominal.direction, 0.7, 1.5)
        np.testing.assert_allclose(bounds[side], edge, atol=1e-9)
