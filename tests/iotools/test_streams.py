"""Monitoring streams read in batches (iotools.streams): identical results to the in-memory path
on the demo, split files, CSV lines and Parquet rows in the quarantine, unordered streams, TDMS."""

import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest

import schemas
from pipelines.errors import InputError
from pipelines.iotools import Dataset, read_dataset
from pipelines.iotools import streams as streams_module
from pipelines.iotools.tables import parse_table
from pipelines.monitoring import MonitoringResult, summarise_monitoring, summarise_statistics
from pipelines.run import run_dataset

MakeDataset = Callable[..., Path]
Kit = Any
DEMO = Path(__file__).resolve().parents[2] / "data" / "demo"
DIRECTION = np.array([0.0, 0.6, -0.8])
HEADER = "sensor_id,time,delta_mm\n"


def streamed(ds: Dataset, baseline: str | None = None) -> dict[str, MonitoringResult]:
    """Each sensor's Table 4 summary from the stream's passes."""
    assert ds.monitoring_stream is not None and ds.stages
    out = {}
    for sid, found in ds.monitoring_stream.summaries(baseline, 0.25).items():
        m = found.medians
        out[sid] = summarise_statistics(
            ds.stages,
            DIRECTION,
            n_samples=found.n_samples.tolist(),
            d_min_mm=found.d_min_mm.tolist(),
            d_max_mm=found.d_max_mm.tolist(),
            settled_count=m.settled_count[0].tolist(),
            settled_middle_mm=m.settled_middle_mm[0],
            baseline_middle_mm=m.baseline_middle_mm[0],
            baseline_stage=baseline,
        )
    return out


def assert_same(got: MonitoringResult, expected: MonitoringResult) -> None:
    """Every figure equal (NaN equal to NaN), not merely close."""
    assert got.delta_ref_mm == expected.delta_ref_mm
    for a, b in zip(got.stages, expected.stages, strict=True):
        assert (a.stage, a.n_samples, a.n_settled) == (b.stage, b.n_samples, b.n_settled)
        np.testing.assert_array_equal(
            [a.d_min_um, a.d_max_um, a.offset_after_um], [b.d_min_um, b.d_max_um, b.offset_after_um]
        )
        np.testing.assert_array_equal(a.displacement_um, b.displacement_um)


@pytest.fixture(scope="module")
def demo_stream() -> pl.DataFrame:
    """The demo's stream read whole by the table reader (the path monitoring used before)."""
    relpath = "monitoring/distances.csv"
    data = (DEMO / relpath).read_bytes()
    return parse_table(data, relpath, schemas.TABLES["monitoring/distances"]).frame


def test_demo_streamed_equals_the_in_memory_summary(demo_stream: pl.DataFrame) -> None:
    """Independent reference: summarise_monitoring over each sensor's samples held in memory."""
    ds = read_dataset(DEMO)
    assert ds.stages is not None
    got = streamed(ds, "Prewrite")
    assert sorted(got) == sorted(demo_stream["sensor_id"].unique())
    for sid, result in got.items():
        rows = demo_stream.filter(pl.col("sensor_id") == sid)
        expected = summarise_monitoring(
            rows["time_s"].to_numpy(),
            rows["delta_mm"].to_numpy(),
            ds.stages,
            DIRECTION,
            baseline_stage="Prewrite",
        )
        assert_same(result, expected)
    # the demo's streams are short: the decimated series keeps every sample
    assert ds.monitoring_stream is not None
    series = ds.monitoring_stream.summaries("Prewrite", 0.25)["SP1"]
    rows = demo_stream.filter(pl.col("sensor_id") == "SP1")
    np.testing.assert_array_equal(series.series_time_s, rows["time_s"].to_numpy())
    np.testing.assert_array_equal(series.series_delta_mm, rows["delta_mm"].to_numpy())


def test_split_files_equal_the_single_file(tmp_path: Path, demo_stream: pl.DataFrame) -> None:
    """One Parquet file per sensor, or CSV files per time slice, give the same statistics."""
    reference = streamed(read_dataset(DEMO), "Prewrite")
    raw = pl.read_csv(DEMO / "monitoring" / "distances.csv")
    for kind in ("parquet", "csv"):
        root = tmp_path / kind
        shutil.copytree(DEMO, root)
        (root / "monitoring" / "distances.csv").unlink()
        folder = root / "monitoring" / "distances"
        folder.mkdir()
        if kind == "parquet":
            for (sid,), part in raw.group_by("sensor_id"):
                part.write_parquet(folder / f"{sid}.parquet")
        else:
            for k, lo in enumerate(range(0, 600, 150)):
                part = raw.filter((pl.col("time") >= lo) & (pl.col("time") < lo + 150))
                part.write_csv(folder / f"h{k:02d}.csv")
        ds = read_dataset(root)
        assert ds.monitoring_stream is not None and len(ds.monitoring_stream.files) > 1
        assert all(f.startswith("monitoring/distances/") for f in ds.files if "distances" in f)
        for sid, result in streamed(ds, "Prewrite").items():
            assert_same(result, reference[sid])


