"""The ``microdisp`` command: help a newcomer can follow, exit codes as dataset.md says."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from pipelines.cli import main

CORPUS = Path(__file__).parent / "data" / "broken"


def test_help_lists_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    for command in ("run", "validate", "simulate", "report"):
        assert command in text
    assert "Exit codes" in text


def test_console_script_is_installed() -> None:
    completed = subprocess.run(
        [str(Path(sys.executable).parent / "microdisp"), "--version"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert completed.returncode == 0
    assert completed.stdout.startswith("microdisp ")


def test_simulate_then_validate_then_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "twin"
    assert main(["simulate", str(folder), "--scenario", "noise-only", "--seed", "3"]) == 0
    assert (folder / "dataset.toml").is_file()
    assert (tmp_path / "twin.truth.json").is_file()
    assert not (folder / "twin.truth.json").exists()

    assert main(["validate", str(folder)]) == 0
    report = capsys.readouterr().out
    assert "verdict: every sensor can be processed" in report
    assert "SP1" in report

    code = main(["run", str(folder), "--out", str(tmp_path / "out"), "--no-prefect", "--no-report"])
    assert code == 0
    record = json.loads((tmp_path / "out" / "noise-only" / "run.json").read_text())
    assert record["exit_code"] == 0


def test_unknown_scenario_is_refused(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["simulate", str(tmp_path / "x"), "--scenario", "nope"]) == 1
    assert "unknown scenario 'nope'; choose one of" in capsys.readouterr().err


def test_run_exit_code_2_when_a_sensor_fails(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(
        [
            "run",
            str(CORPUS / "translation_only_poses"),
            "--out",
            str(tmp_path),
            "--no-prefect",
            "--no-report",
        ]
    )
    assert code == 2
    out = capsys.readouterr().out
    assert "1 of 2 sensors calibrated; failed: S2" in out


def test_run_exit_code_1_when_nothing_can_be_done(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["run", str(CORPUS / "unparsable_toml"), "--out", str(tmp_path), "--no-prefect"])
    assert code == 1
    err = capsys.readouterr().err
    assert "nothing could be done: file dataset.toml, line 3: not valid TOML" in err
    assert "Traceback" not in err


def test_validate_names_the_failing_sensor(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", str(CORPUS / "collinear_holes")]) == 2
    out = capsys.readouterr().out
    assert "S1" in out and "WILL FAIL: station S1: points are collinear" in out
    assert "verdict: some sensors will fail" in out


def test_validate_unreadable_dataset_exits_1(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", str(CORPUS / "missing_sensors_csv")]) == 1
    assert "file sensors.csv: required file is missing" in capsys.readouterr().err


def test_report_refuses_a_folder_without_run_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["report", str(tmp_path)]) == 1
    assert "is not a results folder (no run.json)" in capsys.readouterr().err
