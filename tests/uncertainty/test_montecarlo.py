"""JCGM 101: the linearised uncertainties against Monte Carlo re-simulation.

On the paper's grid (the demo) the estimate of t is not linear in the reading shapes P_2, P_3
(its ‖t‖ = 1 curvature is of the order of the weakest t eigenvalue): Monte Carlo spreads 1.3 to
8 times the linear u there (docs/uncertainty.md); the agreement is tested on a planned design."""

from pathlib import Path

import numpy as np
import pytest

from pipelines.iotools import read_dataset
from pipelines.run.record import CalibrationJob, resolve_settings
from pipelines.run.stages import calibrate_job
from pipelines.run.uncertainty import (
    _robust_refit,
    run_geometry,
    sensor_type_b_inputs,
    sensor_uncertainty,
    type_b_inputs,
)
from pipelines.uncertainty.montecarlo import (
    agreement,
    compare,
    numerical_tolerance,
    simulate_trials,
)

TRIALS = 300  # SD of an SD from 300 trials: 1/√598 ≈ 4 %


def test_numerical_tolerance_of_jcgm_101() -> None:
    # u = 0.0347 written to 1 significant digit is 3 × 10⁻², so δ = ½ × 10⁻² (JCGM 101 7.9.2).
    assert numerical_tolerance(0.0347) == pytest.approx(0.005)
    assert numerical_tolerance(41.3) == pytest.approx(5.0)
    assert numerical_tolerance(41.3, digits=2) == pytest.approx(0.5)


def test_agreement_of_a_normal_sample_with_its_own_sd() -> None:
    samples = np.random.default_rng(0).normal(10.0, 2.0, 200_000)
    check = agreement(10.0, 2.0, samples)
    assert check.agrees and abs(check.ratio - 1.0) < 0.01


@pytest.fixture(scope="module")
def planned_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The realistic twin (nothing declared: every Type B input from its class) executing a
    plan made from its sensors.csv: a design on which the estimate is linear in its inputs."""
    from dataclasses import replace

    from pipelines.cli.plan import simulate_planned, software
    from pipelines.iotools.plans import RequestOverrides, read_plan_request, write_plan
    from pipelines.planning.request import make_plan
    from pipelines.simulation import SCENARIOS, simulate, write_dataset

    root = tmp_path_factory.mktemp("planned")
    scenario = replace(SCENARIOS["realistic"], repeats=1, monitoring=False)
    write_dataset(simulate(scenario, 77), root / "grid")
    request, _ = read_plan_request(root / "grid", RequestOverrides(poses=525, repeats=1, seed=77))
    write_plan(make_plan(request, cap_curve=False), root / "plan", software())
    planned = replace(SCENARIOS["realistic-planned"], monitoring=False)
    write_dataset(simulate_planned(planned, 77, root / "plan"), root / "acquired")
    return root / "acquired"


@pytest.mark.slow
@pytest.mark.parametrize("method", ["weighted", "unweighted", "robust"])
def test_linearised_sds_agree_with_monte_carlo_on_a_planned_design(
    method: str, planned_dir: Path
) -> None:
    # Every systematic of the complete budget (class defaults, reading shapes, form modes, pivot,
    # residual structure) is drawn by the Monte Carlo and propagated by the linear budget.
    dataset = read_dataset(planned_dir)
    settings = resolve_settings(dataset, None)
    sid = "SP1"
    inputs = sensor_type_b_inputs(dataset, sid, type_b_inputs(dataset))
    assert inputs.defaulted()  # nothing declared
    job = CalibrationJob(sid, 0, method)  # type: ignore[arg-type]
    result = calibrate_job(dataset, job, settings)
    geometry, _ = run_geometry(dataset, sid, 0, settings.pivot_mm)
    budget = sensor_uncertainty(
        dataset,
        sid,
        {(0, method): result},
        None,
        settings.pivot_mm,
        inputs,  # type: ignore[dict-item]
    ).runs[(0, method)]
    refit = _robust_refit(dataset, sid, 0, settings) if method == "robust" else None
    samples, _ = simulate_trials(
        result,  # type: ignore[arg-type]
        geometry,
        inputs,
        TRIALS,
        np.random.default_rng(7),
        refit=refit,
    )
    estimate = np.hstack([result.origin_mm, result.direction])  # type: ignore[union-attr]
    ratios = {k: v.ratio for k, v in compare(estimate, budget.cpcs.covariance, samples).items()}
    # Within 15 %, and within 10 % at the median component.
    assert np.median([abs(r - 1.0) for r in ratios.values()]) <= 0.10, ratios
    assert all(0.85 <= r <= 1.15 for r in ratios.values()), ratios
