"""Time of method `robust` against `unweighted` at 10⁵ samples of one sensor (a script, not a test).

Run:  .venv/bin/python benchmarks/bench_robust.py [--samples 100000] [--runs 3]

Data: the twin's error models for one sensor (tests/calibration/robust_twin.py): a design with
±3° tilts and the reading window covered, cubic non-linearity ±10 µm, plane form 3 µm (surface
fitted from 9 × 9 CMM points), 2 µm probe noise and 1 % glitches of 50–300 µm. Printed: median
wall time of each method, the ratio, robust's steps over the samples, its outliers, and both
methods' errors against the truth, and each method's time over one moment pass over the same
samples (ConstraintSystem.build and its 6 × 6 moment matrix, bench_calibration's floor).
OPENBLAS_NUM_THREADS is pinned to 1 (see bench_calibration).
"""

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "calibration"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_calibration import moment_pass_s
from robust_twin import WINDOW_MM, errors, large_tilt_samples

from pipelines.calibration import calibrate
from pipelines.calibration.robust import calibrate_robust


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=100_000, help="samples of the sensor")
    parser.add_argument("--runs", type=int, default=3, help="timed runs per method (median)")
    args = parser.parse_args()
    s = large_tilt_samples(
        2021, n_poses=args.samples, nonlinearity_um=10.0, form_um=3.0, glitch_fraction=0.01
    )
    times: dict[str, list[float]] = {"unweighted": [], "robust": []}
    for _ in range(args.runs):
        began = time.perf_counter()
        plain = calibrate(
            s.normals, s.offsets_mm, s.delta_mm, method="unweighted", range_mm=WINDOW_MM
        )
        times["unweighted"].append(time.perf_counter() - began)
        began = time.perf_counter()
        robust = calibrate_robust(
            s.normals, s.offsets_mm, s.delta_mm, range_mm=WINDOW_MM, geometry=s.geometry
        )
        times["robust"].append(time.perf_counter() - began)
    median = {k: statistics.median(v) for k, v in times.items()}
    one_pass = moment_pass_s(s.normals, s.offsets_mm, s.delta_mm)
    print(
        f"samples: {args.samples}, runs: {args.runs}, load average {os.getloadavg()[0]:.2f}, "
        f"one moment pass {one_pass:.4f} s"
    )
    for name, result in (("unweighted", plain), ("robust", robust)):
        o, t = errors(result.origin_mm, result.direction)
        print(
            f"{name:>10}: {median[name]:7.3f} s ({median[name] / one_pass:5.1f} passes)   "
            f"|O error| per axis {abs(o[0]):6.1f} "
            f"{abs(o[1]):6.1f} {abs(o[2]):6.1f} µm   t error {t:.3f}°"
        )
    order = robust.characteristic.order if robust.characteristic else 0
    print(
        f"robust / unweighted time: {median['robust'] / median['unweighted']:.1f}×; "
        f"robust / one moment pass: {median['robust'] / one_pass:.1f}; "
        f"unweighted / one moment pass: {median['unweighted'] / one_pass:.1f}"
    )
    print(
        f"robust: {robust.iterations} steps with f evaluated over the samples (least squares, "
        f"IRLS), {robust.n_outliers} outliers (true glitches {int(s.glitched.sum())}), "
        f"characteristic order {order}"
    )


if __name__ == "__main__":
    main()
