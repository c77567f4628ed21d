"""Kills at random moments of ``microdisp run`` and ``microdisp nightly`` (issue 12, "Faults").

SIGKILL and SIGTERM (what timeout, systemd and docker stop send), with and without Prefect, at a
few seeded moments. After each kill: the command has exited (SIGTERM: 143, as SIGINT gives 130),
no process of its session and none of its descendants survives (Prefect's API server included,
which ``run`` starts in a session of its own), reading its stdout and stderr to the end does not
hang, nothing at ``<out>/<id>`` looks complete unless it is, and a rerun finishes the work (and
sweeps the temporary folders the kill left).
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
from typing import IO

import psutil
import pytest

from pipelines.nightly.runner import run_nightly
from pipelines.nightly.settings import NightlySettings
from pipelines.run import run_dataset

DATASET = Path(__file__).parent / "data" / "broken" / "valid"
DATASET_ID = "valid"
#: Every file a complete results folder of DATASET holds, the report included.
COMPLETE = ("calibration.csv", "accuracy.csv", "repeatability.csv", "monitoring.csv", "run.json")
EXIT_TIMEOUT_S = 60.0  # the command must be gone this long after the signal
ORPHAN_TIMEOUT_S = 10.0  # its children must be gone this long after it
EOF_TIMEOUT_S = 10.0  # reading its pipes to EOF must end this long after it
MARKER_TIMEOUT_S = 120.0  # a stage's line must show this long after the start (loaded machine)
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


class Pipes:
    """Read the command's stdout and stderr to EOF in the background, one thread each (neither
    pipe can fill and block the command), noting when a line holding ``marker`` shows up."""

    def __init__(self, process: subprocess.Popen[bytes], marker: str = "") -> None:
        assert process.stdout is not None and process.stderr is not None
        self.marker = marker.encode()
        self.seen = threading.Event()
        self.tail: list[bytes] = []  # the last lines, for the failure messages
        self.threads = [
            threading.Thread(target=self._drain, args=(stream,), daemon=True)
            for stream in (process.stdout, process.stderr)
        ]
        for thread in self.threads:
            thread.start()

    def _drain(self, stream: IO[bytes]) -> None:
        for line in stream:
            if self.marker and self.marker in line:
                self.seen.set()
            self.tail = [*self.tail[-19:], line]

    def join(self, timeout_s: float) -> bool:
        """Whether both pipes reached EOF within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        for thread in self.threads:
            thread.join(max(0.0, deadline - time.monotonic()))
        return not any(thread.is_alive() for thread in self.threads)

    def last_lines(self) -> str:
        return b"".join(self.tail).decode(errors="replace")


def descendants_of(pid: int) -> list[psutil.Process]:
    try:
        return list(psutil.Process(pid).children(recursive=True))
    except psutil.Error:
        return []


def living(processes: list[psutil.Process]) -> list[psutil.Process]:
    """Those of ``processes`` still running (psutil checks the start time: no reused pid)."""
    found = []
    for process in processes:
        try:
            if process.is_running() and process.status() != psutil.STATUS_ZOMBIE:
                found.append(process)
        except psutil.Error:
            continue
    return found


def child_named(process: psutil.Process, word: str) -> bool:
    try:
        return any(word in part for part in process.cmdline())
    except psutil.Error:
        return False


