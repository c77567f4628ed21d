"""The drift test against the combined uncertainty, end to end with the fake pipeline.

The fake writes each night's u of the mean (details/uncertainty_budget.csv, as the real run
does) when asked; nights without it stand for results recorded before u existed.
"""

from __future__ import annotations

import functools
import sqlite3
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest

from pipelines.nightly.registry import SCHEMA_VERSION, U_COLUMNS, Registry, SensorRecord
from pipelines.nightly.runner import run_nightly
from pipelines.nightly.settings import NightlySettings

FAST = NightlySettings(settle_seconds=0.0)
run = functools.partial(run_nightly, render=None, settings=FAST, log=lambda _: None)
U_UM = 2.0  # u of each night's mean O per axis [µm]
SHIFT_Z_UM = 9.0  # > 3 × √2 × 2 µm = 8.49 µm (u test), < the 10 µm floor (repeatability test)
BASE = {
    "S1": ((10.0, 20.0, 30.0), (0.0, 0.0, 1.0)),
    "S2": ((-5.0, 1.0, 2.0), (0.0, 0.6, 0.8)),
}


def _moved(dz_um: float) -> dict[str, Any]:
    (o, t) = BASE["S1"]
    return {**BASE, "S1": ((o[0], o[1], o[2] + dz_um / 1000.0), t)}


