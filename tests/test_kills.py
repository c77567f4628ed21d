"""Kills at random moments of ``microdisp run`` and ``microdisp nightly`` (issue 12, "Faults").

SIGKILL and SIGTERM (what timeout, systemd and docker stop send), with and without Prefect, at a
few seeded moments. After each kill: the command has exited (SIGTERM: 143, as SIGINT gives 130),
no process of its session survives (Prefect's ephemeral server included), reading its stdout and
stderr to the end does not hang, nothing at ``<out>/<id>`` looks complete unless it is, and a
rerun finishes the work (and sweeps the temporary folders the kill left).
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest

from pipelines.run import run_dataset

DATASET = Path(__file__).parent / "data" / "broken" / "valid"
DATASET_ID = "valid"
#: Every file a complete results folder of DATASET holds, the report included.
COMPLETE = ("calibration.csv", "accuracy.csv", "repeatability.csv", "monitoring.csv", "run.json")
EXIT_TIMEOUT_S = 60.0  # the command must be gone this long after the signal
ORPHAN_TIMEOUT_S = 10.0  # its children must be gone this long after it
EOF_TIMEOUT_S = 10.0  # reading its pipes to EOF must end this long after it
UVICORN = "uvicorn"  # Prefect's ephemeral API server runs as ``python -m uvicorn ...``
MICRODISP = [str(Path(sys.executable).parent / "microdisp")]


def ids(value: object) -> str:
    if isinstance(value, signal.Signals):
        return value.name
    return ("rerun" if value else "") if isinstance(value, bool) else f"seed{value}"


def session_processes(sid: int) -> list[psutil.Process]:
    """Live processes of session ``sid`` (the command started with start_new_session)."""
    found = []
    for process in psutil.process_iter(["pid", "status"]):
        try:
            if os.getsid(process.pid) == sid and process.status() != psutil.STATUS_ZOMBIE:
                found.append(process)
        except (ProcessLookupError, psutil.Error, PermissionError):
            continue
    return found


def read_to_eof(process: subprocess.Popen[bytes]) -> threading.Thread:
    """Read stdout and stderr to EOF in the background (the test checks it finishes)."""

    def drain() -> None:
        assert process.stdout is not None and process.stderr is not None
        for stream in (process.stdout, process.stderr):
            stream.read()

    thread = threading.Thread(target=drain, daemon=True)
    thread.start()
    return thread


def child_named(process: psutil.Process, word: str) -> bool:
    try:
        return any(word in part for part in process.cmdline())
    except psutil.Error:
        return False


def kill_at(
    command: list[str], sig: signal.Signals, delay_s: float, *, after_child: str = ""
) -> int | None:
    """Start ``command`` in its own session with pipes, send ``sig`` after ``delay_s`` (counted
    from the start of a child process whose command line holds ``after_child``, e.g. Prefect's
    server ``uvicorn``), and check that it exits, leaves no process and closes its pipes.
    Returns its exit code (None: it had finished before the signal)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    process = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, env=env
    )
    drained = read_to_eof(process)
    began = time.monotonic()
    if after_child:
        while not any(child_named(c, after_child) for c in psutil.Process(process.pid).children()):
            assert process.poll() is None, f"the command ended before starting {after_child}"
            assert time.monotonic() - began < EXIT_TIMEOUT_S, f"{after_child} did not start"
            time.sleep(0.05)
    time.sleep(delay_s)
    finished_before = process.poll() is not None
    if not finished_before:
        process.send_signal(sig)
    code = process.wait(timeout=EXIT_TIMEOUT_S)
    deadline = time.monotonic() + ORPHAN_TIMEOUT_S
    while session_processes(process.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    survivors = [" ".join(p.cmdline()[:4]) for p in session_processes(process.pid)]
    for survivor in session_processes(process.pid):
        survivor.kill()
    assert survivors == [], f"orphaned after {sig.name}: {survivors}"
    drained.join(EOF_TIMEOUT_S)
    assert not drained.is_alive(), "reading the command's stdout/stderr to EOF hangs"
    if finished_before:
        return None
    if sig == signal.SIGTERM:
        assert code == 143, f"SIGTERM gave exit {code}"
    return code


def assert_complete_or_absent(out: Path, *, report: bool) -> None:
    """Nothing at <out>/<id> looks complete unless it is."""
    final = out / DATASET_ID
    if final.exists():
        names = {p.name for p in final.iterdir()}
        expected = set(COMPLETE) | ({"report.pdf", "report.html"} if report else set())
        assert expected <= names, f"half-done folder at {final}: {sorted(names)}"


def rerun_finishes(out: Path) -> None:
    """A rerun on the same out folder writes the results and leaves no temporary folder."""
    outcome = run_dataset(DATASET, out)
    assert outcome.exit_code == 0 and outcome.results_dir == out / DATASET_ID
    assert not [p.name for p in out.iterdir() if ".tmp-" in p.name or ".lck-" in p.name]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("sig", "seed"), [(signal.SIGTERM, 1), (signal.SIGKILL, 2), (signal.SIGTERM, 3)], ids=ids
)
def test_kill_run_without_prefect(tmp_path: Path, sig: signal.Signals, seed: int) -> None:
    out = tmp_path / "out"
    delay = random.Random(seed).uniform(1.0, 6.0)  # import, ingest, fits, tables, report
    command = [*MICRODISP, "run", str(DATASET), "--out", str(out), "--no-prefect"]
    kill_at(
        command,
        sig,
        delay,
    )
    assert_complete_or_absent(out, report=True)
    rerun_finishes(out)


@pytest.mark.slow
@pytest.mark.prefect
@pytest.mark.parametrize(("sig", "seed"), [(signal.SIGTERM, 4), (signal.SIGKILL, 5)], ids=ids)
def test_kill_run_with_prefect(tmp_path: Path, sig: signal.Signals, seed: int) -> None:
    out = tmp_path / "out"
    delay = random.Random(seed).uniform(0.5, 4.0)  # counted from the ephemeral server's start
    command = [*MICRODISP, "run", str(DATASET), "--out", str(out), "--no-report"]
    code = kill_at(command, sig, delay, after_child=UVICORN)
    assert code is not None, "the run ended before the signal: nothing was tested"
    assert_complete_or_absent(out, report=False)
    rerun_finishes(out)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("sig", "seed", "rerun"), [(signal.SIGKILL, 6, True), (signal.SIGTERM, 7, False)], ids=ids
)
def test_kill_nightly(tmp_path: Path, sig: signal.Signals, seed: int, rerun: bool) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    shutil.copytree(DATASET, inbox / DATASET_ID)
    delay = random.Random(seed).uniform(1.5, 8.0)
    command = [*MICRODISP, "nightly", "--inbox", str(inbox), "--out", str(out)]
    command += ["--settle-seconds", "0"]
    kill_at(command, sig, delay)
    assert_complete_or_absent(out, report=True)
    if not rerun:  # one rerun (with its report) is enough to show the work is finished
        return
    again = subprocess.run(command, capture_output=True, text=True, timeout=180)
    assert again.returncode == 0, again.stderr
    assert_complete_or_absent(out, report=True)
    assert (out / DATASET_ID / "drift.csv").is_file()
    assert not (out / ".superseded").exists()  # a half-done folder is never filed as a result
    assert not [p.name for p in out.iterdir() if ".tmp-" in p.name or ".lck-" in p.name]
