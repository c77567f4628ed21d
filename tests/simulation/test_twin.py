"""Known-truth tests of the digital twin through its public output (tables + truth)."""

from dataclasses import replace

import numpy as np
import polars as pl
import pytest
from numpy.typing import NDArray

from pipelines.simulation import NO_ERRORS, SCENARIOS, SimulatedDataset, simulate
from pipelines.simulation.assembly import STAGES

ATOL_PLANE_CONSTRAINT_MM = 1e-12  # exact readings satisfy Eq. 15 to rounding
ATOL_STATION_MM = 1e-9  # R_w O^CP + T_w = O^W
ATOL_DIRECTION = 1e-12  # R_w t^CP = t^W, unit vectors
ATOL_DISPLACEMENT_UM = 1e-12
ATOL_VALIDATION_PLANE_MM = 1e-9  # noise-free CMM planes are the true transported planes

REQUIRED_SCENARIOS = ("demo", "noise-free", "noise-only", "paper", "pivot")


def _rotation_eq6(angles_deg: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rx(α) Ry(β) Rz(γ) built from elementary matrices, independent of geometry.rotation."""
    out = []
    for a, b, g in np.deg2rad(angles_deg):
        rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
        ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
        rz = np.array([[np.cos(g), -np.sin(g), 0], [np.sin(g), np.cos(g), 0], [0, 0, 1]])
        out.append(rx @ ry @ rz)
    return np.array(out)


@pytest.fixture(scope="module")
def noise_free() -> SimulatedDataset:
    return simulate(SCENARIOS["noise-free"], 7)


@pytest.fixture(scope="module")
def pivot_noise_free() -> SimulatedDataset:
    return simulate(replace(SCENARIOS["pivot"], errors=NO_ERRORS), 3)


def test_required_scenarios_exist() -> None:
    for name in REQUIRED_SCENARIOS:
        assert SCENARIOS[name].name == name
    assert SCENARIOS["pivot"].pivot_mm != (0.0, 0.0, 0.0)
    budget = SCENARIOS["noise-only"].errors
    assert budget.sensor_sigma_um > 0 and budget.pose_rotation_sigma_urad > 0
    assert budget.nonlinearity_um == 0 and budget.flatness_pv_um == 0 and not budget.saturation


@pytest.mark.parametrize("fixture", ["noise_free", "pivot_noise_free"])
def test_noise_free_readings_satisfy_plane_constraint(
    fixture: str, request: pytest.FixtureRequest
) -> None:
    sim = request.getfixturevalue(fixture)
    poses = sim.tables["calibration/poses.csv"]
    pivot = np.array(sim.truth["pivot_mm"])
    for sensor_id, truth in sim.truth["sensors"].items():
        rows = poses.filter(pl.col("sensor_id") == sensor_id)
        rotations = _rotation_eq6(rows.select("alpha_deg", "beta_deg", "gamma_deg").to_numpy())
        translations = rows.select("l_mm", "m_mm", "n_mm").to_numpy()
        n0 = np.array(truth["plane0_cpcs"]["normal"])
        d0 = truth["plane0_cpcs"]["offset_mm"]
        normals = rotations @ n0
        offsets = d0 + n0 @ pivot - np.einsum("ij,ij->i", normals, pivot + translations)
        points = np.array(truth["origin_cpcs_mm"]) + rows["delta_mm"].to_numpy()[
            :, None
        ] * np.array(truth["direction_cpcs"])
        residual = np.einsum("ij,ij->i", normals, points) + offsets
        np.testing.assert_allclose(residual, 0.0, atol=ATOL_PLANE_CONSTRAINT_MM)


def test_pose_zero_reads_mid_range(noise_free: SimulatedDataset) -> None:
    poses = noise_free.tables["calibration/poses.csv"]
    zero = poses.filter(
        (pl.col("alpha_deg") == 0) & (pl.col("beta_deg") == 0) & (pl.col("n_mm") == 0)
    )
    assert zero.height == len(noise_free.truth["sensors"])
    np.testing.assert_allclose(zero["delta_mm"].to_numpy(), 2.0, atol=1e-12)


def test_station_transforms_carry_cpcs_onto_wcs(noise_free: SimulatedDataset) -> None:
    for truth in noise_free.truth["sensors"].values():
        rotation = np.array(truth["cpcs2wcs"]["rotation"])
        translation = np.array(truth["cpcs2wcs"]["translation_mm"])
        np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
        assert np.linalg.det(rotation) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(
            rotation @ truth["origin_cpcs_mm"] + translation,
            truth["origin_wcs_mm"],
            atol=ATOL_STATION_MM,
        )
        np.testing.assert_allclose(
            rotation @ truth["direction_cpcs"], truth["direction_wcs"], atol=ATOL_DIRECTION
        )
        assert np.linalg.norm(truth["direction_cpcs"]) == pytest.approx(1.0, abs=1e-15)


def test_wcs_truths_are_the_papers_table3(noise_free: SimulatedDataset) -> None:
    sp1 = noise_free.truth["sensors"]["SP1"]
    assert sp1["positioner"] == "SP 1"
    np.testing.assert_allclose(sp1["origin_wcs_mm"], [-1680.845, -748.645, 123.805], atol=0)
    expected_t = np.array([-0.028, 0.910, -0.414]) / np.linalg.norm([-0.028, 0.910, -0.414])
    np.testing.assert_allclose(sp1["direction_wcs"], expected_t, atol=1e-15)
    assert list(noise_free.truth["sensors"]) == ["SP1", "AP1", "AP2", "HP1", "HP2", "SP2"]


def test_noise_free_tracker_holes_are_the_transformed_cpcs_holes(
    noise_free: SimulatedDataset,
) -> None:
    holes = noise_free.tables["calibration/datum_holes.csv"]
    tracker = noise_free.tables["tracker/datum_holes.csv"]
    cpcs = holes.select("x_mm", "y_mm", "z_mm").to_numpy()
    for sensor_id, truth in noise_free.truth["sensors"].items():
        rows = tracker.filter(pl.col("sensor_id") == sensor_id)
        assert rows["hole_id"].to_list() == holes["hole_id"].to_list()
        expected = cpcs @ np.array(truth["cpcs2wcs"]["rotation"]).T + np.array(
            truth["cpcs2wcs"]["translation_mm"]
        )
        np.testing.assert_allclose(
            rows.select("x_mm", "y_mm", "z_mm").to_numpy(), expected, atol=ATOL_STATION_MM
        )
    assert holes.height == 5
    assert "u_mm" not in tracker.columns  # optional column; an exact tracker states none


def test_tracker_uncertainty_column_is_the_mpe_sigma() -> None:
    sim = simulate(SCENARIOS["demo"], 12)
    tracker = sim.tables["tracker/datum_holes.csv"]
    position = np.array(SCENARIOS["demo"].tracker_position_wcs_mm)
    true_wcs = []
    for row in tracker.iter_rows(named=True):
        truth = sim.truth["sensors"][row["sensor_id"]]
        hole = np.array(sim.truth["datum_holes_cpcs_mm"][row["hole_id"]])
        true_wcs.append(
            np.array(truth["cpcs2wcs"]["rotation"]) @ hole + truth["cpcs2wcs"]["translation_mm"]
        )
    distance_m = np.linalg.norm(np.array(true_wcs) - position, axis=1) / 1000.0
    expected_mm = (15.0 + 6.0 * distance_m) / 2.0 / 1000.0  # σ = MPE / 2
    np.testing.assert_allclose(tracker["u_mm"].to_numpy(), expected_mm, rtol=1e-12)


def test_noise_free_validation_is_exact(noise_free: SimulatedDataset) -> None:
    planes = noise_free.tables["validation/planes.csv"]
    readings = noise_free.tables["validation/readings.csv"].join(
        planes, on=["sensor_id", "pose_id"]
    )
    for sensor_id, truth in noise_free.truth["sensors"].items():
        rows = readings.filter(pl.col("sensor_id") == sensor_id)
        points = np.array(truth["origin_cpcs_mm"]) + rows["delta_mm"].to_numpy()[
            :, None
        ] * np.array(truth["direction_cpcs"])
        normals = rows.select("nx", "ny", "nz").to_numpy()
        error = np.einsum("ij,ij->i", normals, points) + rows["d_mm"].to_numpy()
        np.testing.assert_allclose(error, 0.0, atol=ATOL_VALIDATION_PLANE_MM)
        delta = rows["delta_mm"].to_numpy()
        assert np.all((delta > 0.6) & (delta < 3.4))  # inside the usable window with margin


def test_monitoring_truth_is_offset_times_wcs_direction() -> None:
    sim = simulate(SCENARIOS["demo"], 11)
    for truth in sim.truth["sensors"].values():
        stages = truth["monitoring"]["stages"]
        assert list(stages) == list(STAGES)
        for summary in stages.values():
            np.testing.assert_allclose(
                summary["displacement_wcs_um"],
                summary["settled_offset_um"] * np.array(truth["direction_wcs"]),
                atol=ATOL_DISPLACEMENT_UM,
            )
        assert stages["Prewrite"]["settled_offset_um"] == 0.0
    # SP1 after the spar: Table 4's D = (-0.1, 2.3, -1.0) µm projected on t^W.
    sp1 = sim.truth["sensors"]["SP1"]
    expected = np.dot([-0.1, 2.3, -1.0], sp1["direction_wcs"])
    assert sp1["monitoring"]["stages"]["Spar"]["settled_offset_um"] == pytest.approx(expected)


def test_noise_free_monitoring_readings_follow_the_offsets(noise_free: SimulatedDataset) -> None:
    distances = noise_free.tables["monitoring/distances.csv"]
    stages = noise_free.tables["monitoring/stages.csv"]
    for sensor_id, truth in noise_free.truth["sensors"].items():
        rows = distances.filter(pl.col("sensor_id") == sensor_id)
        time = rows["time"].to_numpy()
        offset_um = (rows["delta_mm"].to_numpy() - truth["monitoring"]["baseline_reading_mm"]) * 1e3
        for stage in stages.iter_rows(named=True):
            inside = (time >= stage["start"]) & (time <= stage["end"])
            expected = truth["monitoring"]["stages"][stage["stage"]]
            settled = inside & (time >= stage["end"] - 0.25 * (stage["end"] - stage["start"]))
            np.testing.assert_allclose(offset_um[settled], expected["settled_offset_um"], atol=1e-9)
            assert offset_um[inside].min() == pytest.approx(
                expected["true_offset_min_um"], abs=1e-9
            )


def test_iso_time_option_writes_iso_timestamps() -> None:
    sim = simulate(replace(SCENARIOS["demo"], time_format="iso", repeats=1), 1)
    stages = sim.tables["monitoring/stages.csv"]
    assert stages["start"].to_list()[:2] == ["2021-06-01T08:00:00.000Z", "2021-06-01T08:01:35.000Z"]
    times = sim.tables["monitoring/distances.csv"]["time"]
    assert times[0] == "2021-06-01T08:00:00.250Z"
    parsed = times.str.to_datetime("%Y-%m-%dT%H:%M:%S%.3fZ", time_zone="UTC")
    assert parsed.null_count() == 0


def test_same_seed_same_tables_different_seed_different_data() -> None:
    a = simulate(SCENARIOS["demo"], 5)
    b = simulate(SCENARIOS["demo"], 5)
    c = simulate(SCENARIOS["demo"], 6)
    assert a.tables.keys() == b.tables.keys()
    for name in a.tables:
        assert a.tables[name].equals(b.tables[name]), name
    assert a.truth == b.truth
    assert not a.tables["calibration/poses.csv"]["delta_mm"].equals(
        c.tables["calibration/poses.csv"]["delta_mm"]
    )
    assert (
        a.truth["sensors"]["SP1"]["origin_cpcs_mm"] != c.truth["sensors"]["SP1"]["origin_cpcs_mm"]
    )


def test_demo_is_modest() -> None:
    sim = simulate(SCENARIOS["demo"], 2021)
    poses = sim.tables["calibration/poses.csv"]
    per_run = poses.group_by("sensor_id", "repeat").len()["len"]
    assert int(per_run.max()) <= 3000  # type: ignore[arg-type]
    assert poses.select("sensor_id", "repeat").unique().height == 6 * 3
    assert poses.select("sensor_id", "repeat", "sample").unique().height == poses.height


def test_oversampling_repeats_the_pose_with_fresh_probe_noise() -> None:
    exact = simulate(replace(SCENARIOS["noise-free"], samples_per_pose=2), 8)
    delta = exact.tables["calibration/poses.csv"]["delta_mm"].to_numpy()
    assert np.array_equal(delta[0::2], delta[1::2])
    sigma_um = 2.0
    noisy = simulate(
        replace(
            SCENARIOS["noise-free"],
            samples_per_pose=2,
            errors=replace(NO_ERRORS, sensor_sigma_um=sigma_um),
        ),
        8,
    )
    poses = noisy.tables["calibration/poses.csv"]
    assert poses.height == 6 * 525 * 2  # six sensors, the 525-pose grid, two readings each
    pairs_um = 1000.0 * np.diff(poses["delta_mm"].to_numpy().reshape(-1, 2), axis=1)
    # The difference of two independent readings has SD σ√2 (3150 pairs: SE ≈ 1.3 %).
    assert np.std(pairs_um, ddof=1) == pytest.approx(sigma_um * np.sqrt(2), rel=0.06)


def test_scenario_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="n_datum_holes must be 3 … 8, got 2"):
        simulate(replace(SCENARIOS["demo"], n_datum_holes=2), 1)
    with pytest.raises(ValueError, match="repeats and samples_per_pose must be ≥ 1, got 0 and 1"):
        simulate(replace(SCENARIOS["demo"], repeats=0), 1)
