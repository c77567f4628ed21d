"""Nothing lost, nothing silent: a run on a copy of the broken corpus's ``valid`` dataset with ONE
thing broken in a binary stream, a linearity table, plane points or a cloud. Each test asserts the
message, the exit code and what was kept (tests/data/broken/README.md describes ``valid``)."""

import json
import shutil
from pathlib import Path
from typing import Any

import polars as pl
import pytest

from pipelines.run import EXIT_OK, RunOutcome, run_dataset

VALID = Path(__file__).parent / "data" / "broken" / "valid"


def copy_valid(tmp_path: Path, name: str = "ds") -> Path:
    root = tmp_path / name
    shutil.copytree(VALID, root)
    return root


def stream_of(root: Path) -> pl.DataFrame:
    """The valid dataset's monitoring stream (20 samples per sensor, 2 s apart), removed."""
    path = root / "monitoring" / "distances.csv"
    stream = pl.read_csv(path)
    path.unlink()
    return stream


def write_tdms(
    path: Path,
    stream: pl.DataFrame,
    *,
    increment_s: dict[str, float] | None = None,
    names: dict[str, str] | None = None,
) -> None:
    """One channel per sensor in two segments, waveform timing (increments may be overridden)."""
    from nptdms import ChannelObject, TdmsWriter

    parts = {sid: part for (sid,), part in stream.group_by("sensor_id", maintain_order=True)}
    n = min(p.height for p in parts.values())
    with TdmsWriter(path) as writer:
        for lo in (0, n // 2):
            objects = []
            for sid, part in parts.items():
                time = part["time"].to_numpy()
                step = (increment_s or {}).get(sid, float(time[1] - time[0]))
                props = {"wf_start_offset": float(time[0]), "wf_increment": step}
                values = part["delta_mm"].to_numpy()[lo : lo + n // 2]
                name = (names or {}).get(sid, sid)
                objects.append(ChannelObject("monitoring", name, values, properties=props))
            writer.write_segment(objects)


def run(root: Path, tmp_path: Path) -> RunOutcome:
    return run_dataset(root, tmp_path / "out")


def record(outcome: RunOutcome) -> dict[str, Any]:
    assert outcome.results_dir is not None
    return dict(json.loads((outcome.results_dir / "run.json").read_text()))


def calibrated(outcome: RunOutcome) -> set[str]:
    assert outcome.results_dir is not None
    table = pl.read_csv(outcome.results_dir / "calibration.csv")
    return set(table.filter(pl.col("frame") == "wcs")["sensor_id"])


def nan_at(stream: pl.DataFrame, index: int) -> pl.DataFrame:
    bad = pl.int_range(pl.len()) == index
    return stream.with_columns(
        pl.when(bad).then(float("nan")).otherwise(pl.col("delta_mm")).alias("delta_mm")
    )


# --------------------------------------------------------------------------- quarantine locators


@pytest.mark.parametrize("layout", ["parquet", "split_parquet", "tdms", "tdms_mapped"])
def test_one_bad_stream_row_is_quarantined_with_its_row_and_the_run_goes_on(
    layout: str, tmp_path: Path
) -> None:
    """One NaN reading of S2 (its 14th sample, t = 26 s) in a binary stream: the row is in the
    quarantine with its 0-based row (Parquet) or sample index (TDMS), both sensors calibrate."""
    root = copy_valid(tmp_path)
    stream = stream_of(root)
    monitoring = root / "monitoring"
    s2_row = int(stream["sensor_id"].to_list().index("S2")) + 13  # S2's 14th sample
    if layout == "parquet":
        nan_at(stream, s2_row).write_parquet(monitoring / "distances.parquet")
        table, row = "monitoring/distances.parquet", s2_row
    elif layout == "split_parquet":
        (monitoring / "distances").mkdir()
        for (sid,), part in nan_at(stream, s2_row).group_by("sensor_id"):
            part.write_parquet(monitoring / "distances" / f"{sid}.parquet")
        table, row = "monitoring/distances/S2.parquet", 13
    else:
        names = {"S1": "ch0", "S2": "ch1"} if layout == "tdms_mapped" else None
        write_tdms(monitoring / "run.tdms", nan_at(stream, s2_row), names=names)
        if names:
            with (root / "dataset.toml").open("a") as toml:
                toml.write('\n[monitoring.tdms.channels]\nch0 = "S1"\nch1 = "S2"\n')
        table, row = "monitoring/run.tdms", 13
    outcome = run(root, tmp_path)
    assert outcome.exit_code == EXIT_OK, outcome.message
    assert calibrated(outcome) == {"S1", "S2"}
    entries = record(outcome)["quarantine"]
    assert [(e["table"], e["rule"], e["rows"]) for e in entries] == [(table, "delta_mm is NaN", 1)]
    assert outcome.results_dir is not None
    rows = pl.read_csv(outcome.results_dir / entries[0]["file"])
    assert rows.columns[:2] == ["row", "rule"]
    assert rows.select("row", "sensor_id", "time_s").row(0) == (row, "S2", 26.0)
    monitoring_csv = pl.read_csv(outcome.results_dir / "monitoring.csv")
    assert set(monitoring_csv["sensor_id"]) == {"S1", "S2"}