def kill_at(
    command: list[str],
    sig: signal.Signals,
    delay_s: float,
    *,
    after_child: str = "",
    after_line: str = "",
) -> int | None:
    """Start ``command`` in its own session with pipes, send ``sig`` after ``delay_s``, and
    check that it exits, leaves no process and closes its pipes.

    ``delay_s`` is counted from the command's start, or from the start of a child process whose
    command line holds ``after_child`` (e.g. Prefect's server ``uvicorn``), or from the first
    output line holding ``after_line`` (a stage of the pipeline). Returns the exit code (None:
    it had finished before the signal)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    process = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, env=env
    )
    pipes = Pipes(process, after_line)
    began = time.monotonic()
    if after_child:
        while not any(child_named(c, after_child) for c in psutil.Process(process.pid).children()):
            assert process.poll() is None, f"the command ended before starting {after_child}"
            assert time.monotonic() - began < EXIT_TIMEOUT_S, f"{after_child} did not start"
            time.sleep(0.05)
    if after_line:
        while not pipes.seen.wait(0.05):
            assert process.poll() is None, (
                f"the command ended before printing {after_line!r}:\n{pipes.last_lines()}"
            )
            assert time.monotonic() - began < MARKER_TIMEOUT_S, f"no {after_line!r} line"
    time.sleep(delay_s)
    # its descendants now, by process (pid and start time): a child in a session of its own
    # (run's temporary API server is one) is not found by the session, only by this list
    descendants = descendants_of(process.pid)
    finished_before = process.poll() is not None
    if not finished_before:
        process.send_signal(sig)
    code = process.wait(timeout=EXIT_TIMEOUT_S)

    def alive() -> list[psutil.Process]:
        return [*session_processes(process.pid), *living(descendants)]

    deadline = time.monotonic() + ORPHAN_TIMEOUT_S
    while alive() and time.monotonic() < deadline:
        time.sleep(0.1)
    survivors = [" ".join(p.cmdline()[:4]) for p in alive()]
    for survivor in alive():
        survivor.kill()
    assert survivors == [], f"orphaned after {sig.name}: {survivors}"
    assert pipes.join(EOF_TIMEOUT_S), "reading the command's stdout/stderr to EOF hangs"
    if finished_before:
        return None
    if sig == signal.SIGTERM:
        assert code == 143, f"SIGTERM gave exit {code}:\n{pipes.last_lines()}"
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
@pytest.mark.parametrize(("sig", "seed"), [(signal.SIGTERM, 1), (signal.SIGKILL, 2)], ids=ids)
def test_kill_run_without_prefect(tmp_path: Path, sig: signal.Signals, seed: int) -> None:
    out = tmp_path / "out"
    # import, ingest, fits, tables, report (seed 1: SIGTERM at 1.7 s, before the tables; seed 2:
    # SIGKILL at 5.8 s, while the report renders; a third seed at 2.2 s repeated seed 1)
    delay = random.Random(seed).uniform(1.0, 6.0)
    command = [*MICRODISP, "run", str(DATASET), "--out", str(out), "--no-prefect"]
    kill_at(command, sig, delay)
    assert_complete_or_absent(out, report=True)
    rerun_finishes(out)


@pytest.mark.slow
@pytest.mark.prefect
@pytest.mark.parametrize(("sig", "seed"), [(signal.SIGTERM, 4), (signal.SIGKILL, 5)], ids=ids)
def test_kill_run_with_prefect(tmp_path: Path, sig: signal.Signals, seed: int) -> None:
    """Killed in the flow's stages: counted from the first stage's log line (a state), not from
    the server's start (on a loaded machine the run once finished before a delay so counted)."""
    out = tmp_path / "out"
    # after "ingest: 1 item(s)" the flow still ingests, fits, budgets, monitors and writes
    # (≈ 3 s measured on an idle machine; longer under load, so the signal lands inside it)
    delay = random.Random(seed).uniform(0.0, 0.5)
    command = [*MICRODISP, "run", str(DATASET), "--out", str(out), "--no-report"]
    code = kill_at(command, sig, delay, after_line="ingest: 1 item(s)")
    assert code is not None, "the run ended before the signal: nothing was tested"
    assert_complete_or_absent(out, report=False)
    rerun_finishes(out)


def nightly_rerun_finishes(inbox: Path, out: Path) -> None:
    """A rerun of nightly on the same folders finishes the work: the dataset is done, its
    folder complete with drift.csv, nothing filed as superseded, no temporary folder left.

    In this process and without the report (rendering it is tested elsewhere; what a kill can
    break here is the registry, the staging and the lock)."""
    summary = run_nightly(inbox, out, settings=NightlySettings(settle_seconds=0.0), render=None)
    assert summary.exit_code == 0, summary.as_dict()
    assert_complete_or_absent(out, report=False)
    assert (out / DATASET_ID / "drift.csv").is_file()
    assert not (out / ".superseded").exists()  # a half-done folder is never filed as a result
    assert not [p.name for p in out.iterdir() if ".tmp-" in p.name or ".lck-" in p.name]


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "seed"), [(signal.SIGKILL, 6), (signal.SIGTERM, 7)], ids=ids)
def test_kill_nightly(tmp_path: Path, sig: signal.Signals, seed: int) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    shutil.copytree(DATASET, inbox / DATASET_ID)
    delay = random.Random(seed).uniform(1.5, 8.0)  # import, process, drift, report, publish
    command = [*MICRODISP, "nightly", "--inbox", str(inbox), "--out", str(out)]
    command += ["--settle-seconds", "0"]
    kill_at(command, sig, delay)
    assert_complete_or_absent(out, report=True)
    nightly_rerun_finishes(inbox, out)


