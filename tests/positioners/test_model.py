"""Known-truth tests of the positioner solve (method.md §9): exact beam–face intersections from
the twin's geometry, refused layouts, the χ² test, and the uncertainty checked by Monte Carlo."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from pipelines.positioners import (
    MAX_CONDITION,
    LayoutError,
    SensorGeometry,
    SensorInputs,
    check_layout,
    estimate,
    solve,
)
from pipelines.simulation.positioners import (
    LAYOUT,
    POSITIONERS,
    exact_face_readings_mm,
    face_normal,
    settled_motion,
)

#: Linearisation error of (P1) for motions of tens of µm and µrad [µm], [µrad].
LINEAR_TOL_UM = 0.02
LINEAR_TOL_URAD = 0.2
#: Monte Carlo: predicted u within this fraction of the empirical σ [-] (1000 draws: ±2.2 % of σ).
MC_REL_TOL = 0.12
BASELINE_MM = 2.0


def geometry(positioner: str) -> list[SensorGeometry]:
    out = []
    for s in LAYOUT:
        if s.positioner != positioner:
            continue
        t = np.asarray(s.direction_wcs) / np.linalg.norm(s.direction_wcs)
        n = face_normal(t, s.face_tilt_deg, (1.0, 0.3, 0.2))
        out.append(
            SensorGeometry(s.sensor_id, np.asarray(s.origin_wcs_mm, float), t, n, BASELINE_MM)
        )
    return out


def offsets_um(
    sensors: list[SensorGeometry], motion: NDArray[np.float64], reference: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Exact Δδ per (motion row, sensor) [µm]."""
    return np.stack(
        [
            (
                exact_face_readings_mm(
                    s.origin_mm, s.direction, s.point_mm, s.normal, motion, reference
                )
                - s.baseline_mm
            )
            * 1e3
            for s in sensors
        ],
        axis=1,
    )


@pytest.mark.parametrize("positioner", sorted(POSITIONERS))
def test_exact_intersections_give_the_motion_back(positioner: str) -> None:
    sensors = geometry(positioner)
    reference = np.asarray(POSITIONERS[positioner][1])
    layout = check_layout(positioner, sensors, reference)
    assert layout.model == POSITIONERS[positioner][0]
    truth = settled_motion(positioner)
    found = solve(layout, offsets_um(sensors, truth, reference), np.full(len(sensors), 0.5))
    p = layout.n_parameters
    np.testing.assert_allclose(found.motion[:, :3], truth[:, :3], atol=LINEAR_TOL_UM)
    if p == 6:
        np.testing.assert_allclose(found.motion[:, 3:], truth[:, 3:], atol=LINEAR_TOL_URAD)


def test_a_series_is_solved_for_every_sample_at_once() -> None:
    sensors = geometry("HP")
    layout = check_layout("HP", sensors)
    rng = np.random.default_rng(1)
    y = rng.normal(0.0, 10.0, size=(500, len(sensors)))
    sigma = np.linspace(0.5, 1.0, len(sensors))
    batch = solve(layout, y, sigma)
    one = solve(layout, y[17], sigma)
    np.testing.assert_allclose(batch.motion[17], one.motion[0], rtol=1e-12)
    assert batch.motion.shape == (500, 6)


def test_three_parallel_beams_are_refused_with_the_reason() -> None:
    t = np.array([0.0, 0.0, -1.0])
    sensors = [
        SensorGeometry(f"Z{k}", np.array([100.0 * k, 50.0 * (k % 2), 0.0]), t, -t, BASELINE_MM)
        for k in range(3)
    ]
    with pytest.raises(
        LayoutError,
        match=r"positioner 'P': the layout does not determine the "
        r"translation motion: condition number .* > 100 \(the sensors do not see",
    ):
        check_layout("P", sensors)


def test_a_layout_that_sees_one_direction_too_weakly_is_refused_by_its_gdop() -> None:
    # three face normals 2.9° from one plane: the column-normalised condition number hides the
    # weak z sensitivity (the triad's columns stay orthogonal), the GDOP does not. Known truth:
    # AᵀA = diag(1.5, 1.5, 3ε²) / (1 + ε²), GDOP = √((1 + ε²)(2/1.5 + 1/(3ε²))) = 11.62
    eps = 0.05
    sensors = []
    for k in range(3):
        a = 2.0 * np.pi * k / 3.0
        n = np.array([np.cos(a), np.sin(a), eps]) / np.hypot(1.0, eps)
        sensors.append(SensorGeometry(f"W{k}", 100.0 * n, -n, n, BASELINE_MM))
    expected = float(np.sqrt((1 + eps**2) * (2 / 1.5 + 1 / (3 * eps**2))))
    assert expected == pytest.approx(11.62, abs=0.01)
    with pytest.raises(
        LayoutError,
        match=r"^positioner 'W': the layout sees the translation motion too weakly: GDOP 11\.6 > "
        r"10 \(µm of motion per µm of reading\)$",
    ):
        check_layout("W", sensors)
    # the same triad tilted out of the plane by 30° passes, with the GDOP of the formula
    eps = float(np.tan(np.radians(30.0)))
    tilted = []
    for k in range(3):
        a = 2.0 * np.pi * k / 3.0
        n = np.array([np.cos(a), np.sin(a), eps]) / np.hypot(1.0, eps)
        tilted.append(SensorGeometry(f"W{k}", 100.0 * n, -n, n, BASELINE_MM))
    layout = check_layout("W", tilted)
    assert layout.gdop == pytest.approx(np.sqrt((1 + eps**2) * (2 / 1.5 + 1 / (3 * eps**2))))
    assert layout.condition < MAX_CONDITION


