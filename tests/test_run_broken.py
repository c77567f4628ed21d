"""A run on each dataset of the broken corpus (tests/data/broken/README.md): the defect is reported
with its reason, and nothing else is lost — every other sensor is processed and written."""

import json
from pathlib import Path

import polars as pl
import pytest

from pipelines.run import EXIT_NOTHING_DONE, EXIT_OK, EXIT_SOME_FAILED, RunOutcome, run_dataset
from pipelines.run.record import METHODS

CORPUS = Path(__file__).parent / "data" / "broken"


def run(case: str, out: Path) -> RunOutcome:
    return run_dataset(CORPUS / case, out)


def run_record(outcome: RunOutcome) -> dict:  # type: ignore[type-arg]
    assert outcome.results_dir is not None
    return json.loads((outcome.results_dir / "run.json").read_text())


def calibrated_sensors(outcome: RunOutcome, frame: str) -> set[str]:
    assert outcome.results_dir is not None
    table = pl.read_csv(outcome.results_dir / "calibration.csv")
    return set(table.filter(pl.col("frame") == frame)["sensor_id"])


def test_valid_dataset_calibrates_both_sensors(tmp_path: Path) -> None:
    outcome = run("valid", tmp_path)
    assert outcome.exit_code == EXIT_OK
    assert outcome.sensor_status == {"S1": "ok", "S2": "ok"}
    assert calibrated_sensors(outcome, "wcs") == {"S1", "S2"}


@pytest.mark.parametrize(
    ("case", "message"),
    [
        (
            "missing_sensors_csv",
            r"^file sensors\.csv: required file is missing \(the sensor registry\)$",
        ),
        (
            "missing_column",
            r"^file calibration/poses\.csv, column 'delta_mm': required column is missing",
        ),
        (
            "text_in_float_column",
            r"^file calibration/poses\.csv, column 'delta_mm', line 8: '2\.51O3' is not a number$",
        ),
        (
            "empty_poses_zero_bytes",
            r"^file calibration/poses\.csv: the file is empty: expected a header row",
        ),
        ("unparsable_toml", r"^file dataset\.toml, line 3: not valid TOML"),
    ],
)
def test_structural_defect_stops_the_run_with_file_column_line(
    case: str, message: str, tmp_path: Path
) -> None:
    outcome = run(case, tmp_path)
    assert outcome.exit_code == EXIT_NOTHING_DONE
    assert outcome.results_dir is None
    assert outcome.message == outcome.message.strip()
    import re

    assert re.search(message, outcome.message), outcome.message
    assert not any(tmp_path.iterdir()), "no results folder may look complete"


@pytest.mark.parametrize(
    ("case", "failed", "message"),
    [
        (
            "two_datum_holes",
            "S2",
            r"^registration: station S2: rigid fit needs at least 3 points, got 2 "
            r"\(tracker/datum_holes\.csv has 2 usable holes for it",
        ),
        (
            "collinear_holes",
            "S1",
            r"^registration: station S1: points are collinear: "
            r"rotation about their line is undetermined",
        ),
        (
            "translation_only_poses",
            "S2",
            r"^validation: repeat 0: poses never tilt the plane: t is unobservable",
        ),
    ],
)
def test_bad_sensor_fails_alone(case: str, failed: str, message: str, tmp_path: Path) -> None:
    outcome = run(case, tmp_path)
    good = ({"S1", "S2"} - {failed}).pop()
    assert outcome.exit_code == EXIT_SOME_FAILED
    assert outcome.sensor_status == {failed: "failed", good: "ok"}
    sensors = run_record(outcome)["sensors"]
    import re

    assert re.search(message, sensors[failed]["message"]), sensors[failed]["message"]
    assert sensors[good]["message"] == ""
    # nothing else lost: the good sensor is calibrated, registered, assessed and monitored
    assert good in calibrated_sensors(outcome, "wcs")
    assert outcome.results_dir is not None
    accuracy = pl.read_csv(outcome.results_dir / "accuracy.csv")
    assert set(accuracy.filter(pl.col("sensor_id") == good)["method"]) == set(METHODS)
    monitoring = pl.read_csv(outcome.results_dir / "monitoring.csv")
    assert good in set(monitoring["sensor_id"])
    assert failed not in set(monitoring["sensor_id"])


def test_registration_failure_keeps_the_cpcs_calibration_in_run_json(tmp_path: Path) -> None:
    outcome = run("two_datum_holes", tmp_path)
    assert "S2" not in calibrated_sensors(outcome, "cpcs")  # dataset.md: failed → absent
    assert "S2" not in calibrated_sensors(outcome, "wcs")
    kept = run_record(outcome)["sensors"]["S2"]["cpcs_result"]
    assert set(kept) == set(METHODS)
    # the same poses as valid/ (only the tracker file differs): the same CPCS calibration
    valid = run("valid", tmp_path / "valid")
    assert valid.results_dir is not None
    reference = pl.read_csv(valid.results_dir / "repeatability.csv").filter(
        (pl.col("sensor_id") == "S2") & (pl.col("method") == "weighted")
    )
    expected = reference.select("o_x_mm", "o_y_mm", "o_z_mm").row(0)
    assert kept["weighted"]["o_mm"] == pytest.approx(expected, abs=1e-9)


