"""The design criterion (planning/criterion.py): robust's model and the weakest direction.

Known truths: the swap gain against tr(W M⁻¹) recomputed from scratch, the Schur complement
against the inverse's leading block, and on a fixed small case the predicted weakest SD of the
new criterion against the D-optimal design of the paper's five degrees of freedom.
"""

from dataclasses import replace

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
    figure is the larger of SD across / 3 µm and SD of t / 0.08° (the weakest direction in units
    of its goal): D-optimal 1.44 (across), the new criterion 1.31 when this test was written."""
    nominal = _nominal()
    limits = PlanLimits(max_tilt_deg=3.0, origin_error_mm=0.05, direction_error_deg=0.1)
    base = PlanSettings(n_poses=600)
    criterion = DesignCriterion()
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
