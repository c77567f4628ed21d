"""Nothing lost, nothing silent: a run on a copy of the broken corpus's ``valid`` dataset with ONE
thing broken in a binary stream, a linearity table, plane points or a cloud. Each test asserts the
message, the exit code and what was kept (tests/data/broken/README.md describes ``valid``)."""

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest

from pipelines.cli.common import print_outcome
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
    offset_s: dict[str, float] | None = None,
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
                start = (offset_s or {}).get(sid, float(time[0]))
                props = {"wf_start_offset": start, "wf_increment": step}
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


# --------------------------------------------------------------------------- linearity tables


def edge_window(root: Path, sensor_id: str = "S1", margin_mm: float = 0.005) -> int:
    """Narrow the sensor's window to ``margin_mm`` above its highest reading; its sample count."""
    poses = pl.read_csv(root / "calibration" / "poses.csv").filter(pl.col("sensor_id") == sensor_id)
    top = float(poses["delta_mm"].max())  # type: ignore[arg-type]
    sensors = root / "sensors.csv"
    old = f"{sensor_id},SP {sensor_id[1:]},0.5,4.5"
    sensors.write_text(
        sensors.read_text().replace(old, f"{old[: -len('4.5')]}{top + margin_mm:.6f}")
    )
    return poses.height


def test_a_linearity_table_that_moves_a_reading_out_of_the_window_keeps_the_budget(
    tmp_path: Path,
) -> None:
    """e = −10 µm everywhere corrects every S1 reading up by 10 µm: its highest reading leaves a
    window 5 µm above it. The fit and the budget both drop that sample (124 of 125), so S1 is
    ok with finite uncertainties (the budget used to see 125 samples and fail)."""
    root = copy_valid(tmp_path)
    n = edge_window(root)
    (root / "calibration" / "linearity.csv").write_text(
        "sensor_id,delta_mm,error_um\nS1,0.5,-10\nS1,4.5,-10\nS2,0.5,0\nS2,4.5,0\n"
    )
    outcome = run(root, tmp_path)
    assert outcome.exit_code == EXIT_OK, outcome.message
    assert outcome.sensor_status == {"S1": "ok", "S2": "ok"}
    assert outcome.results_dir is not None
    s1 = pl.read_csv(outcome.results_dir / "calibration.csv").filter(pl.col("sensor_id") == "S1")
    assert set(s1["n_samples"]) == {n - 1}
    assert s1.select("u_o_x_um", "u_o_y_um", "u_o_z_um", "u_t_deg").to_numpy().min() > 0
    assert record(outcome)["sensors"]["S1"]["warnings"] == []


