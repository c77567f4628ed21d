"""The twin's systematic error sources (issue 10): cubic non-linearity, plane form, glitches,
blunder datum hole — each checked against its definition on otherwise noise-free data."""

from dataclasses import replace

import numpy as np
import polars as pl
import pytest

from pipelines.calibration import pose_planes
from pipelines.geometry.planes import Plane
from pipelines.geometry.rotation import rotation_matrices
from pipelines.simulation import NO_ERRORS, SCENARIOS, SimulatedDataset, simulate
from pipelines.simulation.systematic import PlaneForm, cubic_nonlinearity_mm

RANGE_MM = (0.0, 4.0)
AMPLITUDE_UM = 10.0
ATOL_UM = 1e-9
ATOL_MM = 1e-12
FORM_UM = 3.0


def test_cubic_is_plus_minus_amplitude_with_zero_mean_and_slope_over_the_range() -> None:
    delta = np.linspace(*RANGE_MM, 4001)
    error_um = (
        cubic_nonlinearity_mm(delta, amplitude_um=AMPLITUDE_UM, probe_range_mm=RANGE_MM) * 1e3
    )
    assert error_um[0] == pytest.approx(-AMPLITUDE_UM, abs=ATOL_UM)
    assert error_um[-1] == pytest.approx(AMPLITUDE_UM, abs=ATOL_UM)
    assert error_um[2000] == pytest.approx(0.0, abs=ATOL_UM)
    assert np.max(np.abs(error_um)) == pytest.approx(AMPLITUDE_UM, abs=ATOL_UM)
    slope, _ = np.polyfit(delta, error_um, 1)  # best straight line over the range
    assert abs(slope) < 1e-2  # µm/mm: zero up to the grid's discretisation (≈ 4e-3)
    assert abs(float(np.mean(error_um))) < ATOL_UM  # odd about the mid-range


def _noise_free(**errors: object) -> SimulatedDataset:
    scenario = replace(
        SCENARIOS["noise-free"],
        plane_format="points",
        errors=replace(NO_ERRORS, **errors),  # type: ignore[arg-type]
    )
    return simulate(scenario, 11)


def test_cubic_readings_are_true_distance_plus_the_cubic() -> None:
    flat = simulate(SCENARIOS["noise-free"], 11)
    cubic = simulate(
        replace(
            SCENARIOS["noise-free"],
            errors=replace(NO_ERRORS, nonlinearity_um=AMPLITUDE_UM, nonlinearity_shape="cubic"),
        ),
        11,
    )
    true = flat.tables["calibration/poses.csv"]["delta_mm"].to_numpy()
    read = cubic.tables["calibration/poses.csv"]["delta_mm"].to_numpy()
    expected = cubic_nonlinearity_mm(true, amplitude_um=AMPLITUDE_UM, probe_range_mm=RANGE_MM)
    np.testing.assert_allclose(read - true, expected, atol=ATOL_MM)


def test_plane_form_enters_points_and_readings_through_the_height_at_the_spot() -> None:
    sim = _noise_free(plane_form_um=FORM_UM)
    points = sim.tables["calibration/plane_points.csv"]
    poses = sim.tables["calibration/poses.csv"]
    for sensor_id, truth in sim.truth["sensors"].items():
        form = PlaneForm.from_truth(truth["plane_form"])
        plane = Plane(np.array(truth["plane0_cpcs"]["normal"]), truth["plane0_cpcs"]["offset_mm"])
        xyz = (
            points.filter(pl.col("sensor_id") == sensor_id)
            .select("x_mm", "y_mm", "z_mm")
            .to_numpy()
        )
        heights = plane.signed_distance_mm(xyz)
        np.testing.assert_allclose(heights, form.height_mm(xyz), atol=1e-10)
        assert np.max(np.abs(heights)) * 1e3 <= FORM_UM + 1e-9
        assert np.max(np.abs(heights)) * 1e3 > 0.3 * FORM_UM  # the patch sees the form
        rows = poses.filter(pl.col("sensor_id") == sensor_id)
        angles = rows.select("alpha_deg", "beta_deg", "gamma_deg").to_numpy()
        moves = rows.select("l_mm", "m_mm", "n_mm").to_numpy()
        normals, offsets = pose_planes(plane, angles, moves)
        spots = np.array(truth["origin_cpcs_mm"]) + rows["delta_mm"].to_numpy()[:, None] * np.array(
            truth["direction_cpcs"]
        )
        body = np.einsum("nji,nj->ni", rotation_matrices(np.deg2rad(angles)), spots - moves)
        residual = np.einsum("ij,ij->i", normals, spots) + offsets - form.height_mm(body)
        np.testing.assert_allclose(residual, 0.0, atol=1e-9)


def test_glitches_hit_the_stated_samples_by_50_to_300_um() -> None:
    clean = simulate(SCENARIOS["noise-free"], 5)
    hit = simulate(
        replace(SCENARIOS["noise-free"], errors=replace(NO_ERRORS, glitch_fraction=0.01)), 5
    )
    a, b = clean.tables["calibration/poses.csv"], hit.tables["calibration/poses.csv"]
    offset_um = np.abs(b["delta_mm"].to_numpy() - a["delta_mm"].to_numpy()) * 1e3
    n_glitched = 0
    for sensor_id, truth in hit.truth["sensors"].items():
        keys = {tuple(k) for k in truth["glitches_repeat_sample"]}
        rows = a.with_row_index().filter(pl.col("sensor_id") == sensor_id)
        marked = np.array(
            [(r, s) in keys for r, s in zip(rows["repeat"], rows["sample"], strict=True)]
        )
        sizes = offset_um[rows["index"].to_numpy()]
        assert np.all(sizes[~marked] == 0.0)
        assert np.all((sizes[marked] >= 50.0) & (sizes[marked] <= 300.0))
        n_glitched += int(marked.sum())
    assert 0.5 * 0.01 * a.height < n_glitched < 1.5 * 0.01 * a.height


def test_blunder_moves_one_hole_by_its_length_at_every_station() -> None:
    clean = simulate(SCENARIOS["noise-free"], 5)
    bad = simulate(
        replace(SCENARIOS["noise-free"], errors=replace(NO_ERRORS, blunder_hole_mm=0.5)), 5
    )
    a, b = clean.tables["tracker/datum_holes.csv"], bad.tables["tracker/datum_holes.csv"]
    moved = np.linalg.norm(
        b.select("x_mm", "y_mm", "z_mm").to_numpy() - a.select("x_mm", "y_mm", "z_mm").to_numpy(),
        axis=1,
    )
    is_h2 = (a["hole_id"] == "H2").to_numpy()
    np.testing.assert_allclose(moved[is_h2], 0.5, atol=1e-12)
    assert np.all(moved[~is_h2] == 0.0)
    assert all("blunder_hole_wcs_mm" in s for s in bad.truth["sensors"].values())


def test_sources_at_zero_leave_the_demo_unchanged() -> None:
    demo = simulate(SCENARIOS["demo"], 2021)
    same = simulate(
        replace(
            SCENARIOS["demo"],
            errors=replace(
                SCENARIOS["demo"].errors,
                glitch_fraction=0.0,
                plane_form_um=0.0,
                blunder_hole_mm=0.0,
            ),
        ),
        2021,
    )
    for name, table in demo.tables.items():
        assert table.equals(same.tables[name])
    assert all(
        "plane_form" not in s and "glitches_repeat_sample" not in s
        for s in demo.truth["sensors"].values()
    )
