"""Building blocks of the solver: Eq. 15 residuals, the moment matrices, the tangent basis, the
dead band, and the analytic Jacobian against finite differences."""

import numpy as np
import pytest
from calibration_twin import PAPER_BUDGET, SENSORS, simulate

from pipelines.calibration import ConstraintSystem, calibrate, linear_start, solver, tangent_basis
from pipelines.calibration.constraint import Workspace, expansion, scaled_spectrum
from pipelines.calibration.solver import _ActiveMoments, dead_band, solve
from pipelines.simulation.poses import random_pose_design


def _system(seed: int = 0) -> ConstraintSystem:
    normals, offsets, delta = simulate(
        SENSORS["tilted"],
        random_pose_design(40, np.random.default_rng(seed)),
        np.random.default_rng(seed + 1),
        PAPER_BUDGET,
    )
    return ConstraintSystem.build(normals, offsets, delta)


def test_residuals_and_moments_match_the_explicit_matrix() -> None:
    system = _system()
    design = np.column_stack([system.normals, system.delta_mm[:, None] * system.normals])  # A
    origin, direction = np.array([1.0, -2.0, 3.0]), np.array([0.0, 0.6, -0.8])
    np.testing.assert_allclose(
        system.residuals_mm(origin, direction),
        design @ np.concatenate([origin, direction]) + system.offsets_mm,
        rtol=1e-12,
        atol=1e-12,
    )
    mask = (np.arange(system.n_samples) % 3 != 0).astype(float)
    np.testing.assert_allclose(system.moment_matrix(), design.T @ design, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(
        system.moment_matrix(mask), design.T @ (mask[:, None] * design), rtol=1e-13, atol=1e-13
    )
    values = np.linspace(-1, 1, system.n_samples)
    np.testing.assert_allclose(
        system.moment_vector(values), design.T @ values, rtol=1e-13, atol=1e-13
    )


@pytest.mark.parametrize(
    "direction", [[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.3, -0.5, 0.81], [-0.001, 0.307, -0.949]]
)
def test_tangent_basis_is_orthonormal_and_right_handed(direction: list[float]) -> None:
    t = np.asarray(direction) / np.linalg.norm(direction)
    basis = tangent_basis(t)
    frame = np.column_stack([t, basis])
    np.testing.assert_allclose(frame.T @ frame, np.eye(3), atol=1e-15)
    assert np.linalg.det(frame) == pytest.approx(1.0)


def test_analytic_jacobian_matches_finite_differences() -> None:
    # ∂f/∂O = n, ∂f/∂u = δ nᵀB; central differences of f(O + h e_k) and f(normalise(t + B h e_k)).
    system = _system(3)
    origin, t = linear_start(system)
    jacobian = np.column_stack(
        [system.normals, system.delta_mm[:, None] * system.normals]
    ) @ expansion(t)
    basis = tangent_basis(t)
    step = 1e-5  # round-off eps·|f|/h ≈ 1e-9 mm, truncation h²·δ ≈ 1e-10 mm
    numeric = np.empty_like(jacobian)
    for k in range(5):  # five parameters, each a vectorised evaluation over all samples
        du = np.zeros(5)
        du[k] = step

        def at(sign: float, du: np.ndarray = du) -> np.ndarray:
            moved_t = t + basis @ (sign * du[3:])
            return system.residuals_mm(origin + sign * du[:3], moved_t / np.linalg.norm(moved_t))

        numeric[:, k] = (at(1.0) - at(-1.0)) / (2 * step)
    np.testing.assert_allclose(numeric, jacobian, rtol=0, atol=1e-8)


def test_dead_band_residual_and_mask() -> None:
    residuals = np.array([-3.0, -1.0, 0.0, 0.5, 2.0, 4.0])
    band = np.array([1.0, 2.0, 1.0, 0.5, 1.0, 0.0])
    signed, mask = dead_band(residuals, band)
    np.testing.assert_array_equal(signed, [-2.0, 0.0, 0.0, 0.0, 1.0, 4.0])  # sign(f) max(|f|−b, 0)
    assert mask is not None
    np.testing.assert_array_equal(mask, [1, 0, 0, 0, 1, 1])
    same, no_mask = dead_band(residuals, None)
    assert no_mask is None and same is residuals


def test_band_wider_than_every_residual_stops_at_the_start() -> None:
    # The paper's "ε = 0.1" read in mm exceeds every residual: G = 0 and the fit never moves.
    system = _system()
    origin, t = linear_start(system)
    outcome = solve(system, origin, t, np.full(system.n_samples, 0.1))
    assert outcome.converged and outcome.iterations == 0
    assert outcome.message == "every residual is inside its dead band (G = 0)"
    np.testing.assert_array_equal(outcome.origin_mm, origin)


def test_scaled_spectrum_reports_rank_and_condition() -> None:
    rank, condition = scaled_spectrum(np.diag([4.0, 1e-6, 9.0]))
    assert rank == 3 and condition == pytest.approx(1.0)  # column scaling removes units
    rank, condition = scaled_spectrum(np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))
    assert rank == 2 and condition == float("inf")
    assert scaled_spectrum(np.zeros((2, 2))) == (0, float("inf"))


