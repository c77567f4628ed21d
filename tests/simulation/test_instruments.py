"""Instrument error models: noise levels are what the settings say, clipping, MPE → σ."""

import numpy as np
import pytest
from numpy.typing import NDArray

from pipelines.geometry.planes import Plane
from pipelines.simulation.instruments import (
    Flatness,
    actual_poses,
    cmm_measure_mm,
    make_flatness,
    nonlinearity_mm,
    probe_output_mm,
    surface_readings_mm,
    tracker_measure_mm,
    tracker_sigma_mm,
)

N_SAMPLES = 40_000
RTOL_SD = 0.03  # empirical SD within 3 % of σ (SE of an SD on 40 000 samples ≈ 0.35 %)
ATOL_SURFACE_MM = 1e-12  # the reading point lies on the real surface
PROBE_RANGE_MM = (0.0, 4.0)


def _probe(
    true_mm: NDArray[np.float64],
    rng: np.random.Generator,
    *,
    sigma_um: float = 0.0,
    nonlinearity_um: float = 0.0,
    saturation: bool = False,
) -> NDArray[np.float64]:
    return probe_output_mm(
        true_mm,
        rng,
        sigma_um=sigma_um,
        nonlinearity_um=nonlinearity_um,
        nonlinearity_phase_rad=0.0,
        probe_range_mm=PROBE_RANGE_MM,
        saturation=saturation,
    )


def test_sensor_noise_has_the_set_sigma() -> None:
    rng = np.random.default_rng(1)
    true = np.full(N_SAMPLES, 2.0)
    noise_um = (_probe(true, rng, sigma_um=2.5) - true) * 1000.0
    assert np.std(noise_um, ddof=1) == pytest.approx(2.5, rel=RTOL_SD)
    assert abs(np.mean(noise_um)) < 5 * 2.5 / np.sqrt(N_SAMPLES)


def test_zero_settings_give_the_true_distance_exactly() -> None:
    true = np.linspace(-1.0, 5.0, 101)
    assert np.array_equal(_probe(true, np.random.default_rng(0)), true)


def test_saturation_clips_at_the_physical_range() -> None:
    true = np.linspace(-1.0, 5.0, 601)
    clipped = _probe(true, np.random.default_rng(0), saturation=True, sigma_um=1.0)
    assert clipped.min() == 0.0 and clipped.max() == 4.0
    assert np.all(clipped[true < -0.01] == 0.0) and np.all(clipped[true > 4.01] == 4.0)
    inside = (true > 0.01) & (true < 3.99)
    assert np.all((clipped[inside] > 0.0) & (clipped[inside] < 4.0))


def test_nonlinearity_is_the_documented_sine() -> None:
    delta = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    error_um = 1000.0 * nonlinearity_mm(
        delta, amplitude_um=3.0, phase_rad=0.0, probe_range_mm=PROBE_RANGE_MM
    )
    np.testing.assert_allclose(error_um, [0.0, 3.0, 0.0, -3.0, 0.0], atol=1e-12)
    shifted = _probe(delta, np.random.default_rng(0), nonlinearity_um=3.0)
    np.testing.assert_allclose((shifted - delta) * 1000.0, error_um, atol=1e-9)


def test_pose_noise_has_the_set_sigmas() -> None:
    rng = np.random.default_rng(2)
    angles_deg = np.zeros((N_SAMPLES, 3))
    translations_mm = np.ones((N_SAMPLES, 3))
    angles_rad, moved_mm = actual_poses(
        angles_deg, translations_mm, rng, rotation_sigma_urad=3.0, translation_sigma_um=0.15
    )
    np.testing.assert_allclose(np.std(angles_rad * 1e6, axis=0, ddof=1), 3.0, rtol=RTOL_SD)
    np.testing.assert_allclose(
        np.std((moved_mm - 1.0) * 1000.0, axis=0, ddof=1), 0.15, rtol=RTOL_SD
    )


