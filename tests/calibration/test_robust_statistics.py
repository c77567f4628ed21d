"""What issue 10 asks `robust` to show, measured on the twin's error models (slow, ≈ 20 s).

Scenario of every test (tests/calibration/robust_twin.py): the paper's first sensor (CPCS), a
design with large tilts generated directly — α, β, γ uniform within ±3°, l, m within ±1 mm, n
chosen so the nominal reading is uniform over the window [0.4, 3.6] mm — probe noise σ = 2 µm,
no hexapod noise, CMM σ = 0.3 µm on 9 × 9 plane points over ±50 mm.
"""

import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from pipelines.calibration import calibrate
from pipelines.calibration.robust import calibrate_robust

sys.path.insert(0, str(Path(__file__).parent))
from robust_twin import WINDOW_MM, errors, large_tilt_samples

pytestmark = pytest.mark.slow

SEEDS = 20
N_SAMPLES = 8000
NONLINEARITY_UM = 10.0  # cubic, ±10 µm over the 4 mm range (±0.25 % FS)
FORM_UM = 3.0  # peak form of the plane over the CMM patch
MAX_ORIGIN_RMS_UM = 3.0
MAX_DIRECTION_RMS_DEG = 0.1
UNWEIGHTED_FACTOR = 3.0
GLITCH_FRACTION = 0.01  # glitches of ± U(50, 300) µm
GLITCH_SEEDS = 10
GLITCH_SAMPLES = 4000
GLITCH_ERROR_FACTOR = 1.2
MIN_RECALL = 0.95
MAX_FALSE_FLAG_RATE = 0.005
NOISE_FACTOR = 1.1


def _rms(values: list[NDArray[np.float64]] | list[float]) -> NDArray[np.float64]:
    return np.asarray(np.sqrt(np.mean(np.square(np.asarray(values)), axis=0)))


def test_nonlinearity_and_plane_form_with_large_tilts() -> None:
    robust_o, robust_t, plain_o, plain_t = [], [], [], []
    for seed in range(SEEDS):
        s = large_tilt_samples(
            seed, n_poses=N_SAMPLES, nonlinearity_um=NONLINEARITY_UM, form_um=FORM_UM
        )
        plain = calibrate(
            s.normals, s.offsets_mm, s.delta_mm, method="unweighted", range_mm=WINDOW_MM
        )
        robust = calibrate_robust(
            s.normals, s.offsets_mm, s.delta_mm, range_mm=WINDOW_MM, geometry=s.geometry
        )
        for origins, angles, result in ((robust_o, robust_t, robust), (plain_o, plain_t, plain)):
            o, t = errors(result.origin_mm, result.direction)
            origins.append(o)
            angles.append(t)
    robust_o_rms, plain_o_rms = _rms(robust_o), _rms(plain_o)
    robust_t_rms, plain_t_rms = float(_rms(robust_t)), float(_rms(plain_t))
    print(
        f"robust O RMS {robust_o_rms} µm, t {robust_t_rms:.3f}°; "
        f"unweighted O RMS {plain_o_rms} µm, t {plain_t_rms:.3f}°"
    )
    assert np.all(robust_o_rms <= MAX_ORIGIN_RMS_UM)
    assert robust_t_rms <= MAX_DIRECTION_RMS_DEG
    assert plain_o_rms.max() >= UNWEIGHTED_FACTOR * robust_o_rms.max()  # the worst axis of O
    assert plain_t_rms >= UNWEIGHTED_FACTOR * robust_t_rms


def test_glitches_are_flagged_and_barely_move_the_fit() -> None:
    with_glitches, without, recalls, false_rates = [], [], [], []
    for seed in range(GLITCH_SEEDS):
        clean = large_tilt_samples(seed, n_poses=GLITCH_SAMPLES)
        hit = large_tilt_samples(seed, n_poses=GLITCH_SAMPLES, glitch_fraction=GLITCH_FRACTION)
        for samples, out in ((clean, without), (hit, with_glitches)):
            result = calibrate_robust(
                samples.normals, samples.offsets_mm, samples.delta_mm, range_mm=WINDOW_MM
            )
            o, t = errors(result.origin_mm, result.direction)
            out.append(np.append(o, t))
        inside = (hit.delta_mm >= WINDOW_MM[0]) & (hit.delta_mm <= WINDOW_MM[1])
        truth = hit.glitched[inside]
        assert result.outlier_mask is not None
        flagged = result.outlier_mask
        recalls.append(float((flagged & truth).sum() / truth.sum()))
        false_rates.append(float((flagged & ~truth).sum() / (~truth).sum()))
    ratio = _rms(with_glitches) / _rms(without)
    print(
        f"error ratio with/without glitches {ratio}, recall {np.mean(recalls):.3f}, "
        f"false {np.mean(false_rates):.4f}"
    )
    assert np.all(ratio <= GLITCH_ERROR_FACTOR)
    assert min(recalls) >= MIN_RECALL
    assert max(false_rates) <= MAX_FALSE_FLAG_RATE


def test_noise_only_costs_little() -> None:
    robust_errors, plain_errors = [], []
    for seed in range(GLITCH_SEEDS):
        s = large_tilt_samples(seed, n_poses=GLITCH_SAMPLES)
        plain = calibrate(
            s.normals, s.offsets_mm, s.delta_mm, method="unweighted", range_mm=WINDOW_MM
        )
        robust = calibrate_robust(s.normals, s.offsets_mm, s.delta_mm, range_mm=WINDOW_MM)
        for out, result in ((robust_errors, robust), (plain_errors, plain)):
            o, t = errors(result.origin_mm, result.direction)
            out.append(np.append(o, t))
    ratio = _rms(robust_errors) / _rms(plain_errors)
    print(f"robust / unweighted RMS per O axis and t: {ratio}")
    assert np.all(ratio <= NOISE_FACTOR)
