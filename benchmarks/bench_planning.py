"""Planning speed: `microdisp plan`'s design for 6 sensors × 2,500 poses (a script, not a test).

Run:  .venv/bin/python benchmarks/bench_planning.py

Request: data/demo (the twin's six sensors, plane.csv, nominal O/t in sensors.csv) at 2,500 poses
per run and tilt caps ±0.6° and ±3°. Reported: wall time of make_plan (candidates, D-optimal
exchange, spread share, move order, validation poses, predicted precision of plan and grid) with
and without the predicted-SD-against-tilt-cap curve (8 caps per sensor), median of 3 runs. The
issue's target: planning 6 sensors × 2,500 poses in < 10 s.
"""

import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from pipelines.iotools.plans import RequestOverrides, read_plan_request
from pipelines.planning.request import make_plan

DEMO = Path(__file__).resolve().parents[1] / "data" / "demo"
POSES = 2500
TARGET_S = 10.0


def timed(cap: float, curve: bool, runs: int = 3) -> float:
    request, _ = read_plan_request(DEMO, RequestOverrides(poses=POSES, max_tilt_deg=cap))
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        make_plan(request, cap_curve=curve)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> int:
    print(f"planning {len(read_plan_request(DEMO)[0].sensors)} sensors × {POSES} poses (data/demo)")
    print(f"{'tilt cap':>9} {'no curve [s]':>13} {'with curve [s]':>15}")
    worst = 0.0
    for cap in (0.6, 3.0):
        plain = timed(cap, curve=False)
        full = timed(cap, curve=True, runs=1)
        worst = max(worst, plain)
        print(f"{cap:>8}° {plain:>13.2f} {full:>15.2f}")
    verdict = "PASS" if worst < TARGET_S else "FAIL"
    print(f"{verdict}  planning < {TARGET_S:.0f} s (worst median {worst:.2f} s, no curve)")
    return 0 if worst < TARGET_S else 1


if __name__ == "__main__":
    sys.exit(main())
