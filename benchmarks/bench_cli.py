"""Start-up figures of the command (a script, not a test).

Run:  .venv/bin/python benchmarks/bench_cli.py [--repeats 5]

Prints the wall time (median of the repeats, each a fresh process) of

- ``microdisp --help`` (target ≤ 0.3 s: the parser imports no polars, prefect, numpy);
- ``microdisp nightly`` on an empty inbox (target ≤ 1 s: a pass with nothing to do imports
  neither the pipeline nor prefect);
- ``microdisp run`` until its first line on the terminal (target ≤ 1 s: "starting Prefect..."
  is printed before prefect is imported; the process is then stopped with SIGTERM, which also
  stops its temporary API server);

and, for scale, a bare ``python -c pass`` of the same interpreter;

- ``import pipelines.run`` over ``python -c pass`` (target <= 15x) and, beside it, the floor
  any pipeline import pays: ``import numpy, polars`` over ``pass``. These three are run
  interleaved (one of each per round, best of the rounds, so that a shared machine's load
  reaches all three alike), from a bytecode cache in a temporary folder (warmed once: an
  installed package has its .pyc files; PYTHONDONTWRITEBYTECODE is dropped for these runs);
- the exit of ``microdisp run data/demo --no-prefect --no-report``: the time from the handler's
  return to the end of the process, with the fast exit of a plain command (``os._exit`` after the
  exit hooks) and without it (the probe calls ``main`` with an argument list, which, like a test
  or an embedding program, takes the interpreter's normal exit).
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


def best_of_interleaved(
    commands: dict[str, list[str]], rounds: int, env: dict[str, str]
) -> dict[str, float]:
    """Best wall time [s] of each command, one run of each per round."""
    best = dict.fromkeys(commands, float("inf"))
    for _ in range(rounds):
        for name, command in commands.items():
            began = time.perf_counter()
            subprocess.run(command, check=True, capture_output=True, env=env)
            best[name] = min(best[name], time.perf_counter() - began)
    return best


def import_ratios(rounds: int) -> dict[str, float]:
    """``python -c pass``, ``import numpy, polars`` and ``import pipelines.run`` [s]."""
    with tempfile.TemporaryDirectory(prefix="microdisp-bench-pyc-") as cache:
        env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        env["PYTHONPYCACHEPREFIX"] = cache
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
        commands = {
            "pass": [sys.executable, "-c", "pass"],
            "numpy, polars": [sys.executable, "-c", "import numpy, polars"],
            "pipelines.run": [sys.executable, "-c", "import pipelines.run"],
        }
        subprocess.run(commands["pipelines.run"], check=True, env=env)  # warm the cache
        return best_of_interleaved(commands, rounds, env)


EXIT_PROBE = """
import os, sys, time
from pipelines.cli import main
fast = sys.argv[1] == "fast"
sys.argv = ["microdisp", *sys.argv[2:]]
code = main() if fast else main(sys.argv[1:])  # an argument list: the normal exit
os.write(2, f"\\nMAIN_RETURNED {time.time():.6f}\\n".encode())
sys.exit(code)
"""

HANDLER_CLOCK = """
import argparse, os, time
_parse = argparse.ArgumentParser.parse_args
def _clocked(self, *a, **k):
    ns = _parse(self, *a, **k)
    handler = getattr(ns, "handler", None)
    if handler is not None:
        def timed(args):
            code = handler(args)
            os.write(2, f"\\nHANDLER_RETURNED {time.time():.6f}\\n".encode())
            return code
        ns.handler = timed
    return ns
argparse.ArgumentParser.parse_args = _clocked
"""


def exit_s(fast: bool, out: str, repeats: int) -> float:
    """Median time [s] from the run handler's return to the end of its process."""
    probe = HANDLER_CLOCK + EXIT_PROBE
    command = [sys.executable, "-c", probe, "fast" if fast else "normal", "run"]
    command += [str(ROOT / "data" / "demo"), "--no-prefect", "--no-report", "--out", out]
    times = []
    for _ in range(repeats):
        done = subprocess.run(command, check=True, capture_output=True, text=True)
        ended = time.time()
        returned = [line for line in done.stderr.splitlines() if "HANDLER_RETURNED" in line]
        times.append(ended - float(returned[-1].split()[1]))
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
        exit_fast = exit_s(True, f"{tmp}/exit", max(1, n // 2))
        exit_normal = exit_s(False, f"{tmp}/exit", max(1, n // 2))
    imports = import_ratios(max(3, n))
    print(f"python -c pass                      {bare:6.3f} s")
    print(f"microdisp --help                    {helped:6.3f} s   (target <= 0.3 s)")
    print(f"microdisp nightly, empty inbox      {nightly:6.3f} s   (target <= 1 s)")
    print(f"microdisp run, first line on stderr {first:6.3f} s   (target <= 1 s)")
    base = imports["pass"]
    print(
        f"import pipelines.run                {imports['pipelines.run']:6.3f} s   "
        f"{imports['pipelines.run'] / base:5.1f}x python -c pass (target <= 15x)"
    )
    print(
        f"import numpy, polars (the floor)    {imports['numpy, polars']:6.3f} s   "
        f"{imports['numpy, polars'] / base:5.1f}x python -c pass"
    )
    print(
        f"  (best of {max(3, n)} interleaved rounds; python -c pass {base:.3f} s in these rounds)"
    )
    print(
        f"exit after the results, plain run   {exit_fast:6.3f} s   "
        f"(normal interpreter exit {exit_normal:.3f} s)"
    )
    print(
        f"median of {n} fresh processes ({max(1, n // 2)} for run); load {os.getloadavg()[0]:.1f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
