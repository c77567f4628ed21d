"""The ``microdisp nightly`` command and its exit codes (fake pipeline, in process)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from pipelines.cli import main

HERE = Path(__file__).parent


@pytest.fixture(autouse=True)
def _fakes_importable(monkeypatch: pytest.MonkeyPatch, fakes: object) -> None:
    monkeypatch.syspath_prepend(str(HERE))


def _nightly(inbox: Path, out: Path, *extra: str) -> int:
    return main(["nightly", "--inbox", str(inbox), "--out", str(out), "--settle-seconds", "0",
                 "--process", "nightly_fakes:fake_process", *extra])  # fmt: skip


def test_nightly_command_processes_then_skips(
    tmp_path: Path, make_dataset: Callable[..., Path], capsys: pytest.CaptureFixture[str]
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    make_dataset(inbox / "1", "night-1")
    assert _nightly(inbox, out) == 0
    first = capsys.readouterr()
    assert ": OK" in first.out and "| night-1 | process | done | 0 |" in first.out
    assert "night-1: done (exit 0)" in first.err
    assert _nightly(inbox, out) == 0
    assert "| night-1 | skip | - | - |" in capsys.readouterr().out


def test_nightly_command_exit_codes(
    tmp_path: Path, make_dataset: Callable[..., Path], capsys: pytest.CaptureFixture[str]
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    make_dataset(inbox / "1", "night-1", fail=True)
    assert _nightly(inbox, out) == 2
    assert ": ATTENTION" in capsys.readouterr().out
    assert _nightly(tmp_path / "missing", out) == 1
    assert "is not a folder" in capsys.readouterr().err
    assert _nightly(inbox, out, "--median-window", "0") == 1
    assert "median_window must be >= 1" in capsys.readouterr().err
