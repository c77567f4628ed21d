"""Time per sensor of `calibrate` for 10³ … 10⁶ samples, both methods (a script, not a test).

Run:  .venv/bin/python benchmarks/bench_calibration.py [--max-exponent 6] [--blas-threads 1]

Beside each time: `/typical`, the product's time over that of a straightforward research
implementation of the same fit (scipy.optimize.least_squares on (O, polar angles of t) with a
finite-difference Jacobian, started from numpy.linalg.lstsq of Eq. 15; the weighted one with
numpy.histogram weights and the dead band of Eq. 19, started from its own unweighted fit), timed
twice per size (up to 10⁵ samples: at 10⁶ it takes tens of seconds); and `/pass`, the product's
time over one moment pass (ConstraintSystem.build plus its 6 × 6 moment matrix), the floor of
any fit that reads every sample. Both ratios are taken from the shortest of each side's runs in
the same loop: on a shared machine other processes only ever add time, to either side alike.

Data: the paper's pose grid (525 poses) sampled with repetition up to n samples, the Table 2
sensor, 2 µm sensor noise and the hexapod's pose noise. Reported: median wall time of several runs
(fewer runs for the large sizes), the iterations of the final fit, and the peak of the arrays the
fit allocates (estimated from their sizes).

BLAS threads: the fit's matrix products have an inner dimension of 3 or 6 and are memory-bound, so
extra OpenBLAS threads gain nothing, and on a shared 2-core machine they make timings swing by
several times (measured here: 0.46–4.3 s for one 10⁶ fit with 2 threads). The script therefore
pins OPENBLAS_NUM_THREADS (default 1) before numpy is imported, unless it is already set.
"""

import argparse
import os
import statistics
import sys
import time


def _blas_threads_from_argv(argv: list[str]) -> str:
    if "--blas-threads" in argv[:-1]:
        return argv[argv.index("--blas-threads") + 1]
    return "1"


os.environ.setdefault("OPENBLAS_NUM_THREADS", _blas_threads_from_argv(sys.argv))

import numpy as np  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from pipelines.calibration import ConstraintSystem, Method, calibrate, pose_planes  # noqa: E402
from pipelines.geometry.planes import Plane  # noqa: E402
from pipelines.simulation.forward import exact_readings_mm  # noqa: E402
from pipelines.simulation.poses import paper_pose_grid  # noqa: E402

ORIGIN_MM = np.array([18.351, -132.296, 131.764])
DIRECTION = np.array([-0.001, 0.307, -0.949]) / np.linalg.norm([-0.001, 0.307, -0.949])
RUNS = {3: 7, 4: 5, 5: 3, 6: 3}
TYPICAL_MAX_EXPONENT = 5


def _direction(angles: np.ndarray) -> np.ndarray:
    theta, phi = angles
    return np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])


def typical_calibration(
    normals: np.ndarray, offsets: np.ndarray, delta: np.ndarray, method: Method
) -> tuple[np.ndarray, np.ndarray]:
    """A straightforward research implementation of Eqs. 15–22 (module docstring): O, t."""
    design = np.column_stack([normals, delta[:, None] * normals])
    solution = np.linalg.lstsq(design, -offsets, rcond=None)[0]
    t0 = solution[3:] / np.linalg.norm(solution[3:])
    x0 = np.concatenate([solution[:3], [np.arccos(t0[2]), np.arctan2(t0[1], t0[0])]])

    def residuals(x: np.ndarray) -> np.ndarray:
        return normals @ x[:3] + delta * (normals @ _direction(x[3:])) + offsets

    fit = least_squares(residuals, x0, method="lm", xtol=1e-12, ftol=1e-12)
    if method == "weighted":
        counts, edges = np.histogram(delta, bins=20)
        index = np.clip(np.digitize(delta, edges) - 1, 0, 19)
        band = counts[index] / counts.max() * np.sqrt(np.mean(fit.fun**2))  # λ_i ε

        def dead_band(x: np.ndarray) -> np.ndarray:
            f = residuals(x)
            return np.sign(f) * np.maximum(np.abs(f) - band, 0.0)

        fit = least_squares(dead_band, fit.x, method="trf", xtol=1e-12, ftol=1e-12)
    return fit.x[:3], _direction(fit.x[3:])


