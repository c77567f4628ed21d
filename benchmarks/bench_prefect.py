"""Whole-run figures: Prefect's fixed cost, and 6 vs 48 sensors with Prefect and report (a script).

Run:  .venv/bin/python benchmarks/bench_prefect.py [--skip-demo] [--skip-paper] [--skip-scaling]
      [--repeats N] [--large N] [--dask N]

Each figure is a fresh ``microdisp run`` process (wall time, start to exit). The machine is
shared, so read them with the load average printed at the end; the CPU time (children included:
the temporary API server) follows the load much less.

- Prefect's fixed cost on a small run: data/demo with the report, ``--no-prefect`` against the
  Prefect flow (temporary API server started by the command), alternated ``--repeats`` times,
  medians compared. Target: Prefect ≤ 1.5 × plain.
- The same on the twin's ``paper`` scenario (6 sensors × 100 repeats), ``--no-report``,
  once per side. Target: ≤ 1.5 × plain. Also printed: the flow's own time (run.json
  ``timings_s``, stages only), which excludes Prefect's start-up.
- Scaling: data/demo (6 sensors) and the same with every sensor copied 8 times (48 sensors,
  ``bench_sensors.replicate``), whole run with Prefect and the report. Target: 48 sensors ≤ 3 ×
  the 6-sensor run. With ``--large N`` (``make bench``: 34, 204 sensors) also the demo × N, whole
  run with Prefect and the report, against the 48-sensor run, with each run's peak RSS (the
  largest process of the run: ``ru_maxrss`` of the reaped children, the 48-sensor run measured
  first). Target: 204 sensors ≤ 5 × 48 sensors, ≤ 3 GB.
- Runners (``--dask N``): data/demo with every sensor copied N times (8: 48 sensors, 34: 204),
  ``--no-report``, with ``--no-prefect``, the Prefect flow's threads and ``--runner dask`` (a
  local cluster of ``--dask-workers 2``). Printed: wall and CPU time, the largest process's peak
  RSS (``ru_maxrss`` of the reaped children), and whether every results file but run.json is
  byte for byte the plain run's. Target: dask ≤ 2.5 × plain, ≤ 3 GB in any process, same files.
"""

from __future__ import annotations

import argparse
import filecmp
import importlib.util
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
MICRODISP = str(Path(sys.executable).parent / "microdisp")


