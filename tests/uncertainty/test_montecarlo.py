"""JCGM 101: the linearised uncertainties of the demo against Monte Carlo re-simulation."""

from pathlib import Path

import numpy as np
import pytest

from pipelines.iotools import read_dataset
from pipelines.run.record import CalibrationJob, resolve_settings
from pipelines.run.stages import calibrate_job
from pipelines.run.uncertainty import (
    _robust_refit,
    run_geometry,
    sensor_uncertainty,
    type_b_inputs,
)
from pipelines.uncertainty.montecarlo import (
    agreement,
    compare,
    numerical_tolerance,
    simulate_trials,
)

DEMO = Path(__file__).resolve().parents[2] / "data" / "demo"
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


@pytest.mark.slow
@pytest.mark.parametrize("method", ["weighted", "unweighted", "robust"])
def test_linearised_sds_agree_with_monte_carlo_on_the_demo(method: str) -> None:
    dataset = read_dataset(DEMO)
    settings = resolve_settings(dataset, None)
    inputs = type_b_inputs(dataset)
    job = CalibrationJob("AP1", 0, method)  # type: ignore[arg-type]
    result = calibrate_job(dataset, job, settings)
    geometry, _ = run_geometry(dataset, "AP1", 0, settings.pivot_mm)
    budget = sensor_uncertainty(
        dataset,
        "AP1",
        {(0, method): result},
        None,
        settings.pivot_mm,
        inputs,  # type: ignore[dict-item]
    ).runs[(0, method)]
    refit = _robust_refit(dataset, "AP1", 0, settings) if method == "robust" else None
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
    # Within 10 % (the issue), allowing 3 sampling SDs (12 %) on any one component.
    assert np.median([abs(r - 1.0) for r in ratios.values()]) <= 0.10, ratios
    assert all(0.85 <= r <= 1.15 for r in ratios.values()), ratios
