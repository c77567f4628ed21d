"""The monitored-point verdict, the recommended method, the reading test's binning and the
datum-hole test's calibration: known truths, seconds each."""

import numpy as np
import pytest

from pipelines.registration.blunder import FALSE_ALARM, check_holes, hole_threshold
from pipelines.run.conformity import (
    monitored_point_decision,
    point_jacobian,
    recommend_method,
    redecide_verdicts,
)
from pipelines.uncertainty.diagnosis import READING_WARNING, diagnose_fit

T_UM = 76.0


def test_pass_needs_room_for_the_point_and_the_validation() -> None:
    assert monitored_point_decision(5.0, 6.0, 40.0, T_UM).verdict == "pass"
    far = monitored_point_decision(5.0, 6.0, 92.0, T_UM, dominant_source="registration")
    assert far.verdict == "undecided"
    assert far.reason.startswith("U(P) 92 µm exceeds the tolerance ±76 µm")
    assert "tracker nearer" in far.reason
    assert monitored_point_decision(100.0, 6.0, 40.0, T_UM).verdict == "fail"
    assert monitored_point_decision(72.0, 6.0, 40.0, T_UM).reason.endswith(
        "straddles the tolerance ±76 µm"
    )
    questioned = monitored_point_decision(5.0, 6.0, 40.0, T_UM, questioned="non-linearity")
    assert questioned.verdict == "undecided" and "non-linearity" in questioned.reason
    assert questioned.reason.endswith("(use the recommended method)")
    # the recommended method itself is not sent to the recommended method
    own = monitored_point_decision(
        5.0, 6.0, 40.0, T_UM, questioned="non-linearity", recommended=True
    )
    assert own.verdict == "undecided" and "use the recommended method" not in own.reason
    assert monitored_point_decision(5.0, 6.0, float("nan"), T_UM).verdict == "undecided"
    # a design on which the estimate is not linear in its systematics: no verdict on its U(P)
    curved = monitored_point_decision(5.0, 6.0, 40.0, T_UM, curvature_ratio=3.2)
    assert curved.verdict == "undecided"
    assert curved.reason.startswith("linear U unreliable on this design (curvature ratio 3.20")
    assert monitored_point_decision(100.0, 6.0, 40.0, T_UM, curvature_ratio=3.2).verdict == "fail"
    # below the ratio's limit the linear U(P) stands without refits
    small = monitored_point_decision(5.0, 6.0, 40.0, T_UM, curvature_ratio=0.4)
    assert small.verdict == "pass"
    # above it: a refitted budget stands, and so does a linear one where the design's refits
    # moved u little (a planned design); where they moved it far (the grid), it does not
    refitted = monitored_point_decision(5.0, 6.0, 40.0, T_UM, curvature_ratio=3.2, refitted=True)
    assert refitted.verdict == "pass"
    linear = monitored_point_decision(5.0, 6.0, 40.0, T_UM, curvature_ratio=1.3, refit_change=1.1)
    assert linear.verdict == "pass"
    moved = monitored_point_decision(5.0, 6.0, 40.0, T_UM, curvature_ratio=3.2, refit_change=4.0)
    assert moved.verdict == "undecided"
    assert moved.reason.startswith("linear U unreliable on this design (refits of this design")
    assert "4.00×" in moved.reason


def test_the_point_jacobian_moves_p_by_delta_times_t() -> None:
    covariance = np.zeros((6, 6))
    covariance[3, 3] = 1e-6  # t_x only, u = 1e-3
    jac = point_jacobian(2.0)
    u_mm = np.sqrt(np.diag(jac @ covariance @ jac.T))
    np.testing.assert_allclose(u_mm, [2e-3, 0.0, 0.0], atol=1e-15)


def test_redecide_follows_a_new_tolerance() -> None:
    verdicts = {
        "S": {
            "weighted": {
                "error_um": 4.0,
                "expanded_uncertainty_um": 3.0,
                "expanded_point_um": 30.0,
                "verdict": "pass",
            },
            "monitoring": {"st": {"displacement_um": 8.0, "expanded_uncertainty_um": 1.0}},
        }
    }
    again = redecide_verdicts(verdicts, 5.0)
    assert again["S"]["weighted"]["verdict"] == "undecided"
    assert again["S"]["weighted"]["tolerance_um"] == 5.0
    assert again["S"]["monitoring"]["st"]["verdict"] == "fail"