def _replicate() -> Any:
    spec = importlib.util.spec_from_file_location(
        "bench_sensors", ROOT / "benchmarks" / "bench_sensors.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.replicate


#: CPU seconds (user + system) of every finished ``microdisp run`` and its children (the API
#: server included: the command waits for it), by output folder: on a shared machine the wall
#: time follows the load, the CPU time much less.
CPU_S: dict[str, float] = {}


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _peak_gb() -> float:
    """Peak RSS of the largest child process reaped so far [GB]."""
    return resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1e6


def run(dataset: Path, out: Path, *extra: str) -> tuple[float, dict[str, Any]]:
    """Wall time [s] of one ``microdisp run`` and its run.json (its CPU time goes to CPU_S)."""
    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    cpu_before = _children_cpu_s()
    began = time.perf_counter()
    completed = subprocess.run(
        [MICRODISP, "run", str(dataset), "--out", str(out), *extra],
        capture_output=True,
        text=True,
        env=env,
        check=False,
    )
    wall = time.perf_counter() - began
    CPU_S[out.name] = _children_cpu_s() - cpu_before
    if completed.returncode not in (0, 2):
        raise RuntimeError(f"microdisp run failed ({completed.returncode}):\n{completed.stderr}")
    record_path = next(out.glob("*/run.json"))
    return wall, json.loads(record_path.read_text())


def same_results(plain: Path, other: Path) -> list[str]:
    """Results files (all but run.json, which holds times) that differ between two runs."""
    (a,) = [p for p in plain.iterdir() if p.is_dir()]
    (b,) = [p for p in other.iterdir() if p.is_dir()]
    names = {p.relative_to(a) for p in a.rglob("*") if p.is_file()}
    names |= {p.relative_to(b) for p in b.rglob("*") if p.is_file()}
    return sorted(
        str(n)
        for n in names
        if n.name != "run.json"
        and not ((a / n).is_file() and (b / n).is_file() and filecmp.cmp(a / n, b / n, False))
    )


def compare_runners(tmp: Path, copies: int) -> None:
    """Plain, threads and dask on the demo with every sensor copied ``copies`` times."""
    dataset = tmp / f"demo-x{copies}"
    sensors = _replicate()(ROOT / "data" / "demo", dataset, copies)
    print(f"Runners, {sensors} sensors, no report:")
    plain_s = 0.0
    for label, extra in (
        ("plain", ("--no-prefect",)),
        ("threads", ()),
        ("dask", ("--runner", "dask", "--dask-workers", "2")),
    ):
        out = tmp / f"o-{label}-{copies}"
        wall, _ = run(dataset, out, *extra, "--no-report")
        plain_s = plain_s or wall
        differ = same_results(tmp / f"o-plain-{copies}", out)
        peak_gb = _peak_gb()
        verdict = "identical" if not differ else "DIFFER: " + ", ".join(differ[:5])
        print(
            f"  {label:<8} {wall:7.1f} s ({wall / plain_s:4.2f} x plain), "
            f"CPU {CPU_S[out.name]:6.1f} s, largest process so far {peak_gb:4.2f} GB, "
            f"results {verdict}"
        )


def stages_s(record: dict[str, Any]) -> float:
    """Wall time of the run's own stages (not Prefect's start-up) from run.json."""
    timings = record["timings_s"]
    return float(sum(timings.get(k, 0.0) for k in ("ingest", "sensors", "monitoring", "write")))


def side_by_side(dataset: Path, out: Path, label: str, repeats: int, *extra: str) -> None:
    """Plain and Prefect runs of ``dataset``, alternated ``repeats`` times; prints the medians.

    Alternating keeps both sides under the same load; the median of each side is compared.
    """
    walls: dict[str, list[float]] = {"plain": [], "prefect": []}
    stages: dict[str, list[float]] = {"plain": [], "prefect": []}
    cpus: dict[str, list[float]] = {"plain": [], "prefect": []}
    for i in range(repeats):
        for side, flags in (("plain", ("--no-prefect",)), ("prefect", ())):
            folder = out / f"{label}-{side}-{i}"
            wall, record = run(dataset, folder, *flags, *extra)
            walls[side].append(wall)
            stages[side].append(stages_s(record))
            cpus[side].append(CPU_S[folder.name])
    med = {side: statistics.median(values) for side, values in walls.items()}
    print(
        f"Prefect's fixed cost, {label} ({' '.join(extra) or 'with the report'}), "
        f"median of {repeats} alternated runs:"
    )
    for side in ("plain", "prefect"):
        print(
            f"  {side:<8} {med[side]:7.2f} s  (stages {statistics.median(stages[side]):6.2f} s, "
            f"CPU with children {statistics.median(cpus[side]):6.1f} s; runs "
            + ", ".join(f"{w:.1f}" for w in walls[side])
            + " s)"
        )
    print(f"  ratio (whole process) {med['prefect'] / med['plain']:5.2f}  (target <= 1.5)")
    print(f"  fixed cost            {med['prefect'] - med['plain']:5.2f} s")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-demo", action="store_true", help="skip the demo's side by side")
    parser.add_argument("--skip-paper", action="store_true", help="skip the Prefect overhead run")
    parser.add_argument("--skip-scaling", action="store_true", help="skip 6 vs 48 sensors")
    parser.add_argument("--repeats", type=int, default=3, help="alternated runs per side")
    parser.add_argument(
        "--large", type=int, default=0, metavar="N", help="also the demo × N, against 48 sensors"
    )
    parser.add_argument(
        "--dask", type=int, default=0, metavar="N", help="plain vs threads vs dask, demo × N"
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="microdisp-bench-prefect-") as tmp_text:
        tmp = Path(tmp_text)
        if not args.skip_demo:
            side_by_side(ROOT / "data" / "demo", tmp, "demo", args.repeats)
        if not args.skip_paper:
            from pipelines.simulation import SCENARIOS, simulate
            from pipelines.simulation.writer import write_dataset

            paper = write_dataset(simulate(SCENARIOS["paper"], 2021), tmp / "paper")
            side_by_side(paper, tmp, "paper scenario (6 sensors x 100 repeats)", 1, "--no-report")
        if not args.skip_scaling:
            replicate = _replicate()
            small = tmp / "six"
            large = tmp / "forty-eight"
            n_small = replicate(ROOT / "data" / "demo", small, 1)
            n_large = replicate(ROOT / "data" / "demo", large, 8)
            rows = [(n_small, *run(small, tmp / "o-six"), _peak_gb())]
            rows.append((n_large, *run(large, tmp / "o-48"), _peak_gb()))
            if args.large:
                n_huge = replicate(ROOT / "data" / "demo", tmp / "huge", args.large)
                rows.append((n_huge, *run(tmp / "huge", tmp / "o-huge"), _peak_gb()))
            print("Whole run with Prefect and report, " + " vs ".join(f"{r[0]}" for r in rows))
            for sensors, wall, record, peak_gb in rows:
                stage = record["timings_s"]
                print(
                    f"  {sensors:>3} sensors {wall:7.2f} s (sensors {stage.get('sensors', 0):6.2f} "
                    f"s, report {stage.get('report', 0):6.2f} s), largest process so far "
                    f"{peak_gb:4.2f} GB"
                )
            print(
                f"  {n_large} / {n_small}: {rows[1][1] / rows[0][1]:5.2f}  (target <= 3; sensor "
                f"ratio {n_large // n_small})"
            )
            if args.large:
                print(
                    f"  {rows[2][0]} / {n_large}: {rows[2][1] / rows[1][1]:5.2f}  (target <= 5, "
                    f"<= 3 GB; sensor ratio {rows[2][0] / n_large:.2f})"
                )
        if args.dask:
            compare_runners(tmp, args.dask)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