def moment_pass_s(normals: np.ndarray, offsets: np.ndarray, delta: np.ndarray) -> float:
    """Shortest of five passes building the 6 × 6 moment matrix [s]."""
    times = []
    for _ in range(5):
        start = time.perf_counter()
        ConstraintSystem.build(normals, offsets, delta).moment_matrix()
        times.append(time.perf_counter() - start)
    return min(times)


def make_run(n_samples: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Commanded planes and noisy readings for n samples [mm]."""
    plane0 = Plane.from_coefficients([0.0, 0.0, 1.0], -(ORIGIN_MM[2] + 2.0 * DIRECTION[2]))
    grid = paper_pose_grid()
    poses = grid[rng.integers(0, grid.shape[0], n_samples)]
    normals, offsets = pose_planes(plane0, poses[:, :3], poses[:, 3:])
    actual = poses + np.column_stack(
        [
            np.degrees(rng.normal(0, 3e-6, (n_samples, 3))),
            rng.normal(0, 1.5e-4, (n_samples, 3)),
        ]
    )
    true_normals, true_offsets = pose_planes(plane0, actual[:, :3], actual[:, 3:])
    delta = exact_readings_mm(ORIGIN_MM, DIRECTION, true_normals, true_offsets)
    return normals, offsets, delta + rng.normal(0, 2e-3, n_samples)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-exponent", type=int, default=6, choices=(3, 4, 5, 6))
    parser.add_argument("--blas-threads", default="1", help="OPENBLAS_NUM_THREADS (default 1)")
    args = parser.parse_args()
    print(
        f"OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}, "
        f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores"
    )
    rng = np.random.default_rng(2021)
    print(
        f"{'samples':>9} {'method':>10} {'median s':>9} {'min s':>8} {'runs':>4} {'iter':>4} "
        f"{'|O−O*| µm':>10} {'rms µm':>7} {'/typical':>8} {'/pass':>6}"
    )
    for exponent in range(3, args.max_exponent + 1):
        n_samples = 10**exponent
        normals, offsets, delta = make_run(n_samples, rng)
        methods: tuple[Method, ...] = ("unweighted", "weighted")
        one_pass = moment_pass_s(normals, offsets, delta)
        for method in methods:
            times = []
            for _ in range(RUNS[exponent]):
                start = time.perf_counter()
                result = calibrate(normals, offsets, delta, method=method)
                times.append(time.perf_counter() - start)
            error_um = float(np.linalg.norm(result.origin_mm - ORIGIN_MM) * 1e3)
            median = statistics.median(times)
            typical = "-"
            if exponent <= TYPICAL_MAX_EXPONENT:
                typical_s = []
                for _ in range(2):
                    start = time.perf_counter()
                    typical_calibration(normals, offsets, delta, method)
                    typical_s.append(time.perf_counter() - start)
                typical = f"{min(times) / min(typical_s):.3f}"
            print(
                f"{n_samples:>9} {method:>10} {median:>9.4f} "
                f"{min(times):>8.4f} {len(times):>4} {result.iterations:>4} {error_um:>10.3f} "
                f"{result.residual_rms_um:>7.3f} {typical:>8} {min(times) / one_pass:>6.1f}"
            )
    # Arrays the fit holds at 10⁶: normals 3, offsets 1, readings 1, normal products 6, powers 3,
    # residuals and dead-band work ≈ 6 columns of float64.
    print(f"memory of the fit's arrays at 10⁶ samples ≈ {20 * 8 * 1e6 / 2**20:.0f} MiB")


if __name__ == "__main__":
    main()
