"""The design criterion (planning/criterion.py): robust's model and the weakest direction.

Known truths: the swap gain against tr(W M⁻¹) recomputed from scratch, the Schur complement
against the inverse's leading block, and on a fixed small case the predicted weakest SD of the
new criterion against the D-optimal design of the paper's five degrees of freedom.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pipelines.geometry.planes import Plane
from pipelines.planning import PlanLimits, PlanSettings, SensorNominal, plan_sensor
from pipelines.planning.criterion import DesignCriterion, criterion_weights
from pipelines.planning.design import design_precision
from pipelines.planning.exchange import l_swap_gains
from pipelines.planning.information import marginal_information

GAIN_REL_TOL = 1e-8  # the closed-form swap gain vs the direct difference (rounding only)
WEAKEST_GAIN = 0.05  # the new criterion's weakest scaled SD is at least 5 % below D-optimal's


def _nominal() -> SensorNominal:
    origin = np.array([18.351, -132.296, 131.764])
    direction = np.array([-0.001, 0.307, -0.949])
    direction /= np.linalg.norm(direction)
    normal = np.array([0.0005, -0.0008, 1.0])
    normal /= np.linalg.norm(normal)
    spot = origin + 2.0 * direction
    return SensorNominal("S1", origin, direction, Plane(normal, float(-normal @ spot)), (0.4, 3.6))


def test_swap_gain_is_the_decrease_of_the_criterion() -> None:
    rng = np.random.default_rng(3)
    rows = rng.normal(size=(40, 8))
    counts = rng.integers(0, 4, size=40)
    counts[:10] = np.maximum(counts[:10], 1)
    moment = (rows.T * counts) @ rows + np.eye(8) * 0.1
    weights = np.diag([1.0, 2.0, 0.5, 3.0, 3.0, 0.0, 0.0, 0.0])
    inverse = np.linalg.inv(moment)
    support = np.flatnonzero(counts > 0)
    gains = l_swap_gains(rows, inverse, weights, support)
    before = np.trace(weights @ inverse)
    for i_local, i in enumerate(support[:6]):
        for j in (0, 7, 25, 39):
            after = moment - np.outer(rows[i], rows[i]) + np.outer(rows[j], rows[j])
            direct = before - np.trace(weights @ np.linalg.inv(after))
            assert gains[i_local, j] == pytest.approx(direct, rel=GAIN_REL_TOL, abs=1e-12)


def test_marginal_information_is_the_inverse_of_the_covariance_block() -> None:
    rng = np.random.default_rng(4)
    rows = rng.normal(size=(50, 8)) * np.array([1, 1, 1, 10, 10, 1e-2, 1e-3, 1e-4])
    information = rows.T @ rows
    expected = np.linalg.inv(np.linalg.inv(information)[:5, :5])
    assert np.allclose(marginal_information(information), expected, rtol=1e-8)


def test_criterion_refuses_an_unknown_kind() -> None:
    with pytest.raises(ValueError, match=r"criterion must be one of .* got 'e-optimal'"):
        DesignCriterion(kind="e-optimal")  # type: ignore[arg-type]


def test_weakest_criterion_lowers_the_predicted_weakest_sd_against_d_optimal() -> None:
    """Fixed case: ±3°, 600 poses, a 0.05 mm / 0.1° ball (a second stage's). Both designs are
    judged by the bound of robust's model (the characteristic of order 3 marginalised); the
    figure is the larger of SD across / 3 µm and SD of t / 0.08° (the goals the request states;
    the weakest direction in units of its goal): D-optimal 1.44 (across), the new criterion
    1.31 when this test was written."""
    nominal = _nominal()
    limits = PlanLimits(max_tilt_deg=3.0, origin_error_mm=0.05, direction_error_deg=0.1)
    base = PlanSettings(n_poses=600)
    criterion = DesignCriterion(target_sd_um=3.0, target_t_deg=0.08)  # the goals stated
    figures = {}
    for name, chosen in (
        ("d-optimal 5-DOF", DesignCriterion(kind="d-optimal", characteristic_order=0)),
        ("weakest", criterion),
    ):
        plan = plan_sensor(nominal, replace(base, criterion=chosen), limits)
        bound = design_precision(
            plan.poses, nominal, np.zeros(3), base.noise, characteristic_order=3
        )
        figures[name] = max(
            bound.sd_across_um / criterion.target_sd_um,
            bound.sd_direction_deg / criterion.target_t_deg,
        )
    assert figures["weakest"] <= (1.0 - WEAKEST_GAIN) * figures["d-optimal 5-DOF"], figures


def test_weights_put_t_in_units_of_its_goal() -> None:
    t = np.array([0.0, 0.0, 1.0])
    w = criterion_weights(t, DesignCriterion(target_sd_um=2.0, target_t_deg=0.05))
    assert w.shape == (8, 8)
    assert w[0, 0] == pytest.approx(1 / 0.002**2)
    assert w[3, 3] == pytest.approx(1 / np.radians(0.05) ** 2)
    assert w[2, 2] == pytest.approx(1 / 0.02**2)  # along the beam: ALONG_SCALE × s_O
    assert w[5, 5] == pytest.approx(1 / 0.001**2)  # c_1 at h = 1 mm: TERM_SCALE_UM


PREDICTION_FACTOR = 4.0  # error vs the plan's own bound: 1 run per sensor, plus form error


@pytest.mark.slow
def test_robust_on_a_weakest_plan_stays_within_the_plans_bound_on_the_twin(tmp_path: Path) -> None:
    """Twin with a ±12 µm sine non-linearity, CAD tolerance 0.87 mm / 1° stated, ±3°, 1,000
    poses. Every sensor the ball covers (its truth within 0.87 mm and 1° of the nominal) gets an
    identified characteristic (robust refuses no order below 1) and O across the beam and t
    within PREDICTION_FACTOR × the plan's predicted SD for robust's model (worst over the ball)."""
    import dataclasses
    import json

    import polars as pl

    from pipelines.cli.plan import simulate_planned, software
    from pipelines.iotools.plans import RequestOverrides, read_plan_request, write_plan
    from pipelines.planning.request import make_plan
    from pipelines.run import run_dataset
    from pipelines.simulation import SCENARIOS, simulate, write_dataset

    base = SCENARIOS["planning"]
    scenario = dataclasses.replace(
        base, errors=dataclasses.replace(base.errors, nonlinearity_um=12.0, saturation=False)
    )
    seed = 41
    sim = simulate(scenario, seed)
    request = tmp_path / "request"
    write_dataset(sim, request)
    with (request / "dataset.toml").open("a") as handle:
        handle.write(
            "\n[plan]\nvalidation_poses = 0\norigin_error_mm = 0.87\ndirection_error_deg = 1.0\n"
        )
    plan_request, _ = read_plan_request(
        request, RequestOverrides(poses=1000, max_tilt_deg=3.0, seed=seed)
    )
    plan = make_plan(plan_request, cap_curve=False)
    write_plan(plan, tmp_path / "plan", software())
    planned = simulate_planned(scenario, seed, tmp_path / "plan")
    write_dataset(planned, tmp_path / "acq")
    outcome = run_dataset(tmp_path / "acq", tmp_path / "out")
    assert outcome.results_dir is not None
    run = json.loads((outcome.results_dir / "run.json").read_text())
    cal = pl.read_csv(outcome.results_dir / "calibration.csv").filter(
        (pl.col("frame") == "cpcs") & (pl.col("method") == "robust")
    )
    checked = 0
    for nominal in plan_request.sensors:
        sid = nominal.sensor_id
        truth = planned.truth["sensors"][sid]
        o_true = np.asarray(truth["origin_cpcs_mm"])
        t_true = np.asarray(truth["direction_cpcs"])
        off_deg = np.degrees(np.arccos(np.clip(nominal.direction @ t_true, -1.0, 1.0)))
        if np.linalg.norm(o_true - nominal.origin_mm) > 0.87 or off_deg > 1.0:
            continue  # outside the stated tolerance: the plan promises nothing for it
        checked += 1
        assert min(run["sensors"][sid]["robust"]["characteristic_orders"]) >= 1, sid
        row = cal.filter(pl.col("sensor_id") == sid).row(0, named=True)
        error = np.array([row["o_x_mm"], row["o_y_mm"], row["o_z_mm"]]) - o_true
        across_um = float(np.linalg.norm(error - (error @ t_true) * t_true)) * 1e3
        t = np.array([row["t_x"], row["t_y"], row["t_z"]])
        angle_deg = float(np.degrees(np.arccos(np.clip(t @ t_true / np.linalg.norm(t), -1, 1))))
        bound = plan.sensors[sid].worst_precision
        assert across_um <= PREDICTION_FACTOR * bound.sd_across_um, (sid, across_um, bound)
        assert angle_deg <= PREDICTION_FACTOR * bound.sd_direction_deg, (sid, angle_deg, bound)
    assert checked >= 2  # the seed has sensors inside the ball