def test_tracker_sigma_follows_the_mpe_formula() -> None:
    tracker = np.array([0.0, 0.0, 0.0])
    points = np.array([[0.0, 0.0, 0.0], [3000.0, 0.0, 0.0], [0.0, 4000.0, 3000.0]])
    sigma_um = tracker_sigma_mm(points, tracker, (15.0, 6.0)) * 1000.0
    # MPE(L) = 15 µm + 6 µm/m · L, σ = MPE / 2: L = 0, 3, 5 m.
    np.testing.assert_allclose(sigma_um, [7.5, 16.5, 22.5], rtol=1e-12)
    # The paper's production site: ±57 µm at 7 m.
    assert 2 * 1000.0 * tracker_sigma_mm(np.array([[7000.0, 0, 0]]), tracker, (15, 6))[0] == (
        pytest.approx(57.0)
    )


@pytest.mark.parametrize("distance_m", [1.0, 6.0])
def test_tracker_noise_scale_matches_the_formula(distance_m: float) -> None:
    rng = np.random.default_rng(3)
    tracker = np.array([100.0, -200.0, 300.0])
    points = np.tile(tracker + np.array([0.0, 0.0, 1000.0 * distance_m]), (N_SAMPLES, 1))
    measured, sigma = tracker_measure_mm(
        points, rng, tracker_position_wcs_mm=tracker, mpe_um=(15.0, 6.0)
    )
    expected_um = (15.0 + 6.0 * distance_m) / 2.0
    np.testing.assert_allclose(sigma * 1000.0, expected_um, rtol=1e-12)
    np.testing.assert_allclose(
        np.std((measured - points) * 1000.0, axis=0, ddof=1), expected_um, rtol=RTOL_SD
    )


def test_cmm_noise_has_the_set_sigma() -> None:
    rng = np.random.default_rng(4)
    points = np.zeros((N_SAMPLES, 3))
    measured = cmm_measure_mm(points, rng, sigma_um=1.0)
    np.testing.assert_allclose(np.std(measured * 1000.0, axis=0, ddof=1), 1.0, rtol=RTOL_SD)


def test_flatness_is_bounded_by_its_peak_to_valley() -> None:
    flatness = make_flatness(np.random.default_rng(5), pv_um=2.5)
    grid = np.stack(np.meshgrid(np.linspace(-300, 300, 201), np.linspace(-300, 300, 201)), -1)
    points = np.concatenate([grid, np.zeros((*grid.shape[:2], 1))], axis=-1)
    height_um = flatness.height_mm(points) * 1000.0
    assert height_um.max() - height_um.min() <= 2.5 + 1e-12
    assert height_um.max() - height_um.min() > 1.0  # not trivially flat


def _rot_x(angle_rad: float) -> NDArray[np.float64]:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def test_reading_meets_the_real_surface() -> None:
    """The point O + δ t at each pose maps back to a body point on the non-flat surface."""
    plane0 = Plane(normal=np.array([0.0, 0.0, 1.0]), offset_mm=-130.0)
    origin = np.array([18.0, -132.0, 131.8])
    direction = np.array([0.0, 0.307, -0.949]) / np.linalg.norm([0.0, 0.307, -0.949])
    spot = origin + 1.9 * direction  # phases put a crest of h (1.5 µm) at the beam's spot
    wavelengths = (40.0, 70.0)
    phases = (
        float(np.pi / 2 - 2 * np.pi * spot[0] / wavelengths[0]),
        float(np.pi / 2 - 2 * np.pi * spot[1] / wavelengths[1]),
    )
    flatness = Flatness(pv_mm=0.003, wavelengths_mm=wavelengths, phases_rad=phases)
    angles = np.deg2rad(np.linspace(-0.6, 0.6, 9))
    rotations = np.array([_rot_x(float(a)) for a in angles])
    translations = np.column_stack([np.zeros(9), np.zeros(9), np.linspace(-1, 1, 9)])
    pivot = np.array([5.0, -10.0, 20.0])
    delta = surface_readings_mm(origin, direction, plane0, rotations, translations, pivot, flatness)
    points = origin + delta[:, None] * direction
    body = np.einsum("nji,nj->ni", rotations, points - pivot - translations) + pivot
    on_surface = body @ plane0.normal + plane0.offset_mm - flatness.height_mm(body)
    np.testing.assert_allclose(on_surface, 0.0, atol=ATOL_SURFACE_MM)
    flat = surface_readings_mm(origin, direction, plane0, rotations, translations, pivot, None)
    assert np.min(np.abs(delta - flat)) > 1e-3  # the µm-size surface error is really there