def test_a_linearity_table_that_cannot_be_applied_fails_its_sensor_with_the_reason(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """One point for S1 (plus a NaN row, quarantined): S1 fails in calibration with the reason,
    never calibrated on uncorrected readings; S2's table applies and S2 is ok (exit 2)."""
    root = copy_valid(tmp_path)
    (root / "calibration" / "linearity.csv").write_text(
        "sensor_id,delta_mm,error_um\nS1,2.0,1.5\nS1,3.0,NaN\nS2,0.5,0\nS2,4.5,0\n"
    )
    outcome = run(root, tmp_path)
    assert outcome.exit_code == 2
    assert outcome.sensor_status == {"S1": "failed", "S2": "ok"}
    assert outcome.message == "1 of 2 sensors calibrated; failed: S1"
    s1 = record(outcome)["sensors"]["S1"]
    reason = (
        "validation: calibration/linearity.csv: the vendor linearity table of sensor S1 cannot "
        "be applied: it needs at least 2 distinct delta_mm, got 1, 1 row(s) quarantined"
    )
    assert s1["message"] == reason
    assert calibrated(outcome) == {"S2"}
    print_outcome(outcome)
    assert f"  S1           failed  {reason}\n" in capsys.readouterr().out


def test_a_sensor_whose_uncertainty_failed_is_never_plain_ok(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A budget that breaks (here: forced) leaves the calibration, marks the sensor
    ok-with-warnings and says on its note that it has no uncertainty and no verdict."""
    from pipelines.run import orchestrate

    def broken(*args: object) -> object:
        raise ValueError("budget broke")

    monkeypatch.setattr(orchestrate, "sensor_uncertainty", broken)
    outcome = run(copy_valid(tmp_path), tmp_path)
    assert outcome.exit_code == EXIT_OK
    assert outcome.sensor_status == {"S1": "ok-with-warnings", "S2": "ok-with-warnings"}
    assert outcome.sensor_notes["S1"] == (
        "uncertainty failed (internal error: ValueError: budget broke): no uncertainty and no "
        "verdict"
    )
    assert record(outcome)["sensors"]["S1"]["warnings"] == [
        "uncertainty: internal error: ValueError: budget broke"
    ]
    assert calibrated(outcome) == {"S1", "S2"}


# --------------------------------------------------------------------------- TDMS losses


def tdms_dataset(tmp_path: Path, **options: Any) -> Path:
    root = copy_valid(tmp_path)
    write_tdms(root / "monitoring" / "run.tdms", stream_of(root), **options)
    return root


def monitoring_rows(outcome: RunOutcome) -> dict[tuple[str, str], int]:
    """(sensor, stage) → n_samples of the weighted method in monitoring.csv."""
    assert outcome.results_dir is not None
    table = pl.read_csv(outcome.results_dir / "monitoring.csv").filter(
        pl.col("method") == "weighted"
    )
    return {(r["sensor_id"], r["stage"]): r["n_samples"] for r in table.iter_rows(named=True)}


def test_a_truncated_tdms_file_counts_and_warns_what_it_lost(tmp_path: Path) -> None:
    """Cut at 60 %: the second segment (stage Join) is gone. npTDMS's complaint reaches run.json
    with the file's name, each sensor's loss is named per stage, monitoring is not plain ok."""
    root = tdms_dataset(tmp_path)
    path = root / "monitoring" / "run.tdms"
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * 0.6)])
    outcome = run(root, tmp_path)
    assert outcome.exit_code == EXIT_OK
    assert calibrated(outcome) == {"S1", "S2"}
    entry = record(outcome)
    assert "monitoring/run.tdms: npTDMS: Last segment metadata is incomplete" in entry["warnings"]
    lost = [
        f"monitoring: sensor {sid}, stage Join: 0 samples, about 10 expected (one every 2 s "
        "over 20 s; monitoring/run.tdms): samples are missing"
        for sid in ("S1", "S2")
    ]
    assert [w for w in entry["warnings"] if w.startswith("monitoring: ")] == lost
    assert entry["monitoring"] == {"status": "ok-with-warnings", "message": "; ".join(lost)}
    assert monitoring_rows(outcome) == {
        ("S1", "Prewrite"): 10,
        ("S1", "Join"): 0,
        ("S2", "Prewrite"): 10,
        ("S2", "Join"): 0,
    }


@pytest.mark.parametrize("increment_s", [0.0, -2.0])
def test_a_tdms_channel_without_a_positive_time_step_is_refused_by_name(
    increment_s: float, tmp_path: Path
) -> None:
    """wf_increment = 0 (every sample at one time) or < 0 (time runs back): the channel is not
    used, the warning names file, channel, sensor and count; S1's monitoring and both
    calibrations are kept."""
    outcome = run(tdms_dataset(tmp_path, increment_s={"S2": increment_s}), tmp_path)
    assert outcome.exit_code == EXIT_OK
    assert calibrated(outcome) == {"S1", "S2"}
    assert record(outcome)["warnings"] == [
        f"monitoring/run.tdms: channel 'S2' (sensor S2) has wf_increment = {increment_s:g} s, "
        "not a positive time step: its 20 samples are not used"
    ]
    assert monitoring_rows(outcome) == {("S1", "Prewrite"): 10, ("S1", "Join"): 10}


def test_tdms_times_before_every_stage_are_counted(tmp_path: Path) -> None:
    """S2's waveform starts 1000 s early: all its 20 samples (−1000 s to −962 s) lie before the
    first stage: said for S2 with the count, S2 has no stage statistics, S1 keeps its own."""
    outcome = run(tdms_dataset(tmp_path, offset_s={"S2": -1000.0}), tmp_path)
    assert outcome.exit_code == EXIT_OK
    warning = (
        "monitoring: sensor S2: 20 of 20 samples lie before or after every stage of "
        "monitoring/stages.csv (20 before, 0 after; samples from -1000 s to -962 s, stages "
        "from 0 s to 40 s; monitoring/run.tdms): they are not used"
    )
    entry = record(outcome)
    assert warning in entry["warnings"]
    assert entry["monitoring"]["status"] == "ok-with-warnings"
    assert calibrated(outcome) == {"S1", "S2"}
    assert monitoring_rows(outcome) == {("S1", "Prewrite"): 10, ("S1", "Join"): 10}


# --------------------------------------------------------------------------- saturation

TRUTH = json.loads((VALID.parent / "valid.truth.json").read_text())
#: With 1 µm reading noise over 100 poses, O along t (≈ z) is known to < 1 µm (u_o_z ≈ 0.5 µm)
#: and the fit's RMS residual is ≈ 1 µm; the 25 clipped readings left in pull O_z by 59–103 µm
#: and the RMS residual to ≈ 120 µm (measured with the check switched off).
ATOL_ORIGIN_Z_UM = 3.0
MAX_RESIDUAL_RMS_UM = 2.0


def test_readings_piled_up_at_one_value_are_a_saturation_quarantined_and_counted(
    tmp_path: Path,
) -> None:
    """S1's probe clips at 3.2 mm inside its 0.5–4.5 mm window: its 25 readings above are all
    3.2 exactly. They are quarantined under their rule, counted in S1's warnings (status
    ok-with-warnings) and S1's origin stays on the twin's truth; S2 is untouched."""
    root = copy_valid(tmp_path)
    path = root / "calibration" / "poses.csv"
    poses = pl.read_csv(path, infer_schema=False)
    clipped = (pl.col("sensor_id") == "S1") & (pl.col("delta_mm").cast(pl.Float64) > 3.2)
    n = int(poses.select(clipped.sum()).item())
    assert n == 25
    poses.with_columns(
        pl.when(clipped).then(pl.lit("3.200000")).otherwise(pl.col("delta_mm")).alias("delta_mm")
    ).write_csv(path)
    outcome = run(root, tmp_path)
    assert outcome.exit_code == EXIT_OK
    assert outcome.sensor_status == {"S1": "ok-with-warnings", "S2": "ok"}
    entry = record(outcome)
    rule = "delta_mm saturated (the run's extreme reading, repeated)"
    assert [(q["table"], q["rule"], q["rows"]) for q in entry["quarantine"]] == [
        ("calibration/poses.csv", rule, n)
    ]
    assert entry["sensors"]["S1"]["warnings"][0] == (
        f"calibration/poses.csv: repeat 0: {n} of 125 readings are exactly 3.2 mm, the run's "
        f"highest reading (window 0.5–4.5 mm): the probe saturates; they are quarantined ({rule})"
    )
    assert outcome.results_dir is not None
    table = pl.read_csv(outcome.results_dir / "calibration.csv").filter(
        (pl.col("frame") == "cpcs") & (pl.col("sensor_id") == "S1")
    )
    assert set(table["n_samples"]) == {125 - n}
    error_um = np.abs(table["o_z_mm"].to_numpy() - TRUTH["S1"]["origin_cpcs_mm"][2]) * 1e3
    assert error_um.max() < ATOL_ORIGIN_Z_UM
    assert table["residual_rms_um"].max() < MAX_RESIDUAL_RMS_UM


# --------------------------------------------------------------------------- plane inputs

#: 25 CMM points on the valid dataset's plane z = 30 mm (CPCS), a 5 × 5 grid 80 mm wide.
GRID_MM = np.array([(x, y, 30.0) for x in range(-40, 41, 20) for y in range(-40, 41, 20)], float)


def with_points(tmp_path: Path, points: np.ndarray, suffix: str = "csv") -> Path:
    """The valid dataset with its plane.csv replaced by plane points (CSV) or a cloud (.xyz)."""
    root = copy_valid(tmp_path)
    (root / "calibration" / "plane.csv").unlink()
    if suffix == "csv":
        lines = ["x_mm,y_mm,z_mm", *(f"{x!r},{y!r},{z!r}" for x, y, z in points.tolist())]
    else:
        lines = [f"{x!r} {y!r} {z!r}" for x, y, z in points.tolist()]
    (root / "calibration" / f"plane_points.{suffix}").write_text("\n".join(lines) + "\n")
    return root


def test_an_absurd_cmm_point_is_refused_by_name_and_both_sensors_kept(tmp_path: Path) -> None:
    """One point at 1e300 among 25 (line 14): quarantined under its rule before the fit (it used
    to make the points look collinear and lose both sensors)."""
    points = GRID_MM.copy()
    points[12, 2] = 1e300
    outcome = run(with_points(tmp_path, points), tmp_path)
    assert outcome.exit_code == EXIT_OK, outcome.message
    assert calibrated(outcome) == {"S1", "S2"}
    entry = record(outcome)
    assert [(q["rule"], q["rows"]) for q in entry["quarantine"]] == [
        ("plane point is absurd (a coordinate beyond ±1e+06 mm)", 1)
    ]
    assert outcome.results_dir is not None
    rows = pl.read_csv(outcome.results_dir / entry["quarantine"][0]["file"])
    assert rows["line"].to_list() == [14]
    assert [(p["n_points"], p["n_outliers"]) for p in entry["planes"]] == [(24, 0)]


@pytest.mark.parametrize(
    ("case", "message"),
    [
        (
            "two_finite_points",
            r"^file calibration/plane_points\.xyz: a point cloud needs at least 3 usable points, "
            r"got 2 of 4 read$",
        ),
        (
            "metres",
            r"^file calibration/plane_points\.xyz: the points spread 0\.04 mm around their centre, "
            r"the CPCS datum holes 1\d\d mm \(0\.000\d+ times\): the cloud is likely in m, not mm; "
            r"convert it to mm$",
        ),
    ],
)
def test_a_cloud_that_cannot_be_the_plane_is_an_input_error(
    case: str, message: str, tmp_path: Path
) -> None:
    pytest.importorskip("open3d")
    if case == "two_finite_points":
        points = np.array([[0.0, 0.0, 30.0], [10.0, 0.0, 30.0], [np.nan, 0, 0], [0, np.inf, 0]])
    else:
        points = GRID_MM / 1000.0
    outcome = run(with_points(tmp_path, points, "xyz"), tmp_path)
    assert outcome.exit_code == 1
    assert outcome.results_dir is None
    import re

    assert re.search(message, outcome.message), outcome.message
    assert "\x1b" not in outcome.message


# --------------------------------------------------------------------------- report's inputs


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        ("truncate", r"not valid JSON \(Unterminated string starting at: line \d+"),
        ("mistype", r"key 'settings\.tolerance_um' must be a number, got 'abc'"),
        ("sensors_list", r"key 'sensors' must be an object, got list: \[1\]"),
    ],
)
def test_report_on_a_broken_run_json_is_an_input_error(
    edit: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A truncated or mistyped run.json: exit 1 with the file and what is wrong, no internal
    error, and the folder's other files untouched (nothing rendered)."""
    import re

    from pipelines.cli import main

    outcome = run(copy_valid(tmp_path), tmp_path)
    assert outcome.results_dir is not None
    path = outcome.results_dir / "run.json"
    text = path.read_text()
    if edit == "truncate":
        path.write_text(text[: len(text) // 2])
    else:
        entry = json.loads(text)
        if edit == "mistype":
            entry["settings"]["tolerance_um"] = "abc"
        else:
            entry["sensors"] = [1]
        path.write_text(json.dumps(entry))
    before = sorted(p.name for p in outcome.results_dir.iterdir())
    assert main(["report", str(outcome.results_dir)]) == 1
    lines = [x for x in capsys.readouterr().err.splitlines() if x.startswith("microdisp: ")]
    err = lines[-1]
    assert err.startswith(f"microdisp: file {path}: "), err
    assert re.search(message, err), err
    assert "internal error" not in err
    assert err.rstrip().endswith("re-run `microdisp run` to write it again")
    assert sorted(p.name for p in outcome.results_dir.iterdir()) == before