def test_a_shift_along_z_is_flagged_by_u_only_and_nights_without_u_are_not_judged_by_it(
    tmp_path: Path, make_dataset: Callable[..., Path], fakes: Any
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    make_dataset(inbox / "night-1", "night-1", BASE)  # recorded without u
    run(inbox, out, process=fakes.fake_process)
    make_dataset(inbox / "night-2", "night-2", BASE, u_um=U_UM)
    run(inbox, out, process=fakes.fake_process)
    night2 = pl.read_csv(out / "night-2" / "drift.csv")
    assert set(night2["u_test"]) == {"not applied: no u in the reference"}
    assert not night2["flagged"].any() and night2["u_shift_o_z_um"].is_nan().all()

    make_dataset(inbox / "night-3", "night-3", _moved(SHIFT_Z_UM), u_um=U_UM)
    summary = run(inbox, out, process=fakes.fake_process)
    drift = pl.read_csv(out / "night-3" / "drift.csv")
    previous = drift.filter(pl.col("reference") == "previous")
    median = drift.filter(pl.col("reference") == "median")
    # previous (night 2) has u: √(2² + 2²) per axis; S1 is flagged by u on z, not by the norm
    np.testing.assert_allclose(previous["u_shift_o_z_um"], U_UM * np.sqrt(2))
    assert set(previous["u_test"]) == {"applied"}
    hit = previous.filter(pl.col("sensor_id") == "S1")
    assert hit.height == 4  # weighted and unweighted (the fake's methods) × two frames
    assert hit["flagged_u"].all() and not hit["flagged_repeatability"].any()
    assert set(hit["flag_reason"]) == {"uncertainty"}
    np.testing.assert_allclose(hit["shift_o_z_um"], SHIFT_Z_UM, atol=1e-6)
    np.testing.assert_allclose(hit["ratio_u"], SHIFT_Z_UM / (U_UM * np.sqrt(2)), rtol=1e-6)
    assert not previous.filter(pl.col("sensor_id") == "S2")["flagged"].any()
    # the median of nights 1 and 2 includes a night without u: the u test does not apply
    assert set(median["u_test"]) == {"not applied: no u in the reference"}
    assert not median["flagged_u"].any()
    assert sorted(summary.datasets[-1].flagged) == [
        f"S1/{m}/{f}/previous" for m in ("unweighted", "weighted") for f in ("cpcs", "wcs")
    ]
    # history.csv carries each night's u (empty for night 1)
    history = pl.read_csv(out / "night-3" / "details" / "history.csv").filter(
        (pl.col("sensor_id") == "S1")
        & (pl.col("method") == "weighted")
        & (pl.col("frame") == "wcs")
    )
    assert history["u_o_z_um"].to_list() == [None, U_UM, U_UM]
    basis = pl.read_csv(out / "night-3" / "details" / "drift_basis.csv")
    assert (
        basis.filter(pl.col("reference") == "previous")["basis_u"]
        .str.contains("previous run's u")
        .all()
    )


_SCHEMA_1_SENSORS = """
CREATE TABLE sensors (
    dataset_row INTEGER NOT NULL, run_id TEXT NOT NULL, dataset_id TEXT NOT NULL,
    content_hash TEXT NOT NULL, sensor_id TEXT NOT NULL, method TEXT, frame TEXT,
    o_x_mm REAL, o_y_mm REAL, o_z_mm REAL, t_x REAL, t_y REAL, t_z REAL, n_repeats INTEGER,
    residual_rms_um REAL, sd_o_x_um REAL, sd_o_y_um REAL, sd_o_z_um REAL, sd_t_deg REAL,
    accuracy_rms_um REAL, accuracy_min_um REAL, accuracy_max_um REAL,
    status TEXT NOT NULL, message TEXT NOT NULL DEFAULT '',
    UNIQUE (dataset_row, sensor_id, method, frame)
);
INSERT INTO sensors VALUES (1, 'r1', 'night-1', 'h', 'S1', 'weighted', 'wcs', 1.0, 2.0, 3.0,
    0.0, 0.0, 1.0, 3, 2.5, 1.0, 1.0, 1.0, 0.01, 5.0, -9.0, 9.0, 'ok', '');
PRAGMA user_version = 1;
"""


def test_a_schema_1_registry_gains_the_u_columns_and_keeps_its_rows(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    with sqlite3.connect(out / "registry.sqlite") as db:
        db.executescript(_SCHEMA_1_SENSORS)
    with Registry.open(out) as registry:
        (old,) = registry.sensors()
        assert old.o_z_mm == 3.0 and old.u_o_z_um is None  # kept, u unknown
    with sqlite3.connect(out / "registry.sqlite") as db:
        columns = {row[1] for row in db.execute("PRAGMA table_info(sensors)")}
        version = db.execute("PRAGMA user_version").fetchone()[0]
    assert set(U_COLUMNS) <= columns and version == SCHEMA_VERSION == 2


def test_u_round_trips_through_the_registry(tmp_path: Path) -> None:
    with Registry.open(tmp_path) as registry:
        registry.begin_run("r", started_at="t0", software_version="x", settings={}, inbox="i")
        row = registry.start_dataset(
            "r", dataset_id="d", content_hash="h", path="p", started_at="t0"
        )
        sensor = SensorRecord(
            "S1", "robust", "wcs", 1.0, 2.0, 3.0, 0.0, 0.0, 1.0, 3, u_o_x_um=20.0,
            u_o_y_um=15.0, u_o_z_um=float("nan"), u_t_deg=0.7,
        )  # fmt: skip
        registry.finish_dataset(
            row, status="done", exit_code=0, results_dir="d", message="", finished_at="t1",
            sensors=[sensor],
        )  # fmt: skip
        (back,) = registry.sensors()
    assert (back.u_o_x_um, back.u_o_y_um, back.u_o_z_um, back.u_t_deg) == (20.0, 15.0, None, 0.7)


@pytest.mark.parametrize("missing", ["budget", "all"])
def test_without_a_budget_the_rms_of_the_repeats_u_is_used(tmp_path: Path, missing: str) -> None:
    from pipelines.nightly.results import read_sensor_records

    folder = tmp_path / "res"
    folder.mkdir()
    header = "sensor_id,repeat,method,frame,o_x_mm,o_y_mm,o_z_mm,t_x,t_y,t_z,residual_rms_um"
    u_header = ",u_o_x_um,u_o_y_um,u_o_z_um,u_t_deg" if missing == "budget" else ""
    rows = [
        f"S1,{r},weighted,cpcs,1,2,3,0,0,1,2.0" + (f",{u},{u},{u},0.1" if u_header else "")
        for r, u in enumerate((3.0, 4.0))
    ]
    (folder / "calibration.csv").write_text("\n".join([header + u_header, *rows]) + "\n")
    (record,) = read_sensor_records(folder)
    if missing == "budget":
        assert record.u_o_x_um == pytest.approx(np.sqrt((9.0 + 16.0) / 2))
        assert record.u_t_deg == pytest.approx(0.1)
    else:
        assert record.u_o_x_um is None and record.u_t_deg is None
