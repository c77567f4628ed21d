"""Drift on the digital twin with the real per-dataset pipeline (process_dataset_plain).

Four nights of the same six sensors: three with repeat-level noise only, then a night on which
sensor SP1's mount has moved by 30 µm in the world frame. The error budget is a quiet one
(probe noise 0.2 µm, tracker 1 µm + 0.5 µm/m, no non-linearity or flatness error) so that the
calibration repeatability is a few µm and the 30 µm move stands clear of it; each night is a new
seed, so probe, hexapod and tracker noise all change between nights.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipelines.nightly.runner import NightlySummary, run_nightly
from pipelines.nightly.settings import NightlySettings
from tests.nightly.twin_nights import QUIET_NIGHT_ERRORS

simulation = pytest.importorskip("pipelines.simulation")
truths = pytest.importorskip("pipelines.simulation.truths")

MOVE_UM = 30.0
MOVED_SENSOR = "SP1"
SETTINGS = NightlySettings(settle_seconds=0.0)


def _scenario(name: str) -> object:
    return dataclasses.replace(
        simulation.SCENARIOS["demo"],
        name=name,
        repeats=5,
        monitoring=False,
        n_validation_poses=0,
        sensor_jitter_mm=0.0,  # the end effector is placed the same way every night
        sensor_jitter_deg=0.0,
        errors=QUIET_NIGHT_ERRORS,
    )


def _night(inbox: Path, out: Path, n: int) -> NightlySummary:
    sim = simulation.simulate(_scenario(f"night-{n}"), seed=1000 + n)
    simulation.write_dataset(sim, inbox / f"night-{n}")
    summary = run_nightly(inbox, out, settings=SETTINGS, log=lambda _: None)
    processed = summary.by_action("process")
    assert [(d.dataset_id, d.status) for d in processed] == [(f"night-{n}", "done")]
    return summary


@pytest.mark.slow
def test_moved_mount_is_flagged_and_repeat_noise_is_not(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    for n in (1, 2, 3):
        _night(inbox, out, n)
    quiet_nights = [pl.read_csv(out / f"night-{n}" / "drift.csv") for n in (2, 3)]
    for frame in quiet_nights:
        # sensors × methods × frames × references
        assert frame.filter(pl.col("n_history") > 0).height == 6 * 3 * 2 * 2
        assert not frame["flagged"].any(), str(frame.filter(pl.col("flagged")).to_dicts())

    moved = tuple(
        (sid, pos, (o[0] + MOVE_UM / 1000.0, o[1], o[2]) if sid == MOVED_SENSOR else o, t)
        for sid, pos, o, t in truths.PAPER_TABLE3
    )
    monkeypatch.setattr(truths, "PAPER_TABLE3", moved)
    summary = _night(inbox, out, 4)

    drift = pl.read_csv(out / "night-4" / "drift.csv")
    flagged = drift.filter(pl.col("flagged"))
    # every method sees the move (issue 10: robust is in the drift test like the paper's two)
    assert sorted(flagged.select("sensor_id", "method", "frame", "reference").rows()) == [
        (MOVED_SENSOR, method, "wcs", reference)
        for method in sorted(SETTINGS.drift_methods)
        for reference in ("median", "previous")
    ]
    # 30 µm against u_shift_x of 2-3 µm and a threshold of 10-14 µm: both tests see it
    assert set(flagged["flag_reason"]) == {"repeatability+uncertainty"}
    assert sorted(summary.datasets[-1].flagged) == [
        f"{MOVED_SENSOR}/{method}/wcs/{reference}"
        for method in sorted(SETTINGS.drift_methods)
        for reference in ("median", "previous")
    ]
    row = drift.filter(
        (pl.col("method") == "weighted")
        & (pl.col("sensor_id") == MOVED_SENSOR)
        & (pl.col("frame") == "wcs")
        & (pl.col("reference") == "median")
    ).row(0, named=True)
    assert row["n_history"] == 3
    assert row["shift_o_x_um"] == pytest.approx(MOVE_UM, abs=8.0)  # the move, within noise
    assert row["shift_o_um"] > row["threshold_o_um"] >= SETTINGS.floor_o_um
    # thresholds come from the pooled repeatability when it exceeds the floor
    basis = pl.read_csv(out / "night-4" / "details" / "drift_basis.csv")
    assert basis.height == 6 * 3 * 2 * 2
    assert (basis["dof"] == 4 * 4).all()  # tonight + 3 earlier nights, 5 repeats each
    previous = basis.filter(pl.col("reference") == "previous")
    median = basis.filter(pl.col("reference") == "median")
    # five repeats a night: sqrt(1/5 + 1/5) < 1 and sqrt(1/5 + (π/2)/15) < 1, so f = 1
    np.testing.assert_allclose(previous["noise_factor"], 1.0)
    np.testing.assert_allclose(median["noise_factor"], 1.0)
    expected = np.maximum(
        SETTINGS.floor_o_um,
        SETTINGS.drift_k * basis["noise_factor"] * basis["pooled_sd_o_3d_um"],
    )
    np.testing.assert_allclose(basis["threshold_o_um"], expected)

    # the report was rendered with drift.csv and history.csv in place
    assert "History and drift" in (out / "night-4" / "report.html").read_text()
    # finished in a staging folder, then renamed: run.json names the final place
    run_json = json.loads((out / "night-4" / "run.json").read_text())
    assert run_json["results_dir"] == str(out / "night-4")

    history = pl.read_csv(out / "night-4" / "details" / "history.csv")
    sp1 = history.filter(
        (pl.col("sensor_id") == MOVED_SENSOR)
        & (pl.col("frame") == "wcs")
        & (pl.col("method") == "weighted")
    )
    assert sp1.height == 4  # three earlier nights and tonight, oldest first
    assert sp1["run_id"][-1] == summary.run_id
    assert (sp1["finished_at"].sort() == sp1["finished_at"]).all()


MOVE_Z_UM = 8.0  # along WCS z, where u_shift_z ≈ 1.6 µm (k·u ≈ 4.8 µm) and the floor is 10 µm
MOVED_Z_SENSOR = "SP2"


@pytest.mark.slow
def test_a_small_move_along_z_is_flagged_by_the_u_test_alone(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Two nights; on the second SP2's mount is 8 µm higher in the world frame.

    Measured on these seeds (quiet budget, 5 repeats): u_shift_z of SP2 in WCS 1.5-1.6 µm per
    method, the other components' |shift| / u_shift at most 2.45 over all 36 keys of a quiet
    night. |ΔO| ≈ 6.5 µm stays under the repeatability test's 10 µm floor, so only the per-axis
    u test can see the move.
    """
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    for n in (1, 2):
        if n == 2:
            moved = tuple(
                (
                    sid,
                    pos,
                    (o[0], o[1], o[2] + MOVE_Z_UM / 1000.0) if sid == MOVED_Z_SENSOR else o,
                    t,
                )
                for sid, pos, o, t in truths.PAPER_TABLE3
            )
            monkeypatch.setattr(truths, "PAPER_TABLE3", moved)
        sim = simulation.simulate(_scenario(f"night-{n}"), seed=1000 + n)
        simulation.write_dataset(sim, inbox / f"night-{n}")
        run_nightly(inbox, out, settings=SETTINGS, log=lambda _: None, render=None)
    drift = pl.read_csv(out / "night-2" / "drift.csv").filter(pl.col("reference") == "previous")
    assert set(drift["u_test"]) == {"applied"}
    flagged = drift.filter(pl.col("flagged"))
    assert sorted(flagged.select("sensor_id", "method", "frame").rows()) == [
        (MOVED_Z_SENSOR, method, "wcs") for method in sorted(SETTINGS.drift_methods)
    ]
    assert set(flagged["flag_reason"]) == {"uncertainty"}  # the norm-based test misses it
    assert (flagged["shift_o_um"] < flagged["threshold_o_um"]).all()
    assert (flagged["shift_o_z_um"] > SETTINGS.drift_k * flagged["u_shift_o_z_um"]).all()
    np.testing.assert_allclose(flagged["shift_o_z_um"], MOVE_Z_UM, atol=3 * 1.6)  # the move ± 3u
    history = pl.read_csv(out / "night-2" / "details" / "history.csv")
    assert history.filter(pl.col("frame") == "wcs")["u_o_z_um"].is_finite().all()