@pytest.mark.parametrize(
    ("outliers", "nonlinear", "identified", "expected"),
    [
        (False, False, False, "unweighted"),
        (True, False, False, "robust"),
        (False, True, True, "robust"),
        (False, True, False, "unweighted"),
    ],
)
def test_the_recommendation_rule(
    outliers: bool, nonlinear: bool, identified: bool, expected: str
) -> None:
    methods = {"weighted", "unweighted", "robust"}
    assert recommend_method(methods, outliers, nonlinear, identified)[0] == expected
    assert recommend_method({"weighted"}, outliers, nonlinear, identified)[0] == "weighted"


def test_predicted_reading_binning_raises_no_alarm_on_replicated_poses() -> None:
    """Two replicated readings (a planned design's ends), linear sensor: binning by the measured
    reading sorts each pose's samples by their own noise and flags; by δ̂ it does not."""
    rng = np.random.default_rng(4)
    along = -0.999  # n · t: the beam against the plane's normal
    predicted = np.repeat([0.5, 3.5], 300)
    noise_mm = rng.normal(0.0, 2e-3, predicted.size)
    delta = predicted + noise_mm
    residuals_um = along * noise_mm * 1e3  # f = (n · t)(δ − δ̂)
    assert READING_WARNING in diagnose_fit(residuals_um, delta).warnings()
    assert READING_WARNING not in diagnose_fit(residuals_um, delta, along=along).warnings()
    spread = np.linspace(0.5, 3.5, predicted.size)
    curved = along * noise_mm * 1e3 + 10.0 * np.sin(2 * np.pi * spread / 3.0)
    found = diagnose_fit(curved, spread + noise_mm, along=along)
    assert READING_WARNING in found.warnings()  # a ±10 µm curve is still found


def test_pose_means_raise_no_alarm_on_a_pose_level_error() -> None:
    """113 poses × 5 samples, linear sensor, 20 seeds: each pose's samples share a 4 µm pose
    error (its plane-form and pose errors). With the samples' own scatter as error term the
    reading test takes it for structure in a tenth of the seeds; on the poses' means, with the
    scatter between poses as error term, in none. A ±10 µm curve over the readings is found."""
    alarms = {"samples": 0, "pose means": 0}
    for seed in range(7, 27):
        rng = np.random.default_rng(seed)
        along = -0.999
        poses = np.repeat(np.arange(113), 5)
        predicted = rng.uniform(0.5, 3.5, 113)[poses]
        noise_mm = rng.normal(0.0, 1.9e-3, poses.size)
        residuals_um = along * noise_mm * 1e3 + rng.normal(0.0, 4.0, 113)[poses]
        delta = predicted + noise_mm
        samples = diagnose_fit(residuals_um, delta, along=along)
        means = diagnose_fit(residuals_um, delta, along=along, poses=poses)
        alarms["samples"] += READING_WARNING in samples.warnings()
        alarms["pose means"] += READING_WARNING in means.warnings()
        curved = residuals_um + 10.0 * np.sin(2 * np.pi * predicted / 3.0)
        found = diagnose_fit(curved, delta, along=along, poses=poses)
        assert READING_WARNING in found.warnings()
    assert alarms["samples"] >= 2  # at α = 1e-3 a sound test flags ≥ 2 of 20 with p ≈ 2e-4
    assert alarms["pose means"] == 0


HOLES = np.array(
    [[0.0, 0.0, 0.0], [200.0, 0.0, 10.0], [0.0, 150.0, 5.0], [180.0, 160.0, 0.0], [90, 80, 40]]
)


def test_hole_threshold_is_the_sidak_quantile() -> None:
    from scipy import stats

    alpha = 1.0 - (1.0 - FALSE_ALARM) ** (1.0 / 5)
    assert hole_threshold(5) == pytest.approx(stats.chi2.isf(alpha, 3))


def test_hole_test_false_alarms_and_detection() -> None:
    """400 blunder-free stations at u = 55 µm: ≤ 2 % flagged (0.5 % designed, binomial slack);
    a 5 √3 u (5 × the hole's 3-D u) blunder is named in ≥ 90 % of 200 stations."""
    rng = np.random.default_rng(8)
    ids = ["H1", "H2", "H3", "H4", "H5"]
    u_mm = 0.055
    false = found = 0
    for k in range(400):
        wcs = HOLES + rng.normal(0.0, u_mm, HOLES.shape) + 1000.0
        false += check_holes(HOLES, wcs, hole_ids=ids, u_mm=u_mm).blunder is not None
        if k < 200:
            direction = rng.normal(size=3)
            wcs[2] += 5 * np.sqrt(3) * u_mm * direction / np.linalg.norm(direction)
            found += check_holes(HOLES, wcs, hole_ids=ids, u_mm=u_mm).blunder == "H3"
    assert false <= 8
    assert found >= 180