def test_beams_through_one_line_cannot_give_a_rigid_motion() -> None:
    # six beams whose face points and normals all lie in one plane through one line: no rotation
    # about that line is seen
    sensors = []
    for k in range(6):
        t = np.array([np.cos(k), np.sin(k), 0.0])
        sensors.append(SensorGeometry(f"L{k}", -50.0 * t, t, -t, BASELINE_MM))
    with pytest.raises(LayoutError, match=r"does not determine the rigid motion: condition number"):
        check_layout("L", sensors)


def test_too_few_sensors_are_refused() -> None:
    with pytest.raises(LayoutError, match=r"positioner 'Q': 2 sensor\(s\): at least 3 are needed"):
        check_layout("Q", geometry("SP")[:2])


def test_a_20_um_step_on_one_sensor_is_named_by_the_consistency_test() -> None:
    # six beams on a translation positioner: three degrees of freedom to say which one disagrees
    sensors = geometry("AP") + geometry("SP")[:2]
    layout = check_layout("AP", sensors, np.asarray(POSITIONERS["AP"][1]), model="translation")
    truth = settled_motion("AP")[3:4]
    y = offsets_um(sensors, truth, layout.reference_mm)
    y[0, 2] += 20.0  # AP.3 steps by 20 µm
    found = estimate(layout, y[0], np.full(len(sensors), 0.3))
    assert found.p_value < 1e-6
    assert found.disagreeing == "AP.3"
    # with one degree of freedom every standardised residual is the same size: no name is given
    four = geometry("AP")
    small = check_layout("AP", four, layout.reference_mm)
    y4 = offsets_um(four, truth, small.reference_mm)
    y4[0, 2] += 20.0
    blamed = estimate(small, y4[0], np.full(4, 0.3)).disagreeing
    assert blamed is not None and blamed.endswith("(the layout cannot tell which)")
    clean = estimate(layout, y[0] - np.eye(len(sensors))[2] * 20.0, np.full(len(sensors), 0.3))
    assert clean.disagreeing is None


def _mc_draws(
    positioner: str, n: int, rng: np.random.Generator
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Monte Carlo of one stage: (errors (n, p), predicted u (p,), truth)."""
    sensors = geometry(positioner)
    reference = np.asarray(POSITIONERS[positioner][1])
    layout = check_layout(positioner, sensors, reference)
    truth = settled_motion(positioner)[5]
    m = len(sensors)
    reading_u = np.full(m, 0.3)
    cov_ot = np.zeros((m, 6, 6))
    cov_ot[:, :3, :3] = np.eye(3) * 0.05**2  # 50 µm in O
    cov_ot[:, 3:, 3:] = np.eye(3) * 2e-3**2  # 2 mrad in t (exaggerated so it shows)
    normal_u = np.full(m, 5e-3)
    thermal_u = np.full(m, 0.2)
    inputs = SensorInputs(cov_ot, normal_u, thermal_u)
    predicted = estimate(layout, offsets_um(sensors, truth[None], reference)[0], reading_u, inputs)
    errors = []
    for _ in range(n):  # one full re-simulation per draw (a test, not a hot path)
        true_sensors = []
        for s, cov in zip(sensors, cov_ot, strict=True):
            dot = rng.multivariate_normal(np.zeros(6), cov)
            t = s.direction + dot[3:]
            t = t / np.linalg.norm(t)
            tilt = rng.normal(0.0, normal_u[0], 3)
            nrm = s.normal + tilt - (tilt @ s.normal) * s.normal
            true_sensors.append(
                SensorGeometry(
                    s.sensor_id, s.origin_mm + dot[:3], t, nrm / np.linalg.norm(nrm), s.baseline_mm
                )
            )
        y = offsets_um(true_sensors, truth[None], reference)[0]
        y += rng.normal(0.0, reading_u) + rng.normal(0.0, thermal_u)
        found = solve(layout, y, predicted.sigma_um)
        errors.append(found.motion[0] - truth[: layout.n_parameters])
    return np.array(errors), predicted.u[: layout.n_parameters], truth


@pytest.mark.parametrize("positioner", ["HP", "AP"])
def test_the_uncertainty_agrees_with_monte_carlo(positioner: str) -> None:
    errors, predicted, _ = _mc_draws(positioner, 1000, np.random.default_rng(7))
    empirical = errors.std(axis=0)
    np.testing.assert_allclose(predicted, empirical, rtol=MC_REL_TOL)
    assert np.all(np.abs(errors.mean(axis=0)) < 4 * empirical / np.sqrt(errors.shape[0]) + 0.01)
