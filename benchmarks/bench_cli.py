"""Start-up figures of the command (a script, not a test).

Run:  .venv/bin/python benchmarks/bench_cli.py [--repeats 5]

Prints the wall time (median of the repeats, each a fresh process) of

- ``microdisp --help`` (target ≤ 0.3 s: the parser imports no polars, prefect, numpy);
- ``microdisp nightly`` on an empty inbox (target ≤ 1 s: a pass with nothing to do imports
  neither the pipeline nor prefect);
- ``microdisp run`` until its first line on the terminal (target ≤ 1 s: "starting Prefect..."
  is printed before prefect is imported; the process is then stopped with SIGTERM, which also
  stops its temporary API server);

and, for scale, a bare ``python -c pass`` of the same interpreter.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MICRODISP = str(Path(sys.executable).parent / "microdisp")


def timed(command: list[str], repeats: int) -> float:
    """Median wall time [s] of running ``command`` to completion."""
    times = []
    for _ in range(repeats):
        began = time.perf_counter()
        subprocess.run(command, check=True, capture_output=True)
        times.append(time.perf_counter() - began)
    return statistics.median(times)


def first_line_s(command: list[str], repeats: int) -> float:
    """Median wall time [s] until the command writes its first line on stderr."""
    times = []
    for _ in range(repeats):
        began = time.perf_counter()
        process = subprocess.Popen(command, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL)
        assert process.stderr is not None
        process.stderr.readline()
        times.append(time.perf_counter() - began)
        process.send_signal(signal.SIGTERM)
        process.wait(timeout=60)
    return statistics.median(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    n = args.repeats
    bare = timed([sys.executable, "-c", "pass"], n)
    helped = timed([MICRODISP, "--help"], n)
    with tempfile.TemporaryDirectory(prefix="microdisp-bench-cli-") as tmp:
        inbox = Path(tmp) / "inbox"
        inbox.mkdir()
        nightly = timed([MICRODISP, "nightly", "--inbox", str(inbox), "--out", f"{tmp}/out"], n)
        first = first_line_s(
            [MICRODISP, "run", str(ROOT / "data" / "demo"), "--out", f"{tmp}/run", "--no-report"],
            max(1, n // 2),
        )
    print(f"python -c pass                      {bare:6.3f} s")
    print(f"microdisp --help                    {helped:6.3f} s   (target <= 0.3 s)")
    print(f"microdisp nightly, empty inbox      {nightly:6.3f} s   (target <= 1 s)")
    print(f"microdisp run, first line on stderr {first:6.3f} s   (target <= 1 s)")
    print(
        f"median of {n} fresh processes ({max(1, n // 2)} for run); load {os.getloadavg()[0]:.1f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