def test_unobservable_sensor_has_no_rows(tmp_path: Path) -> None:
    outcome = run("translation_only_poses", tmp_path)
    assert "S2" not in calibrated_sensors(outcome, "cpcs")


@pytest.mark.parametrize(
    ("case", "rule", "rows"),
    [
        ("nan_readings", "delta_mm is NaN", 3),
        ("duplicate_samples", "duplicate (sensor_id, repeat, sample)", 2),
    ],
)
def test_bad_rows_are_quarantined_counted_and_the_run_completes(
    case: str, rule: str, rows: int, tmp_path: Path
) -> None:
    outcome = run(case, tmp_path)
    assert outcome.exit_code == EXIT_OK
    record = run_record(outcome)
    entries = [q for q in record["quarantine"] if q["rule"] == rule]
    assert [q["rows"] for q in entries] == [rows]
    assert outcome.results_dir is not None
    written = pl.read_csv(outcome.results_dir / entries[0]["file"])
    assert written.height == rows
    assert set(written["rule"]) == {rule}
    assert "line" in written.columns
    assert calibrated_sensors(outcome, "wcs") == {"S1", "S2"}


def test_an_unregistered_sensor_is_failed_not_dropped(tmp_path: Path) -> None:
    """S9 is named in the poses but has no row in sensors.csv: it is reported, exit 2."""
    outcome = run("unknown_sensor_id", tmp_path)
    assert outcome.exit_code == EXIT_SOME_FAILED
    assert outcome.sensor_status == {"S1": "ok", "S2": "ok", "S9": "failed"}
    record = run_record(outcome)
    assert record["sensors"]["S9"]["message"] == (
        "registry: not in sensors.csv, but named in calibration/poses.csv"
    )
    assert [q["rows"] for q in record["quarantine"] if q["rule"] == "unknown sensor_id"] == [5]
    assert calibrated_sensors(outcome, "wcs") == {"S1", "S2"}
    assert outcome.message == "2 of 3 sensors calibrated; failed: S9"


def test_nan_readings_are_removed_before_the_fit(tmp_path: Path) -> None:
    outcome = run("nan_readings", tmp_path)
    assert outcome.results_dir is not None
    table = pl.read_csv(outcome.results_dir / "calibration.csv").filter(
        (pl.col("sensor_id") == "S2") & (pl.col("frame") == "cpcs")
    )
    assert set(table["n_samples"]) == {122}
    assert set(table["n_filtered"]) == {3}


def test_empty_poses_fail_every_sensor_with_its_reason(tmp_path: Path) -> None:
    outcome = run("empty_poses", tmp_path)
    assert outcome.exit_code == EXIT_NOTHING_DONE
    sensors = run_record(outcome)["sensors"]
    for sensor_id in ("S1", "S2"):
        assert sensors[sensor_id]["status"] == "failed"
        assert (
            f"sensor {sensor_id} has no usable calibration samples in repeat 0"
            in sensors[sensor_id]["message"]
        )
    assert outcome.results_dir is not None
    # every results file is still written, with its header
    for name in ("calibration.csv", "accuracy.csv", "repeatability.csv", "monitoring.csv"):
        assert pl.read_csv(outcome.results_dir / name).height == 0


