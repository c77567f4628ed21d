"""The unweighted optimum from the moment matrix alone (closed_form.py) against the iterative
Levenberg–Marquardt solution of the same problem, and its pieces."""

import numpy as np
import pytest
from calibration_twin import PAPER_BUDGET, SENSORS, Sensor, simulate

from pipelines.calibration import ConstraintSystem, linear_start
from pipelines.calibration.closed_form import _secular_root, sphere_least_squares
from pipelines.calibration.solver import solve
from pipelines.calibration.start import is_global_minimum
from pipelines.calibration.weights import histogram_counts, histogram_weights
from pipelines.simulation.poses import random_pose_design

AGREE_ORIGIN_MM = 1e-10  # closed form vs LM, same samples [mm] (measured ≤ 1.2e-12 mm)
AGREE_DIRECTION = 1e-10  # closed form vs LM, per component of t [-] (measured ≤ 6e-13)


def _system(sensor: Sensor, seed: int, n_poses: int = 200) -> ConstraintSystem:
    normals, offsets, delta = simulate(
        sensor,
        random_pose_design(n_poses, np.random.default_rng(seed)),
        np.random.default_rng(seed + 1),
        PAPER_BUDGET,
    )
    return ConstraintSystem.build(normals, offsets, delta)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_closed_form_agrees_with_levenberg_marquardt(sensor: Sensor, seed: int) -> None:
    system = _system(sensor, seed)
    iterative = solve(system, *linear_start(system))
    closed = sphere_least_squares(system)
    assert iterative.converged and closed is not None
    np.testing.assert_allclose(closed.origin_mm, iterative.origin_mm, rtol=0, atol=AGREE_ORIGIN_MM)
    np.testing.assert_allclose(closed.direction, iterative.direction, rtol=0, atol=AGREE_DIRECTION)
    assert np.linalg.norm(closed.direction) == pytest.approx(1.0, abs=1e-15)


def test_closed_form_is_the_global_optimum_and_its_multiplier_is_below_lambda_min() -> None:
    system = _system(SENSORS["table2"], 5)
    closed = sphere_least_squares(system)
    assert closed is not None
    residuals = system.residuals_mm(closed.origin_mm, closed.direction)
    assert is_global_minimum(system, closed.origin_mm, closed.direction, residuals)
    multiplier = float(system.moment_vector(residuals)[3:] @ closed.direction)
    assert multiplier == pytest.approx(closed.multiplier_mm2, rel=1e-6)
    assert closed.cost_mm2 == pytest.approx(0.5 * float(residuals @ residuals), rel=1e-9)


def test_secular_root_on_a_known_case_and_the_hard_case() -> None:
    # λ = (1, 4), ẽ = (0.5, 0): ‖t(μ)‖ = 0.5 / (1 − μ) = 1 at μ = 0.5.
    root = _secular_root(np.array([1.0, 4.0]), np.array([0.5, 0.0]))
    assert root is not None
    assert root[0] == pytest.approx(0.5, abs=1e-15)
    # ẽ₁ = 0: ‖t(μ)‖ stays below 1 up to λ₁, no root below it (the hard case).
    assert _secular_root(np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.5, 0.5])) is None


def test_cached_moment_matrix_is_a_copy_and_matches_a_fresh_one() -> None:
    system = _system(SENSORS["tilted"], 0, n_poses=40)
    first = system.moment_matrix()
    first[:] = 0.0  # a caller's edit must not reach the cache
    design = np.column_stack([system.normals, system.delta_mm[:, None] * system.normals])
    np.testing.assert_allclose(system.moment_matrix(), design.T @ design, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(
        system.offset_moments(), design.T @ system.offsets_mm, rtol=1e-13, atol=1e-12
    )


def test_histogram_counts_are_those_of_the_weights() -> None:
    delta = np.concatenate([np.linspace(0.0, 4.0, 101), [0.0, 4.0, 2.0]])
    edges, counts = histogram_counts(delta, 20)
    weights = histogram_weights(delta, 20)
    np.testing.assert_array_equal(edges, weights.edges_mm)
    np.testing.assert_array_equal(counts, weights.counts)
    with pytest.raises(ValueError, match=r"bins must be a positive integer, got 0"):
        histogram_counts(delta, 0)


def test_an_unweighted_fit_assembles_one_moment_matrix(monkeypatch: pytest.MonkeyPatch) -> None:
    # The unmasked AᵀA is computed once per fit and read by every stage (checks, fit, Hessian).
    import importlib

    from pipelines.calibration import calibrate

    constraint = importlib.import_module("pipelines.calibration.constraint")
    calls: list[int] = []
    assemble = constraint._assemble

    def counted(sums: np.ndarray) -> np.ndarray:
        calls.append(1)
        return assemble(sums)

    monkeypatch.setattr(constraint, "_assemble", counted)
    normals, offsets, delta = simulate(
        SENSORS["table2"],
        random_pose_design(100, np.random.default_rng(9)),
        np.random.default_rng(10),
        PAPER_BUDGET,
    )
    result = calibrate(normals, offsets, delta, method="unweighted")
    assert len(calls) == 1
    assert result.message.startswith("least squares in closed form from the moment matrix")