#: When ``nightly --prefect`` is killed, counted from a line of its log: the subflow's first
#: stage, or its last (the results are staged; drift, the report and publishing follow: the
#: window in which issue 12 found half-done folders). The command's temporary Prefect API
#: server (uvicorn, a session of its own) runs in both. (A kill while it boots is not repeated
#: here: it is the server ``run`` starts, tied to its parent from its spawn, and ``run``'s kills
#: cover the boot; each nightly --prefect kill costs 15-35 s on a loaded two-core machine.)
NIGHTLY_PREFECT_MOMENTS = {
    "subflow": {"after_line": "ingest: 1 item(s)"},
    "publishing": {"after_line": "write: done"},
}


@pytest.mark.slow
@pytest.mark.prefect
@pytest.mark.parametrize(
    ("sig", "moment", "seed", "span_s"),
    [
        pytest.param(signal.SIGTERM, "subflow", 9, 1.0, id="SIGTERM-subflow"),
        pytest.param(signal.SIGKILL, "publishing", 10, 4.0, id="SIGKILL-publishing"),
    ],
)
def test_kill_nightly_with_prefect(
    tmp_path: Path, sig: signal.Signals, moment: str, seed: int, span_s: float
) -> None:
    """``nightly --prefect``: the nightly flow, a subflow per dataset and the temporary Prefect
    API server, killed at a seeded moment of one phase."""
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    shutil.copytree(DATASET, inbox / DATASET_ID)
    delay = random.Random(seed).uniform(0.0, span_s)
    command = [*MICRODISP, "nightly", "--prefect", "--inbox", str(inbox), "--out", str(out)]
    command += ["--settle-seconds", "0"]
    code = kill_at(command, sig, delay, **NIGHTLY_PREFECT_MOMENTS[moment])
    assert code is not None, "the nightly run ended before the signal: nothing was tested"
    assert_complete_or_absent(out, report=True)
    nightly_rerun_finishes(inbox, out)


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "seed"), [(signal.SIGKILL, 11), (signal.SIGTERM, 12)], ids=ids)
def test_kill_nightly_with_two_datasets_in_flight(
    tmp_path: Path, sig: signal.Signals, seed: int
) -> None:
    """``nightly --max-datasets 2`` with two datasets processed at once, killed while both are
    in flight: neither leaves a half-done folder, and a rerun finishes both."""
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    dataset_ids = (DATASET_ID, f"{DATASET_ID}-b")
    shutil.copytree(DATASET, inbox / dataset_ids[0])
    shutil.copytree(DATASET, inbox / dataset_ids[1])
    manifest = inbox / dataset_ids[1] / "dataset.toml"
    text = manifest.read_text(encoding="utf-8")
    manifest.write_text(
        text.replace(f'id = "{dataset_ids[0]}"', f'id = "{dataset_ids[1]}"', 1), encoding="utf-8"
    )
    delay = random.Random(seed).uniform(2.0, 6.0)  # both datasets' fits and reports
    command = [*MICRODISP, "nightly", "--inbox", str(inbox), "--out", str(out)]
    command += ["--settle-seconds", "0", "--max-datasets", "2"]
    code = kill_at(command, sig, delay)
    assert code is not None, "the nightly run ended before the signal: nothing was tested"
    expected = set(COMPLETE) | {"report.pdf", "report.html"}
    for dataset_id in dataset_ids:
        final = out / dataset_id
        if final.exists():
            names = {p.name for p in final.iterdir()}
            assert expected <= names, f"half-done folder at {final}: {sorted(names)}"
    summary = run_nightly(inbox, out, settings=NightlySettings(settle_seconds=0.0), render=None)
    assert summary.exit_code == 0, summary.as_dict()
    for dataset_id in dataset_ids:
        assert (out / dataset_id / "drift.csv").is_file(), dataset_id
    assert not (out / ".superseded").exists()
    assert not [p.name for p in out.iterdir() if ".tmp-" in p.name or ".lck-" in p.name]
