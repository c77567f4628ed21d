"""Self-diagnosis: warnings fire with non-linearity, plane form and glitches, and not on
noise-only data (false alarms in < 5 % of seeded runs)."""

import numpy as np
import pytest
from calibration_twin import SENSORS, ErrorBudget, simulate

from pipelines.calibration import calibrate, tangent_basis
from pipelines.calibration.result import Method
from pipelines.simulation.poses import paper_pose_grid
from pipelines.uncertainty.diagnosis import (
    READING_WARNING,
    TILT_WARNING,
    FitDiagnosis,
    diagnose_fit,
)

NOISE = ErrorBudget(sensor_noise_mm=2e-3, pose_angle_rad=3e-6, pose_translation_mm=1.5e-4)
GRID = paper_pose_grid()


def _diagnose(
    budget: ErrorBudget, seed: int, method: Method = "weighted", glitches: float = 0.0
) -> FitDiagnosis:
    sensor = SENSORS["table2"]
    rng = np.random.default_rng(seed)
    normals, offsets, delta = simulate(sensor, GRID, rng, budget)
    if glitches:
        hit = rng.random(delta.size) < glitches
        delta = delta + hit * rng.uniform(0.05, 0.3, delta.size) * rng.choice([-1, 1], delta.size)
    result = calibrate(normals, offsets, delta, method=method)
    tilt = normals @ tangent_basis(sensor.plane0.normal)
    return diagnose_fit(result.residuals_um, result.delta_mm, tilt)


def test_non_linearity_shows_as_structure_along_the_reading() -> None:
    budget = ErrorBudget(sensor_noise_mm=2e-3, nonlinearity_mm=3e-3)
    assert READING_WARNING in _diagnose(budget, 1).warnings()


def test_curvature_along_the_tilt_is_flagged() -> None:
    # A plane form whose height varies with the pose's tilt beyond what the fit absorbs (its
    # constant and linear part) is residual curvature in the tilt. (On the paper's design the
    # beam sweeps under 2 mm of the plane and a smooth form is almost linear there: the fit
    # absorbs it, and the budget's Type B `form` term carries its height instead.)
    rng = np.random.default_rng(5)
    tilt = rng.uniform(-0.01, 0.01, (525, 2))
    residuals = rng.normal(0.0, 1.0, 525) + 2.0 * ((tilt[:, 0] / 0.01) ** 2 - 1 / 3)
    delta = rng.uniform(0.4, 3.6, 525)
    assert diagnose_fit(residuals, delta, tilt).warnings() == [TILT_WARNING]
    assert (
        diagnose_fit(residuals - 2.0 * ((tilt[:, 0] / 0.01) ** 2 - 1 / 3), delta, tilt).warnings()
        == []
    )


@pytest.mark.parametrize("method", ["weighted", "unweighted"])
def test_one_percent_glitches_raise_the_scatter_warning(method: Method) -> None:
    diagnosis = _diagnose(NOISE, 3, method, glitches=0.01)
    assert any(
        w.endswith("more scatter than the robust σ: outliers?") for w in diagnosis.warnings()
    )
    assert diagnosis.scatter_ratio > 1.5


def test_scatter_warning_text_is_pinned() -> None:
    diagnosis = FitDiagnosis(15.0, 2.0, 7.5, 3, 0.5, 0.5)
    assert diagnosis.warnings() == ["7.5 × more scatter than the robust σ: outliers?"]


RUNS = 40
FITS_PER_RUN = 12  # 6 sensors × 2 methods of one repeat


@pytest.mark.slow
def test_noise_only_runs_raise_no_warning_in_95_percent() -> None:
    alarmed = 0
    for run in range(RUNS):
        warnings = [
            w
            for fit in range(FITS_PER_RUN)
            for w in _diagnose(
                NOISE, 10_000 + run * FITS_PER_RUN + fit, "weighted" if fit % 2 else "unweighted"
            ).warnings()
        ]
        alarmed += bool(warnings)
    assert alarmed / RUNS <= 0.05, alarmed


def test_noise_free_fits_raise_no_warning() -> None:
    # Rounding-level residuals (a numerically exact fit) are not evidence of anything.
    rng = np.random.default_rng(6)
    residuals = rng.standard_cauchy(525) * 1e-9
    delta = rng.uniform(0.4, 3.6, 525)
    assert diagnose_fit(residuals, delta).warnings() == []