def test_global_minimum_test_tells_the_two_local_minima_apart() -> None:
    from pipelines.calibration.solver import SolverSettings
    from pipelines.calibration.start import is_global_minimum

    sensor = SENSORS["table2"]
    normals, offsets, delta = simulate(
        sensor,
        random_pose_design(200, np.random.default_rng(3)),
        np.random.default_rng(4),
        PAPER_BUDGET,
    )
    system = ConstraintSystem.build(normals, offsets, delta)
    best = solve(system, *linear_start(system))
    other = solve(system, sensor.origin_mm, np.array([0.0, 0.0, 1.0]), None, SolverSettings())
    assert best.converged and other.converged
    assert other.cost_mm2 > best.cost_mm2  # a genuine, worse local minimum
    for outcome, expected in ((best, True), (other, False)):
        residuals = system.residuals_mm(outcome.origin_mm, outcome.direction)
        assert (
            is_global_minimum(system, outcome.origin_mm, outcome.direction, residuals) is expected
        )


def test_active_moments_follow_the_mask_as_a_fresh_sum_does() -> None:
    """AᵀWA updated by the samples that crossed the dead band equals the sum taken afresh."""
    system = _system(3)
    rng = np.random.default_rng(5)
    kept = _ActiveMoments(system, Workspace(system.n_samples))
    mask = rng.random(system.n_samples) < 0.7
    for share in (0.0, 0.02, 0.1, 0.2, 0.6, 0.05):  # the 0.6 change is summed afresh
        flip = rng.random(system.n_samples) < share
        mask = mask ^ flip
        np.testing.assert_allclose(kept.at(mask), system.moment_matrix(mask), rtol=1e-12)


def test_the_weighted_fit_does_not_depend_on_how_its_moments_are_summed(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The weighted (dead-band) fit with AᵀWA updated per crossing sample and summed afresh at
    every iteration: the same optimum to 1e-9 µm and 1e-9 rad, the same iteration count."""
    normals, offsets, delta = simulate(
        SENSORS["tilted"],
        random_pose_design(2000, np.random.default_rng(8)),
        np.random.default_rng(9),
        PAPER_BUDGET,
    )
    kept = calibrate(normals, offsets, delta, method="weighted")
    monkeypatch.setattr(solver, "MASK_REFRESH_SHARE", -1.0)  # always summed afresh
    fresh = calibrate(normals, offsets, delta, method="weighted")
    assert np.max(np.abs(kept.origin_mm - fresh.origin_mm)) * 1e3 < 1e-9
    assert np.max(np.abs(kept.direction - fresh.direction)) < 1e-9
    assert kept.iterations == fresh.iterations
