"""The calibration plane's uncertainty from its CMM points (issue 8, part 1: "per-point u for
plane_points"): the closed form on a grid, the fit repeated on noisy points, the run's wiring."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pipelines.calibration.constraint import tangent_basis
from pipelines.geometry.planes import fit_plane
from pipelines.iotools import read_dataset
from pipelines.run.run_json import uncertainty_json
from pipelines.run.uncertainty import (
    plane_points_uncertainty,
    run_geometry,
    sensor_type_b_inputs,
)
from pipelines.simulation import SCENARIOS, simulate, write_dataset
from pipelines.simulation.twin import declared_uncertainty
from pipelines.uncertainty.plane_fit import plane_fit_uncertainty

U_POINT_MM = 1e-3  # a CMM point uncertain by 1 µm per axis
GRID = np.linspace(-50.0, 50.0, 5)  # 5 × 5 points over ±50 mm, as the twin's CMM measures
FITS = 4000  # SD estimated to ≈ 1.1 % (1/√(2·FITS))
SD_RTOL = 0.05


def _grid_points(normal: np.ndarray) -> np.ndarray:
    e = tangent_basis(normal)
    a, b = np.meshgrid(GRID, GRID, indexing="ij")
    return (
        np.array([10.0, -20.0, 5.0]) + np.outer(a.ravel(), e[:, 0]) + np.outer(b.ravel(), e[:, 1])
    )


def test_grid_closed_form() -> None:
    normal = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0])
    found = plane_fit_uncertainty(_grid_points(normal), normal, U_POINT_MM)
    lever_mm2 = 5 * np.sum(GRID**2)  # Σ a_k² over the 25 points, per tangent axis
    np.testing.assert_allclose(
        found.tilt_covariance_rad2, np.eye(2) * U_POINT_MM**2 / lever_mm2, rtol=1e-9, atol=1e-20
    )
    assert found.offset_sd_mm == pytest.approx(U_POINT_MM / 5.0, rel=1e-12)
    np.testing.assert_allclose(found.centroid_mm, [10.0, -20.0, 5.0], atol=1e-9)
    assert found.tilt_sd_urad() == pytest.approx([1e3 / np.sqrt(lever_mm2)] * 2, rel=1e-9)


def test_agrees_with_refitting_noisy_points() -> None:
    rng = np.random.default_rng(5)
    normal = np.array([0.0, 0.3, 1.0]) / np.linalg.norm([0.0, 0.3, 1.0])
    points = _grid_points(normal)[::2]  # 13 points: an irregular, anisotropic layout
    predicted = plane_fit_uncertainty(points, normal, U_POINT_MM)
    e, centroid = tangent_basis(normal), points.mean(axis=0)
    tilts, offsets = np.empty((FITS, 2)), np.empty(FITS)
    for k in range(FITS):
        plane = fit_plane(points + rng.normal(0.0, U_POINT_MM, points.shape))
        n = plane.normal if plane.normal @ normal > 0 else -plane.normal
        tilts[k] = n @ e  # small-angle tilts of the fitted normal about the tangent axes
        offsets[k] = plane.signed_distance_mm(centroid[np.newaxis])[0] * np.sign(plane.normal @ n)
    np.testing.assert_allclose(
        tilts.std(axis=0), np.sqrt(np.diag(predicted.tilt_covariance_rad2)), rtol=SD_RTOL
    )
    assert offsets.std() == pytest.approx(predicted.offset_sd_mm, rel=SD_RTOL)


def test_refuses_collinear_points_and_no_u() -> None:
    line = np.outer(np.linspace(0.0, 1.0, 5), [1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="collinear"):
        plane_fit_uncertainty(line, [0.0, 0.0, 1.0], U_POINT_MM)
    with pytest.raises(ValueError, match="must be a finite number > 0"):
        plane_fit_uncertainty(_grid_points(np.array([0.0, 0.0, 1.0])), [0.0, 0.0, 1.0], 0.0)


def test_a_run_with_plane_points_takes_the_plane_u_from_them(tmp_path: Path) -> None:
    scenario = replace(SCENARIOS["plane-points"], repeats=1, monitoring=False)
    assert {"plane_normal_urad", "plane_offset_um"}.isdisjoint(declared_uncertainty(scenario))
    write_dataset(simulate(scenario, 4), tmp_path / "points")
    dataset = read_dataset(tmp_path / "points")
    sid = sorted(dataset.sensors)[0]
    found = plane_points_uncertainty(dataset, sid)
    assert found is not None and found.n_points == 25
    # What the twin would declare for the same CMM (σ/√Σa² per tilt axis, σ/5 for the offset).
    plain = declared_uncertainty(replace(scenario, plane_format="plane"))
    np.testing.assert_allclose(found.tilt_sd_urad(), plain["plane_normal_urad"], rtol=0.02)
    assert found.offset_sd_mm * 1e3 == pytest.approx(plain["plane_offset_um"], rel=1e-6)
    repeat = min(r for s, r in dataset.pose_runs if s == sid)
    geometry, _ = run_geometry(dataset, sid, repeat, dataset.manifest.pivot_mm)
    assert geometry.plane_tilt_covariance_rad2 is not None
    np.testing.assert_allclose(geometry.plane_reference_mm, found.centroid_mm)
    recorded = uncertainty_json(dataset)["plane_from_points"][sid]
    assert recorded["n_points"] == 25
    # measured from the points, not an instrument-class default
    inputs = sensor_type_b_inputs(dataset, sid)
    for name in ("plane_normal_urad", "plane_offset_um"):  # the scenario declares plane_form_um
        assert name not in inputs.defaulted()
        assert inputs.sources[name].startswith("calibration/plane_points.csv")
    assert inputs.plane_offset_um == pytest.approx(found.offset_sd_mm * 1e3)
    assert "plane_normal_urad" not in uncertainty_json(dataset)["defaulted_inputs"][sid]
    assert recorded["tilt_urad"] == pytest.approx(found.tilt_sd_urad(), rel=1e-5)
    stated = replace(
        dataset,
        manifest=replace(
            dataset.manifest,
            uncertainty={**dataset.manifest.uncertainty, "plane_normal_urad": 5.0},
        ),
    )
    assert plane_points_uncertainty(stated, sid) is None  # a stated plane u wins
