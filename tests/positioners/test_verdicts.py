"""The guard-banded positioner verdicts (method.md §9): the ISO 14253-1 rule of the sensors'
verdicts on the translation of the reference point, the reason naming U's dominant source.

Known truth: the twin's SP layout (3 sensors, translation), exact readings of a 20 µm motion
along x, and a reading u that makes u(|u|) known in closed form (M diag(σ²) Mᵀ)."""

from __future__ import annotations

import numpy as np
import pytest

from pipelines.positioners import SensorInputs, check_layout, estimate
from pipelines.run.conformity import measured_value_decision
from pipelines.run.positioners import dominant_source, positioner_verdicts, translation_magnitude
from pipelines.run.record import PositionerOutcome
from tests.positioners.test_model import geometry

MOTION_UM = np.array([20.0, 0.0, 0.0])


def _outcome(reading_u_um: float, thermal_u_um: float) -> PositionerOutcome:
    sensors = geometry("SP")
    layout = check_layout("SP", sensors)
    offsets = layout.design @ MOTION_UM  # exact readings of a translation (P2)
    inputs = SensorInputs(np.zeros((3, 6, 6)), np.zeros(3), np.full(3, thermal_u_um))
    found = estimate(layout, offsets, np.full(3, reading_u_um), inputs)
    return PositionerOutcome("SP", "weighted", ("Spar",), layout, None, (found,))


def test_the_verdict_follows_the_guard_band_and_names_the_dominant_source() -> None:
    outcome = _outcome(reading_u_um=0.5, thermal_u_um=2.0)
    found = outcome.estimates[0]
    assert found is not None
    magnitude, u = translation_magnitude(found.motion, found.covariance)
    assert magnitude == pytest.approx(20.0, abs=1e-6)  # exact data: the motion comes back
    assert dominant_source(found) == "temperature"  # (2.0 µm)² against (0.5 µm)²
    total = sum(c for c in found.contributions.values())
    np.testing.assert_allclose(total, found.covariance, rtol=1e-12, atol=1e-12)
    band = 2.0 * u
    # pass: |u| + U fits inside T
    verdict = positioner_verdicts(outcome, 20.0 + band + 0.1)["Spar"]
    assert verdict["verdict"] == "pass"
    assert verdict["reason"].startswith("translation of the reference point 20.0 µm ± U ")
    assert verdict["reason"].endswith(
        "is inside the tolerance ±" + f"{20.0 + band + 0.1:g} µm (largest share of U: temperature)"
    )
    # undecided: |u| ± U straddles T
    verdict = positioner_verdicts(outcome, 20.0)["Spar"]
    assert verdict["verdict"] == "undecided"
    assert (
        "straddles the tolerance ±20 µm (largest share of U: temperature): measure the "
        in (verdict["reason"])
    )
    # fail: |u| − U beyond T
    verdict = positioner_verdicts(outcome, 20.0 - band - 0.1)["Spar"]
    assert verdict["verdict"] == "fail"
    assert (
        "exceeds the tolerance" in verdict["reason"] and "by more than its U" in verdict["reason"]
    )


def test_a_u_larger_than_the_tolerance_is_undecided_with_the_advice() -> None:
    outcome = _outcome(reading_u_um=10.0, thermal_u_um=0.0)
    found = outcome.estimates[0]
    assert found is not None and dominant_source(found) == "readings"
    band = 2.0 * translation_magnitude(found.motion, found.covariance)[1]
    assert band > 19.0  # U alone exceeds T = 19 µm, and 20 − U ≤ T: undecided, not fail
    verdict = positioner_verdicts(outcome, 19.0)["Spar"]
    assert verdict["verdict"] == "undecided"
    assert verdict["reason"].startswith("U ")
    assert verdict["reason"].endswith(
        " µm of the translation of the reference point exceeds the tolerance ±19 µm (largest "
        "share of U: readings): longer settled windows or quieter readings"
    )


def test_the_shared_decision_pins_its_sentences() -> None:
    decide = measured_value_decision
    kwargs = {"quantity": "q", "dominant_source": "s", "advice": "a"}
    assert decide(3.0, 1.0, 5.0, **kwargs).reason == (
        "q 3.0 µm ± U 1.0 µm is inside the tolerance ±5 µm (largest share of U: s)"
    )
    assert decide(7.0, 1.0, 5.0, **kwargs).reason == (
        "q 7.0 µm exceeds the tolerance ±5 µm by more than its U 1.0 µm (largest share of U: s)"
    )
    assert decide(4.5, 1.0, 5.0, **kwargs).reason == (
        "q 4.5 µm ± U 1.0 µm straddles the tolerance ±5 µm (largest share of U: s): a"
    )
    assert decide(float("nan"), 1.0, 5.0, **kwargs).verdict == "undecided"
    assert decide(-3.0, 1.0, 5.0, **kwargs).verdict == "pass"  # |v| is judged
