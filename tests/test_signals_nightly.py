"""SIGTERM of ``microdisp nightly`` with two datasets in flight ends cleanly (exit 143, no
crash), one pass of benchmarks/bench_signals.py (which repeats it on a 100-dataset inbox).

Before, the interpreter finalised under nightly's daemon dataset threads, one of them inside a
C extension, and died by SIGSEGV in libpython (pipelines.cli._leave says why and what changed).
The moment is a state (the second dataset's first stage line in the log), not a time."""

import importlib.util
import signal
import sys
from pathlib import Path
from types import ModuleType

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_signals.py"


def bench() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_signals", BENCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_sigterm_with_two_datasets_in_flight_exits_143_without_a_crash(tmp_path: Path) -> None:
    signals = bench()
    inbox = signals.make_inbox(tmp_path, 6)
    found = signals.sigterm_pass(inbox, tmp_path / "out", marker_count=2, delay_s=0.5)
    assert found.exit_code == 128 + signal.SIGTERM, found.tail
    assert "Fatal Python error" not in found.tail and "Segmentation fault" not in found.tail
    assert "terminated (SIGTERM): no results folder was left half-written" in found.tail
    out = tmp_path / "out"
    # nothing at <out>/<id> looks complete unless it is (the atomic results folders)
    for folder in (p for p in out.iterdir() if p.is_dir() and p.name.startswith("d")):
        assert (folder / "run.json").is_file(), folder
