"""SIGTERM during ``microdisp nightly`` on a long inbox, repeated: how many passes end cleanly.

Each repetition builds nothing new: one inbox of N small datasets (copies of the broken corpus's
``valid`` dataset, 2 sensors each, ids d000…), a fresh --out, ``microdisp nightly`` started in
its own session, and SIGTERM sent at a seeded moment counted from a state (the k-th dataset's
first stage line in the log, never a bare time), so that the signal lands in every phase: the
inbox scan, a dataset's fits, its report, the registry's record, with two datasets in flight
(the default --max-datasets 2). A pass is clean when the command exits 143 (SIGTERM) within
the timeout; a crash is any death by a signal (SIGSEGV: exit −11) or another exit code.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/bench_signals.py [--datasets 100] [--repeats 20]

Prints one line per repetition and ``passes P/R, crashes C``; exit 1 when anything crashed.
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

VALID = Path(__file__).resolve().parents[1] / "tests" / "data" / "broken" / "valid"
MICRODISP = [sys.executable, "-m", "pipelines.cli"]
MARKER = b"ingest: 1 item(s)"  # a dataset's first stage has begun
EXIT_TIMEOUT_S = 60.0
START_TIMEOUT_S = 180.0


def make_inbox(root: Path, n: int) -> Path:
    """``root/inbox`` with ``n`` copies of the valid dataset, each with its own [dataset] id."""
    inbox = root / "inbox"
    for k in range(n):
        folder = inbox / f"d{k:03d}"
        shutil.copytree(VALID, folder)
        manifest = folder / "dataset.toml"
        manifest.write_text(manifest.read_text().replace('id = "valid"', f'id = "d{k:03d}"'))
    return inbox


@dataclass(frozen=True)
class Pass:
    """One SIGTERM: after which marker line and delay, and how the command ended."""

    marker_count: int
    delay_s: float
    exit_code: int | None  # None: it finished (or hung) before the signal
    seconds: float
    tail: str

    @property
    def clean(self) -> bool:
        return self.exit_code == 128 + signal.SIGTERM


def sigterm_pass(inbox: Path, out: Path, marker_count: int, delay_s: float) -> Pass:
    """Start nightly, wait for the ``marker_count``-th MARKER line, sleep ``delay_s``, SIGTERM.

    ``marker_count`` 0 counts ``delay_s`` from the start: the import and the inbox scan, which
    print no line of their own (the one moment the study takes by time)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONFAULTHANDLER": "1"}
    command = [*MICRODISP, "nightly", "--inbox", str(inbox), "--out", str(out)]
    command += ["--settle-seconds", "0"]
    began = time.monotonic()
    process = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, env=env
    )
    seen = threading.Semaphore(0)
    tail: list[bytes] = []

    def drain(stream: object) -> None:
        for line in stream:  # type: ignore[attr-defined]
            if MARKER in line:
                seen.release()
            tail[:] = [*tail[-29:], line]

    threads = [
        threading.Thread(target=drain, args=(s,), daemon=True)
        for s in (process.stdout, process.stderr)
    ]
    for thread in threads:
        thread.start()
    for _ in range(marker_count):
        if not seen.acquire(timeout=START_TIMEOUT_S):
            break
    time.sleep(delay_s)
    if process.poll() is not None:
        code: int | None = None
    else:
        process.send_signal(signal.SIGTERM)
        try:
            code = process.wait(timeout=EXIT_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
            code = None
    for thread in threads:
        thread.join(10.0)
    with_tail = b"".join(tail).decode(errors="replace")
    return Pass(marker_count, delay_s, code, time.monotonic() - began, with_tail)


def study(n_datasets: int, repeats: int, seed: int = 0) -> list[Pass]:
    """``repeats`` SIGTERMs at seeded moments of a nightly pass over ``n_datasets`` datasets."""
    rng = random.Random(seed)
    passes = []
    with tempfile.TemporaryDirectory(prefix="bench-signals-") as tmp:
        inbox = make_inbox(Path(tmp), n_datasets)
        for k in range(repeats):
            out = Path(tmp) / f"out{k}"
            found = sigterm_pass(inbox, out, rng.randint(0, 4), rng.uniform(0.0, 3.0))
            passes.append(found)
            verdict = "ok" if found.clean else f"CRASH exit {found.exit_code}"
            print(
                f"{k + 1:3d}: SIGTERM {found.delay_s:.2f} s after "
                + (f"dataset start #{found.marker_count}" if found.marker_count else "the start")
                + f": {verdict} ({found.seconds:.1f} s)",
                flush=True,
            )
            if not found.clean:
                print(found.tail, flush=True)
            shutil.rmtree(out, ignore_errors=True)
    return passes


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    passes = study(args.datasets, args.repeats, args.seed)
    crashes = sum(not p.clean for p in passes)
    print(f"passes {len(passes) - crashes}/{len(passes)}, crashes {crashes}")
    return 1 if crashes else 0


if __name__ == "__main__":
    sys.exit(main())
