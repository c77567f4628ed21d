"""Nightly drift per positioner on the digital twin (docs/operations.md, drift per positioner):
three nights of the ``positioners`` scenario with a quiet error budget; the third night the
stations of positioner AP's four sensors have moved by 30 µm along WCS X (their tracker datum
holes shifted), so every AP sensor's O moves by (30, 0, 0) µm and t does not. Known truth: the
apparent motion of AP is that translation, (30, 0, 0) µm, for every method; SP and HP do not
move and are not flagged; the unchanged second night flags nothing.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipelines import simulation
from pipelines.nightly.positioners import PositionerNight, compare_positioner
from pipelines.nightly.runner import run_nightly
from pipelines.nightly.settings import NightlySettings
from tests.nightly.twin_nights import QUIET_NIGHT_ERRORS

MOVE_UM = 30.0
MOVED = "AP"
SETTINGS = NightlySettings(settle_seconds=0.0)
#: The apparent translation equals the stations' move within this many of its u (k of the test).
WITHIN_K = 3.0


def _scenario(n: int) -> simulation.Scenario:
    return dataclasses.replace(
        simulation.SCENARIOS["positioners"], name=f"night-{n}", errors=QUIET_NIGHT_ERRORS
    )


def _night(inbox: Path, out: Path, n: int, *, move: bool = False) -> None:
    sim = simulation.simulate(_scenario(n), seed=2000 + n)
    folder = simulation.write_dataset(sim, inbox / f"night-{n}")
    if move:
        holes = pl.read_csv(folder / "tracker" / "datum_holes.csv")
        moved = pl.col("sensor_id").str.starts_with(f"{MOVED}.")
        holes = holes.with_columns(
            pl.when(moved).then(pl.col("x_mm") + MOVE_UM / 1e3).otherwise(pl.col("x_mm"))
        )
        holes.write_csv(folder / "tracker" / "datum_holes.csv")
    summary = run_nightly(inbox, out, settings=SETTINGS, log=lambda _: None, render=None)
    assert [(d.dataset_id, d.status) for d in summary.by_action("process")] == [
        (f"night-{n}", "done")
    ]


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("positioner-drift")
    inbox, out = root / "inbox", root / "out"
    for n in (1, 2, 3):
        _night(inbox, out, n, move=n == 3)
    return out


@pytest.fixture(scope="module")
def nights(out_dir: Path) -> list[pl.DataFrame]:
    return [pl.read_csv(out_dir / f"night-{n}" / "positioner_drift.csv") for n in (1, 2, 3)]


def test_the_first_night_has_nothing_to_compare_with(nights: list[pl.DataFrame]) -> None:
    first = nights[0]
    # 3 positioners × (3 methods + recommended) × 2 references
    assert first.height == 3 * 4 * 2
    assert (first["n_history"] == 0).all() and not first["flagged"].any()
    assert set(first["u_test"]) == {
        "not applied: no earlier night of this positioner to compare with"
    }


def test_an_unchanged_night_flags_no_positioner(nights: list[pl.DataFrame]) -> None:
    second = nights[1]
    assert second.height == 3 * 4 * 2 and (second["n_history"] == 1).all()
    assert set(second["u_test"]) == {"applied"}
    assert not second["flagged"].any(), second.filter(pl.col("flagged")).to_dicts()


def test_moved_stations_flag_their_positioner_only_with_the_known_motion(
    nights: list[pl.DataFrame],
) -> None:
    third = nights[2]
    flagged = third.filter(pl.col("flagged"))
    assert set(flagged["positioner"]) == {MOVED}
    moved = third.filter(pl.col("positioner") == MOVED)
    assert moved["flagged"].all()  # every method, both references
    for row in moved.iter_rows(named=True):
        for component, truth in (("dx_um", MOVE_UM), ("dy_um", 0.0), ("dz_um", 0.0)):
            error = abs(row[component] - truth)
            assert error <= WITHIN_K * row[f"u_{component}"], (row["method"], component, error)
        assert row["ratio_u"] > row["k"]
    still = third.filter(pl.col("positioner") != MOVED)
    assert float(still["ratio_u"].max()) <= SETTINGS.drift_k


def test_the_nightly_summary_and_the_report_name_the_flagged_positioner(out_dir: Path) -> None:
    from pipelines.iotools.results import read_results
    from pipelines.reporting.blocks import Table
    from pipelines.reporting.facts import gather_facts
    from pipelines.reporting.sections_monitoring import drift_section

    section = drift_section(gather_facts(read_results(out_dir / "night-3"), None))
    assert section is not None
    (table,) = [
        b for b in section.blocks if isinstance(b, Table) and b.name == "table-positioner-drift"
    ]
    flagged = [g[0] for g in table.groups if g[0][-1].text == "FLAGGED (u)"]
    assert {row[0].text for row in flagged} == {MOVED}
    assert len(flagged) == 4 * 2  # every method, both references
    assert table.caption.startswith("Positioners (positioner_drift.csv): the apparent motion")


def test_an_unknown_u_does_not_apply_the_test() -> None:
    eye = np.eye(3)
    night = PositionerNight(
        "P",
        "weighted",
        "translation",
        ("A", "B", "C"),
        np.zeros(3),
        -100.0 * eye,
        eye,
        -eye,
        np.full(3, 2.0),
        np.full((3, 3), np.nan),
    )
    moved = dataclasses.replace(night, origin_mm=night.origin_mm + np.array([0.01, 0.0, 0.0]))
    previous, median = compare_positioner(moved, [night], SETTINGS)
    assert previous.u_test == "not applied: a sensor's u of its monitored point is unknown"
    assert not previous.flagged and not median.flagged
    np.testing.assert_allclose(previous.motion[:3], [10.0, 0.0, 0.0], atol=1e-9)  # still shown
