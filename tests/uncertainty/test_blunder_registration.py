"""Each method's WCS uncertainty uses the registration its WCS result uses: every method leaves
out a datum hole flagged as a blunder."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pipelines.iotools import read_dataset
from pipelines.registration import registration_of
from pipelines.run.record import CalibrationJob, Failure, resolve_settings
from pipelines.run.stages import calibrate_job, register_sensor, sensor_repeats
from pipelines.run.uncertainty import sensor_uncertainty, type_b_inputs
from pipelines.simulation import SCENARIOS, simulate, write_dataset
from pipelines.uncertainty.budget import wcs_budget

BLUNDER_MM = 0.5  # one datum hole 0.5 mm off (the case), tracker ±(15 µm + 6 µm/m)
SCENARIO = replace(
    SCENARIOS["noise-only"],
    name="blunder",
    repeats=1,
    design="random",
    n_random_poses=120,
    n_validation_poses=4,
    monitoring=False,
    errors=replace(
        SCENARIOS["noise-only"].errors, blunder_hole_mm=BLUNDER_MM, blunder_hole_id="H2"
    ),
)


def test_robust_wcs_budget_leaves_out_the_blunder_hole(tmp_path: Path) -> None:
    folder = tmp_path / "blunder"
    write_dataset(simulate(SCENARIO, 3), folder)
    dataset = read_dataset(folder)
    settings = resolve_settings(dataset, None)
    sid = sorted(dataset.sensors)[0]
    registration = register_sensor(dataset, sid)
    assert not isinstance(registration, Failure)
    without = registration.without_blunder
    assert without is not None and "H2" not in without.hole_ids
    assert registration_of(registration, "robust") is without
    assert registration_of(registration, "weighted") is without
    repeat = sensor_repeats(dataset, sid)[0]
    results = {}
    for method in ("weighted", "robust"):
        result = calibrate_job(dataset, CalibrationJob(sid, repeat, method), settings)
        assert not isinstance(result, Failure)
        results[(repeat, method)] = result
    found = sensor_uncertainty(
        dataset, sid, results, registration, settings.pivot_mm, type_b_inputs(dataset)
    )
    for method, station in (("weighted", without), ("robust", without)):
        run = found.runs[(repeat, method)]
        result = results[(repeat, method)]
        assert run.wcs is not None and station.covariance is not None
        expected = wcs_budget(
            run.cpcs, result.origin_mm, result.direction, station.cpcs2wcs, station.covariance
        )
        np.testing.assert_allclose(run.wcs.covariance, expected.covariance, rtol=1e-12)
    # Four holes determine the frame less well than five: the registration term is larger.
    assert np.trace(without.covariance) > np.trace(registration.covariance)


@pytest.mark.parametrize("method", ["weighted", "unweighted", "robust"])
def test_without_a_registration_there_is_none(method: str) -> None:
    assert registration_of(None, method) is None
