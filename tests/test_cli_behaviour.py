"""The CLI behaves predictably (issue 12): usage errors are one line with exit 1 (2 means "some
sensors failed"), no traceback reaches a user, settings are checked where they enter, and the
summary says why each failed sensor failed and what each good sensor's key figures are."""

import errno
import re
import time
from pathlib import Path

import polars as pl
import pytest

from pipelines.cli import main

CORPUS = Path(__file__).parent / "data" / "broken"
#: How long refusing a dead Prefect API may take [s] (the probe waits ≤ 3 s; no flow starts).
DEAD_API_SECONDS = 10.0


def one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    """The one line the user is told (progress log lines of the stages aside)."""
    captured = capsys.readouterr()
    lines = [line for line in captured.err.splitlines() if line.startswith("microdisp")]
    assert len(lines) == 1, captured.err
    assert "Traceback" not in captured.err and "Traceback" not in captured.out
    return lines[0]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "x", "--bins", "0"], r"argument --bins: must be from 1 to 10000, got 0"),
        (["run", "x", "--bins", "-3"], r"argument --bins: must be from 1 to 10000, got -3"),
        (["run", "x", "--bins", "20000"], r"argument --bins: must be from 1 to 10000, got 20000"),
        (
            ["run", "x", "--bins", "2.5"],
            r"argument --bins: must be a whole number from 1 to 10000, got '2\.5'",
        ),
        (
            ["run", "x", "--epsilon-mm", "-0.1"],
            r"argument --epsilon-mm: must be a finite number ≥ 0 \[mm\], got -0\.1",
        ),
        (
            ["run", "x", "--epsilon-mm", "nan"],
            r"argument --epsilon-mm: must be a finite number ≥ 0 \[mm\], got nan",
        ),
        (
            ["run", "x", "--tolerance-um", "-1"],
            r"argument --tolerance-um: must be a number > 0 \[µm\], got '-1'",
        ),
        (["run"], r"the following arguments are required: dataset"),
        (["nosuch"], r"argument COMMAND: invalid choice: 'nosuch' \(choose from .*\)"),
        (["run", "x", "--no-such-option"], r"unrecognized arguments: --no-such-option"),
    ],
)
def test_usage_errors_are_one_line_and_exit_1(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 1
    line = one_line_error(capsys)
    assert re.fullmatch(
        rf"microdisp( \w+)?: error: {message} \(see 'microdisp( \w+)? --help'\)", line
    ), line


def test_help_documents_the_exit_codes(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["--help"], ["run", "--help"]):
        with pytest.raises(SystemExit):
            main(argv)
        text = " ".join(capsys.readouterr().out.split())
        assert (
            "Exit codes: 0 every sensor succeeded; 2 some sensors (or the monitoring) failed"
            in text
        )
        assert "or a usage error (a bad option or value)" in text


def test_simulate_into_a_non_empty_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "twin"
    assert main(["simulate", str(folder), "--scenario", "noise-only", "--seed", "3"]) == 0
    capsys.readouterr()
    assert main(["simulate", str(folder), "--scenario", "noise-only", "--seed", "4"]) == 1
    assert one_line_error(capsys) == (
        f"microdisp: {folder} is not empty: choose a new folder, or pass --overwrite to replace "
        "the twin's files in it"
    )
    assert "overwrite=True" not in capsys.readouterr().err
    assert main(["simulate", str(folder), "--scenario", "noise-only", "--overwrite"]) == 0


def test_out_that_is_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "results"
    out.write_text("not a folder")
    assert main(["run", str(CORPUS / "valid"), "--out", str(out), "--no-prefect"]) == 1
    assert one_line_error(capsys) == f"microdisp: --out {out} exists and is not a folder"


@pytest.mark.parametrize(
    ("code", "text"),
    [(errno.ENOSPC, "No space left on device"), (errno.EROFS, "Read-only file system")],
)
def test_a_full_or_read_only_out_is_one_line(
    code: int,
    text: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The disk fills (or turns read-only) while the results are written: injected at the
    write layer, as no tmpfs can be mounted here."""

    def refuse(self: pl.DataFrame, file: object, *args: object, **kwargs: object) -> None:
        raise OSError(code, text, str(file))

    monkeypatch.setattr(pl.DataFrame, "write_csv", refuse)
    out = tmp_path / "out"
    argv = ["run", str(CORPUS / "valid"), "--out", str(out), "--no-prefect", "--no-report"]
    assert main(argv) == 1
    line = one_line_error(capsys)
    # run_dataset reports the failed write as its outcome (pipelines.run.write): one line
    assert re.fullmatch(rf"microdisp: .*{text} \(.*/calibration\.csv\)", line), line
    assert not [p for p in out.iterdir() if not p.name.startswith(".")]  # nothing looks complete


def test_a_dead_prefect_api_is_refused_quickly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    url = "http://127.0.0.1:9/api"  # port 9 (discard): nothing listens
    monkeypatch.setenv("PREFECT_API_URL", url)
    began = time.perf_counter()
    assert main(["run", str(CORPUS / "valid"), "--out", str(tmp_path / "out")]) == 1
    assert time.perf_counter() - began < DEAD_API_SECONDS
    line = one_line_error(capsys)
    assert re.fullmatch(
        rf"microdisp: Prefect API at {re.escape(url)} is not reachable: .*; unset "
        r"PREFECT_API_URL or use --no-prefect",
        line,
    ), line
    assert not (tmp_path / "out").exists()


def test_a_dot_dot_id_is_refused_with_the_rule(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["run", str(CORPUS / "dataset_id_dot_dot"), "--out", str(tmp_path), "--no-prefect"]
    assert main(argv) == 1
    assert one_line_error(capsys).startswith(
        "microdisp: nothing could be done: file dataset.toml: [dataset] id names the folder "
        "itself or its parent (rule: 1–237 characters"
    )


def test_an_unexpected_error_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import pipelines.run

    def boom(*args: object, **kwargs: object) -> None:
        raise RuntimeError("boom")

    monkeypatch.setattr(pipelines.run, "run_dataset", boom)
    argv = ["run", str(CORPUS / "valid"), "--out", str(tmp_path), "--no-prefect"]
    assert main(argv) == 1
    assert one_line_error(capsys) == (
        "microdisp: internal error: RuntimeError: boom (run with -v for the traceback)"
    )


def test_summary_gives_reasons_and_key_figures(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["run", str(CORPUS / "unknown_sensor_id"), "--out", str(tmp_path), "--no-prefect"]
    assert main([*argv, "--no-report"]) == 2
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "unknown_sensor_id: 2 of 3 sensors calibrated; failed: S9"
    number = r"-?\d+\.\d+"
    figures = (
        rf"WCS O = \({number}, {number}, {number}\) mm  t = \({number}, {number}, {number}\)"
        rf"  RMS \d+\.\d\d µm"
    )
    assert re.fullmatch(rf"  S1 +ok +{figures}", lines[1]), lines[1]
    assert re.fullmatch(rf"  S2 +ok +{figures}", lines[2]), lines[2]
    assert re.fullmatch(
        r"  S9 +failed +registry: not in sensors\.csv, but named in calibration/poses\.csv",
        lines[3],
    ), lines[3]
    # the figures are the weighted WCS means of calibration.csv
    table = pl.read_csv(tmp_path / "unknown_sensor_id" / "calibration.csv").filter(
        (pl.col("sensor_id") == "S1")
        & (pl.col("method") == "weighted")
        & (pl.col("frame") == "wcs")
    )
    assert f"{table['o_x_mm'].mean():.4f}" in lines[1]
    assert f"{table['residual_rms_um'].mean():.2f} µm" in lines[1]


def test_summary_escapes_ids_a_terminal_cannot_show(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["run", str(CORPUS / "sensor_id_formula"), "--out", str(tmp_path), "--no-prefect"]
    assert main([*argv, "--no-report"]) == 2
    out = capsys.readouterr().out
    assert re.search(r"^  =S2 +failed +registry: no valid row in sensors\.csv", out, re.M), out


def test_validate_names_invalid_sensors_and_the_monitoring_fault(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["validate", str(CORPUS / "overlapping_stages")]) == 2
    out = capsys.readouterr().out
    assert "  monitoring: WILL FAIL: file monitoring/stages.csv, column 'start', line 3" in out
    assert main(["validate", str(CORPUS / "sensor_id_with_slash")]) == 2
    out = capsys.readouterr().out
    assert re.search(
        r"^  S/2 +0 samples, 0 repeat\(s\)  WILL FAIL: no valid row in sensors", out, re.M
    )
    assert re.search(r"^  S2 +0 samples, 0 repeat\(s\)  WILL FAIL: not in sensors\.csv", out, re.M)


def test_sigterm_wrapped_by_a_library_still_exits_143(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A library may catch what the SIGTERM handler raises and raise its own error instead
    (pydantic did, while Prefect started: exit 1, "internal error"). It is still a SIGTERM."""
    import argparse
    import os
    import signal

    import pipelines.cli as cli

    def handler(args: argparse.Namespace) -> int:
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5.0)
        except cli.Terminated as error:
            raise RuntimeError("Error calling function `_ser_model`: SystemExit: 143") from error
        return 0

    monkeypatch.setattr(
        argparse.ArgumentParser,
        "parse_args",
        lambda self, argv=None: argparse.Namespace(verbose=False, handler=handler),
    )
    assert main(["run"]) == 143
    assert "terminated (SIGTERM)" in capsys.readouterr().err

    def failing(args: argparse.Namespace) -> int:
        raise RuntimeError("a bug")

    monkeypatch.setattr(  # the next command starts without the signal seen: a bug is a bug
        argparse.ArgumentParser,
        "parse_args",
        lambda self, argv=None: argparse.Namespace(verbose=False, handler=failing),
    )
    assert main(["run"]) == 1
    assert "internal error: RuntimeError: a bug" in capsys.readouterr().err