# --------------------------------------------------------------------------- issue 12 cases
#: case → (exit code, pinned message (regex, searched in the outcome's message or, for a failed
#: sensor, in run.json), the sensors that come through).
HOSTILE_CASES = {
    "sensor_inverted_range": (
        EXIT_SOME_FAILED,
        {
            "S2": (
                r"^registry: no valid row in sensors\.csv \(line 3: "
                r"range_min_mm >= range_max_mm\)$"
            )
        },
        {"S1"},
    ),
    "sensor_nan_range": (
        EXIT_SOME_FAILED,
        {"S2": r"^registry: no valid row in sensors\.csv \(line 3: range_min_mm is NaN\)$"},
        {"S1"},
    ),
    "sensor_id_with_slash": (
        EXIT_SOME_FAILED,
        {
            "S/2": (
                r"^registry: no valid row in sensors\.csv \(line 3: sensor_id "
                r"is not of the form"
            ),
            "S2": r"^registry: not in sensors\.csv, but named in calibration/poses\.csv$",
        },
        {"S1"},
    ),
    "sensor_id_formula": (
        EXIT_SOME_FAILED,
        {"=S2": r"^registry: no valid row in sensors\.csv \(line 3: sensor_id is not of the form"},
        {"S1"},
    ),
    "sensor_conflicting_rows": (
        EXIT_SOME_FAILED,
        {
            "S2": (
                r"^registry: no valid row in sensors\.csv \(lines 3, 4: "
                r"conflicting rows for sensor"
            )
        },
        {"S1"},
    ),
    "overlapping_stages": (
        EXIT_SOME_FAILED,
        {
            None: (
                r"; monitoring failed: file monitoring/stages\.csv, column "
                r"'start', line 3: stage "
                r"'Join' starts before stage 'Prewrite' ends"
            )
        },
        {"S1", "S2"},
    ),
    "unknown_baseline_stage": (
        EXIT_SOME_FAILED,
        {
            None: (
                r"; monitoring failed: file dataset\.toml: \[monitoring\] "
                r"baseline_stage 'Nope' is "
                r"not a stage of monitoring/stages\.csv \(stages: Prewrite, Join\)$"
            )
        },
        {"S1", "S2"},
    ),
    "formula_positioner": (EXIT_OK, {None: r"^2 of 2 sensors calibrated$"}, {"S1", "S2"}),
    "plane_points_outlier": (EXIT_OK, {None: r"^2 of 2 sensors calibrated$"}, {"S1", "S2"}),
    "sensors_header_only": (
        EXIT_NOTHING_DONE,
        {None: r"^nothing to do: sensors\.csv has no sensors$"},
        set(),
    ),
    "semicolon_sensors": (
        EXIT_NOTHING_DONE,
        {
            None: (
                r"^file sensors\.csv, line 1: the header is separated by ';' "
                r"\(semicolon\), not by "
                r"commas"
            )
        },
        set(),
    ),
    "dataset_id_dot_dot": (
        EXIT_NOTHING_DONE,
        {None: r"^file dataset\.toml: \[dataset\] id names the folder itself or its parent"},
        set(),
    ),
    "bins_too_many": (
        EXIT_NOTHING_DONE,
        {
            None: (
                r"^file dataset\.toml: \[calibration\] bins must be from 1 to "
                r"10000, got 1000000000$"
            )
        },
        set(),
    ),
    "symlink_out_of_dataset": (
        EXIT_NOTHING_DONE,
        {
            None: (
                r"^file validation/readings\.csv: the file is a symbolic link "
                r"that leads out of the "
                r"dataset folder: refused"
            )
        },
        set(),
    ),
}


@pytest.mark.parametrize("case", sorted(HOSTILE_CASES))
def test_hostile_case_exit_message_and_survivors(case: str, tmp_path: Path) -> None:
    import re

    code, messages, survivors = HOSTILE_CASES[case]
    outcome = run(case, tmp_path)
    assert outcome.exit_code == code, outcome.message
    assert {s for s, v in outcome.sensor_status.items() if v == "ok"} == survivors
    for sensor, pattern in messages.items():
        if sensor is None:
            assert re.search(pattern, outcome.message), outcome.message
        else:
            text = run_record(outcome)["sensors"][sensor]["message"]
            assert re.search(pattern, text), text
    if survivors:
        assert calibrated_sensors(outcome, "wcs") == survivors
    else:
        assert outcome.results_dir is None and not any(tmp_path.iterdir())


def test_monitoring_fault_keeps_the_calibrations_and_says_why(tmp_path: Path) -> None:
    outcome = run("overlapping_stages", tmp_path)
    record = run_record(outcome)
    assert record["monitoring"]["status"] == "failed"
    assert record["monitoring"]["message"].startswith("file monitoring/stages.csv, column 'start'")
    assert outcome.results_dir is not None
    assert pl.read_csv(outcome.results_dir / "monitoring.csv").height == 0
    assert pl.read_csv(outcome.results_dir / "calibration.csv").height > 0


def test_formula_positioner_is_neutralised_in_every_csv(tmp_path: Path) -> None:
    outcome = run("formula_positioner", tmp_path)
    assert outcome.results_dir is not None
    for path in outcome.results_dir.rglob("*.csv"):
        text = path.read_text(encoding="utf-8")
        assert ',"=HYPERLINK' not in text and ",=HYPERLINK" not in text, path
    monitoring = (outcome.results_dir / "monitoring.csv").read_text(encoding="utf-8")
    assert "'=HYPERLINK" in monitoring


def test_plane_point_outlier_is_rejected_and_recorded(tmp_path: Path) -> None:
    outcome = run("plane_points_outlier", tmp_path)
    entries = [q for q in run_record(outcome)["quarantine"] if q["table"].endswith("points.csv")]
    assert [(q["rule"], q["rows"]) for q in entries] == [
        ("plane point is an outlier (farther from the fitted plane than the threshold)", 1)
    ]
    planes = run_record(outcome)["planes"]
    assert [(p["sensor_id"], p["n_points"], p["n_outliers"]) for p in planes] == [(None, 24, 1)]
    assert planes[0]["rms_um"] == pytest.approx(0.0, abs=1e-6)  # the other points are exact
