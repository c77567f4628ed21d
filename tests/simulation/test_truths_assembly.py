"""Station transforms (method.md §5) and the assembly-stage offsets (Table 4)."""

import numpy as np
import pytest

from pipelines.simulation.assembly import (
    ACTIVE_FRACTION,
    STAGES,
    make_timeline,
    offset_series_um,
    settled_offsets_um,
    vibration_amplitudes_um,
)
from pipelines.simulation.truths import aligning_rotation, station_transform, unit

ATOL_ROTATION = 1e-12
ATOL_OFFSET_UM = 1e-9


@pytest.mark.parametrize(
    ("source", "target"),
    [
        ((0.0, 0.3, -0.95), (-0.028, 0.910, -0.414)),
        ((0.0, 0.0, 1.0), (0.0, 0.0, 1.0)),
        ((0.0, 0.0, 1.0), (0.0, 0.0, -1.0)),
        ((1.0, 2.0, 3.0), (-1.0, -2.0, -3.0)),
    ],
)
def test_aligning_rotation_is_a_rotation_taking_source_to_target(
    source: tuple[float, float, float], target: tuple[float, float, float]
) -> None:
    rotation = aligning_rotation(source, target)
    np.testing.assert_allclose(rotation @ unit(source), unit(target), atol=ATOL_ROTATION)
    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=ATOL_ROTATION)
    assert np.linalg.det(rotation) == pytest.approx(1.0, abs=ATOL_ROTATION)


def test_station_transform_spin_keeps_the_beam_and_moves_the_rest() -> None:
    o_cp, t_cp = np.array([18.0, -132.0, 131.8]), unit([0.0, 0.307, -0.949])
    o_w, t_w = np.array([-1680.845, -748.645, 123.805]), unit([-0.028, 0.910, -0.414])
    r1, tr1 = station_transform(o_cp, t_cp, o_w, t_w, 0.0)
    r2, tr2 = station_transform(o_cp, t_cp, o_w, t_w, 1.0)
    for rotation, translation in ((r1, tr1), (r2, tr2)):
        np.testing.assert_allclose(rotation @ o_cp + translation, o_w, atol=1e-9)
        np.testing.assert_allclose(rotation @ t_cp, t_w, atol=ATOL_ROTATION)
    assert np.linalg.norm(r1 - r2) > 0.5


def test_unit_refuses_a_zero_vector() -> None:
    with pytest.raises(ValueError, match="cannot normalise a zero vector"):
        unit([0.0, 0.0, 0.0])


def test_table4_offsets_and_amplitudes() -> None:
    t_sp1 = unit([-0.028, 0.910, -0.414])
    settled = settled_offsets_um(0, t_sp1)
    assert settled.shape == (len(STAGES),) and settled[0] == 0.0
    assert settled[1] == pytest.approx(np.dot([-0.1, 2.3, -1.0], t_sp1))
    amplitudes = vibration_amplitudes_um(5)  # SP2
    assert amplitudes[0] == 0.0
    assert amplitudes[4] == pytest.approx(0.5 * (77.5 + 82.4))  # Lower panel −82.4…77.5 µm


def test_offset_series_vibrates_during_and_settles_after_each_stage() -> None:
    timeline = make_timeline(duration_s=100.0, gap_s=10.0, period_s=0.25)
    settled = np.array([0.0, 2.0, -1.5, 3.0, 0.5, 1.0])
    amplitudes = np.array([0.0, 50.0, 20.0, 30.0, 60.0, 40.0])
    offsets = offset_series_um(
        timeline, settled, amplitudes, frequency_hz=0.2, phases_rad=np.zeros(6)
    )
    time = timeline.time_s
    assert not np.any(np.isin(time, np.concatenate([timeline.starts_s, timeline.ends_s])))
    for k in range(len(STAGES)):
        start, end = timeline.starts_s[k], timeline.ends_s[k]
        settled_part = (time >= start + ACTIVE_FRACTION * (end - start)) & (time <= end)
        np.testing.assert_allclose(offsets[settled_part], settled[k], atol=ATOL_OFFSET_UM)
        during = (time >= start) & (time <= end)
        swing = offsets[during] - settled[k]
        if amplitudes[k] > 0:
            assert 0.85 * amplitudes[k] < np.max(np.abs(swing)) <= amplitudes[k] + 5.0
    gap = (time > timeline.ends_s[0]) & (time < timeline.starts_s[1])
    np.testing.assert_allclose(offsets[gap], settled[0], atol=ATOL_OFFSET_UM)