def test_csv_quarantine_keeps_line_numbers_across_blocks(
    make_dataset: MakeDataset, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Bad rows found in small blocks carry the file's line numbers, as a whole-file read does."""
    monkeypatch.setattr(streams_module, "CSV_BLOCK_BYTES", 40)
    lines = [
        "S1,0.0,2.0",  # 2
        "S1,1.0,nan",  # 3 NaN
        "S1,1.0,2.001",  # 4
        "S1,1.0,2.001",  # 5 exact repeat of line 4
        "S9,1.0,2.0",  # 6 unknown sensor
        "S1,2.0,9.0",  # 7 outside the range
        "S1,3.0,2.003",  # 8
        "S2,0.0,3.0",  # 9
        "S2,3.0,2.998",  # 10
    ]
    ds = read_dataset(make_dataset(**{"monitoring/distances.csv": HEADER + "\n".join(lines)}))
    found = {q.rule: q.rows["line"].to_list() for q in ds.quarantine if "distances" in q.table}
    assert found == {
        "delta_mm is NaN": [3],
        "duplicate (sensor_id, time_s)": [5],
        "unknown sensor_id": [6],
        "delta_mm outside the sensor's range": [7],
    }
    frame = ds.monitoring_distances
    assert frame is not None
    assert frame.filter(pl.col("sensor_id") == "S1")["time_s"].to_list() == [0.0, 1.0, 3.0]


def test_parquet_quarantine_names_rows(make_dataset: MakeDataset, tmp_path: Path) -> None:
    stream = pl.DataFrame(
        {
            "sensor_id": ["S1", "S1", "S1", "S2"],
            "time": [0.0, 1.0, 1.0, 0.0],
            "delta_mm": [2.0, 2.1, 2.1, 50.0],
        }
    )
    path = tmp_path / "stream.parquet"
    stream.write_parquet(path)
    ds = read_dataset(
        make_dataset(
            **{"monitoring/distances.csv": None, "monitoring/distances.parquet": path.read_bytes()}
        )
    )
    rows = {q.rule: q.rows for q in ds.quarantine if "distances" in q.table}
    assert rows["duplicate (sensor_id, time_s)"]["row"].to_list() == [2]
    assert rows["delta_mm outside the sensor's range"]["row"].to_list() == [3]
    assert "line" not in rows["duplicate (sensor_id, time_s)"].columns


def test_unordered_stream_is_read_whole_with_a_warning(make_dataset: MakeDataset) -> None:
    ordered = "S1,0.0,2.0\nS1,1.0,2.001\nS1,2.0,2.002\nS1,3.0,2.003\nS2,0.0,3.0\nS2,1.0,3.0\n"
    shuffled = "S1,2.0,2.002\nS1,0.0,2.0\nS2,1.0,3.0\nS1,3.0,2.003\nS1,1.0,2.001\nS2,0.0,3.0\n"
    a = read_dataset(make_dataset(**{"monitoring/distances.csv": HEADER + ordered}))
    b = read_dataset(
        make_dataset(**{"monitoring/distances.csv": HEADER + shuffled + "S1,0.0,2.0\n"})
    )
    assert not any("not in time order" in w for w in a.warnings)
    assert any("not in time order" in w for w in b.warnings)
    assert [q.rows["line"].to_list() for q in b.quarantine if "distances" in q.table] == [[8]]
    for sid, result in streamed(b).items():
        assert_same(result, streamed(a)[sid])


def write_tdms(
    path: Path,
    stream: pl.DataFrame,
    *,
    group: str = "monitoring",
    time_channel: bool = False,
    names: dict[str, str] | None = None,
) -> None:
    """One channel per sensor, two segments (two data chunks), waveform timing or a time channel."""
    from nptdms import ChannelObject, TdmsWriter

    with TdmsWriter(path) as writer:
        parts = {sid: part for (sid,), part in stream.group_by("sensor_id", maintain_order=True)}
        n = min(p.height for p in parts.values())
        for lo in range(0, n, max(n // 2, 1)):
            objects = []
            for sid, part in parts.items():
                time = part["time"].to_numpy()
                properties = {
                    "wf_start_offset": float(time[0]),
                    "wf_increment": float(time[1] - time[0]),
                }
                objects.append(
                    ChannelObject(
                        group,
                        (names or {}).get(sid, sid),
                        part["delta_mm"].to_numpy()[lo : lo + n // 2],
                        properties=properties,
                    )
                )
            if time_channel:
                first = next(iter(parts.values()))
                objects.append(
                    ChannelObject(group, "t", first["time"].to_numpy()[lo : lo + n // 2])
                )
            writer.write_segment(objects)


def test_tdms_and_parquet_give_identical_monitoring_csv(
    kit: Kit, make_dataset: MakeDataset, tmp_path: Path
) -> None:
    stream = pl.read_csv(kit.base_files()["monitoring/distances.csv"].encode())
    parquet = tmp_path / "s.parquet"
    stream.write_parquet(parquet)
    tdms = tmp_path / "s.tdms"
    write_tdms(tdms, stream)
    mapped = tmp_path / "m.tdms"
    write_tdms(mapped, stream, group="daq", time_channel=True, names={"S1": "ch0", "S2": "ch1"})
    manifest = kit.base_files()["dataset.toml"] + (
        '\n[monitoring.tdms]\ngroup = "daq"\ntime_channel = "t"\n\n'
        '[monitoring.tdms.channels]\nch0 = "S1"\nch1 = "S2"\n'
    )
    variants = {
        "parquet": {"monitoring/distances.parquet": parquet.read_bytes()},
        "tdms": {"monitoring/run.tdms": tdms.read_bytes()},
        "mapped": {"monitoring/run.tdms": mapped.read_bytes(), "dataset.toml": manifest},
    }
    outputs = {}
    for name, files in variants.items():
        root = make_dataset(name=name, **{"monitoring/distances.csv": None, **files})
        outcome = run_dataset(root, tmp_path / f"out-{name}")
        assert outcome.results_dir is not None
        outputs[name] = (outcome.results_dir / "monitoring.csv").read_text()
    assert outputs["parquet"].count("\n") == 13  # header + 2 sensors × 3 methods × 2 stages
    assert outputs["tdms"] == outputs["parquet"]
    assert outputs["mapped"] == outputs["parquet"]


def test_tdms_without_the_group_names_the_groups(
    kit: Kit, make_dataset: MakeDataset, tmp_path: Path
) -> None:
    stream = pl.read_csv(kit.base_files()["monitoring/distances.csv"].encode())
    path = tmp_path / "x.tdms"
    write_tdms(path, stream, group="Untitled")
    root = make_dataset(
        **{"monitoring/distances.csv": None, "monitoring/x.tdms": path.read_bytes()}
    )
    with pytest.raises(InputError, match=r"no group 'monitoring' \(the file has: Untitled\)"):
        read_dataset(root)


def test_csv_errors_in_a_later_block_name_the_files_line(
    make_dataset: MakeDataset, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(streams_module, "CSV_BLOCK_BYTES", 30)
    rows = [f"S1,{t}.0,2.0" for t in range(6)]
    text = (HEADER + "\n".join(rows) + "\n").encode()
    bad_byte = text.replace(b"S1,4.0", b"S1,4.\xff")  # line 6
    with pytest.raises(InputError, match=r"line 6: not UTF-8 text \(byte 0xff\)"):
        read_dataset(make_dataset(**{"monitoring/distances.csv": bad_byte}))
    not_a_number = text.replace(b"S1,3.0,2.0", b"S1,3.0,abc")  # line 5
    with pytest.raises(InputError, match=r"column 'delta_mm', line 5: 'abc' is not a number"):
        read_dataset(make_dataset(**{"monitoring/distances.csv": not_a_number}))


def test_conflicting_rows_refuse_their_key_as_the_table_reader_does(
    make_dataset: MakeDataset,
) -> None:
    """One time, two readings: which is right cannot be told, so both rows are quarantined (the
    stream is then checked in memory, with a warning)."""
    rows = "S1,0.0,2.0\nS1,1.0,2.001\nS1,1.0,2.005\nS1,2.0,2.002\nS2,0.0,3.0\n"
    ds = read_dataset(make_dataset(**{"monitoring/distances.csv": HEADER + rows}))
    found = {q.rule: q.rows["line"].to_list() for q in ds.quarantine if "distances" in q.table}
    assert found == {"conflicting rows for (sensor_id, time_s)": [3, 4]}
    assert any("conflicting rows" in w and "read into memory" in w for w in ds.warnings)
    frame = ds.monitoring_distances
    assert frame is not None
    assert frame.filter(pl.col("sensor_id") == "S1")["time_s"].to_list() == [0.0, 2.0]
