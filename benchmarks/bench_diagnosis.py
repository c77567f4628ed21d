"""Rates of the self-diagnosis on the twin: the non-linearity test and the datum-hole test.

Run:  PYTHONPATH=. .venv/bin/python benchmarks/bench_diagnosis.py [--repeats 17] [--stations 20000]
      [--hole-bound 50000]   (0 skips a part)

1. Non-linearity ("residuals show structure along the reading"), per unweighted fit, on linear
   sensors (false alarms, target ≤ 5 %) and on sensors with a ±10 µm sine non-linearity
   (detection, target ≥ 90 %), twin realistic otherwise (1.5 µm PV flatness, 2 µm reading noise,
   hexapod noise), on three designs: the paper's grid (525 poses, 1 sample each), a random
   design of 80 poses × 5 samples (replicated poses), and a planned design (`microdisp plan`
   from the grid dataset's nominal, 525 poses, executed by the twin; measured with 3 repeats,
   18 fits per row: 100 % → 17 % false alarms, 83 % detection). Printed for
   the binning by the measured reading, by the predicted reading, and of the poses' mean
   residuals by their predicted reading (what the run uses: a cubic against a line, p < 1e-3;
   with the 10-bin ANOVA at 1e-4 before, seeds 5010-5011, 10 repeats: planned 0 % false alarms,
   10-13 % detection; the cubic, 3-6 repeats: 0 %, 42-56 %); the run
   warns for a sensor when any of its 9 fits (3 methods × 3 repeats) flags, so the per-sensor
   rate is about 9 × the per-fit one.
2. Datum holes (pipelines.registration.blunder): 5 holes of the twin's end effector, tracker u
   per axis 21.6 µm (near, 4.7 m) and 55.5 µm (far, 16 m) plus 1 µm CMM; false alarms over
   blunder-free stations (target ≤ 0.5 %) and detection of one hole displaced by 5 u in a random
   direction, u the per-axis u (and 5 u with u the hole's 3-D u, √3 per axis): the run's test
   (χ²₃ of each hole's leave-one-out residual) beside a per-axis test (max |z| over holes and
   axes, Šidák over the 3n tests).
3. ``--hole-bound N``: the most ANY test can detect of such a blunder at 0.5 % false alarms
   (Neyman-Pearson against the mixture of holes and directions, linearised Gaussian station;
   :func:`hole_bound`), for 5 and 8 holes and |b| = 5 … 7.5 u.
"""

import argparse
import os
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from pipelines.iotools import read_dataset
from pipelines.registration.blunder import FALSE_ALARM, check_holes
from pipelines.run.record import CalibrationJob, Failure, resolve_settings
from pipelines.run.stages import calibrate_job, sensor_repeats
from pipelines.run.uncertainty import run_geometry
from pipelines.simulation import SCENARIOS, simulate, write_dataset
from pipelines.simulation.twin import DATUM_HOLES_CPCS_MM
from pipelines.uncertainty.budget import pose_groups
from pipelines.uncertainty.diagnosis import READING_WARNING, diagnose_fit

REALISTIC = replace(
    SCENARIOS["noise-only"].errors, flatness_pv_um=1.5, nonlinearity_um=0.0, saturation=False
)
DESIGNS = {
    "paper grid (525 poses)": {"design": "paper-grid"},
    "random 80 poses x 5 samples": {
        "design": "random",
        "n_random_poses": 80,
        "samples_per_pose": 5,
    },
    "planned 525 poses": {},  # microdisp plan from the grid dataset, executed by the twin
}


def _simulated(scenario: Any, design: str, seed: int, root: Path) -> Any:
    """The twin's dataset; for the planned design, a plan made from the grid dataset's nominal
    (sensors.csv), executed as ``simulate --plan`` does."""
    if not design.startswith("planned"):
        return simulate(scenario, seed)
    from pipelines.cli.plan import simulate_planned, software
    from pipelines.iotools.plans import RequestOverrides, read_plan_request, write_plan
    from pipelines.planning.request import make_plan

    write_dataset(simulate(scenario, seed), root / "grid")
    request, _ = read_plan_request(
        root / "grid", RequestOverrides(poses=525, repeats=scenario.repeats, seed=seed)
    )
    write_plan(make_plan(request, cap_curve=False), root / "plan", software())
    return simulate_planned(scenario, seed, root / "plan")


def nonlinearity_rates(repeats: int, seed: int, only: str | None = None) -> None:
    print("non-linearity test, per unweighted fit (6 sensors x repeats per row)")
    print(
        f"{'design':<30} {'sensor':<22} {'fits':>5} {'by measured δ':>14} {'by predicted δ':>15} "
        f"{'pose means':>15}"
    )
    for design, extra in DESIGNS.items():
        if only and only not in design:
            continue
        for label, amplitude in (("linear", 0.0), ("±10 µm sine", 10.0)):
            scenario = replace(
                SCENARIOS["noise-only"],
                name="diagnosis",
                repeats=repeats,
                monitoring=False,
                n_validation_poses=0,
                errors=replace(REALISTIC, nonlinearity_um=amplitude),
                **extra,  # type: ignore[arg-type]
            )
            before = after = pooled = fits = 0
            with tempfile.TemporaryDirectory() as tmp:
                write_dataset(_simulated(scenario, design, seed, Path(tmp)), Path(tmp) / "d")
                dataset = read_dataset(Path(tmp) / "d")
                settings = resolve_settings(dataset, None)
                for sid in sorted(dataset.sensors):
                    for repeat in sensor_repeats(dataset, sid):
                        result = calibrate_job(
                            dataset, CalibrationJob(sid, repeat, "unweighted"), settings
                        )
                        if isinstance(result, Failure):
                            continue
                        geometry, tilt = run_geometry(dataset, sid, repeat, settings.pivot_mm)
                        along = float(geometry.plane0.normal @ result.direction)
                        old = diagnose_fit(result.residuals_um, result.delta_mm, tilt)
                        new = diagnose_fit(result.residuals_um, result.delta_mm, tilt, along=along)
                        groups = pose_groups(geometry.angles_deg, geometry.translations_mm)
                        posed = diagnose_fit(
                            result.residuals_um, result.delta_mm, tilt, along=along, poses=groups
                        )
                        fits += 1
                        before += READING_WARNING in old.warnings()
                        after += READING_WARNING in new.warnings()
                        pooled += READING_WARNING in posed.warnings()
            print(
                f"{design:<30} {label:<22} {fits:>5} {100 * before / fits:>13.1f}% "
                f"{100 * after / fits:>14.1f}% {100 * pooled / fits:>14.1f}%"
            )


def hole_rates(stations: int, seed: int) -> None:
    """The run's test (largest T_i of Eq. B1, Šidák over the holes) beside a per-axis test
    (largest |z| = |r_ia| / √(C_i)_aa over holes and axes, Šidák over the 3n two-sided
    tests), on the same stations."""
    from scipy import special

    rng = np.random.default_rng(seed)
    holes = np.array([xyz for _, xyz in DATUM_HOLES_CPCS_MM[:5]])
    ids = [name for name, _ in DATUM_HOLES_CPCS_MM[:5]]
    per_test = 1.0 - (1.0 - FALSE_ALARM) ** (1.0 / (3 * len(ids)))
    z_threshold = float(-special.ndtri(0.5 * per_test))  # two-sided, 3.59 for 5 holes
    print(f"\ndatum-hole test, 5 holes, {stations} stations per row, seed {seed}")
    print(
        f"{'tracker':<22} {'test':<24} {'false alarms':>13} {'detect 5u/axis':>15} "
        f"{'detect 5u 3-D':>14}"
    )
    for label, u_um in (("near (4.7 m) 21.6 µm", 21.6), ("far (16 m) 55.5 µm", 55.5)):
        u_mm, cmm_mm = u_um * 1e-3, 1e-3
        counts = {(test, key): 0 for test in ("chi2", "axis") for key in ("none", "axis", "3d")}
        for _ in range(stations):
            angle = rng.normal(size=3)
            rotation = _rotation(angle)
            wcs_true = holes @ rotation.T + rng.normal(0, 2000.0, size=3)
            cpcs = holes + rng.normal(0, cmm_mm, size=holes.shape)
            wcs = wcs_true + rng.normal(0, u_mm, size=holes.shape)
            direction = rng.normal(size=3)
            direction /= np.linalg.norm(direction)
            hole = int(rng.integers(5))
            for key, size in (("none", 0.0), ("axis", 5 * u_mm), ("3d", 5 * np.sqrt(3) * u_mm)):
                measured = wcs.copy()
                measured[hole] += size * direction
                check = check_holes(cpcs, measured, hole_ids=ids, u_mm=u_mm, u_cpcs_mm=cmm_mm)
                sd = np.sqrt(np.einsum("nii->ni", check.loo_covariance_um2))
                z = np.abs(check.loo_residuals_um / sd).max(axis=1)
                named = {
                    "chi2": check.blunder,
                    "axis": ids[int(np.argmax(z))] if z.max() > z_threshold else None,
                }
                for test, flagged in named.items():
                    if key == "none":
                        counts[(test, key)] += flagged is not None
                    else:
                        counts[(test, key)] += flagged == ids[hole]
        n = stations
        for test, name in (("chi2", "χ²₃ per hole (the run's)"), ("axis", "max |z| per axis")):
            print(
                f"{label:<22} {name:<24} {100 * counts[(test, 'none')] / n:>12.2f}% "
                f"{100 * counts[(test, 'axis')] / n:>14.1f}% "
                f"{100 * counts[(test, '3d')] / n:>13.1f}%"
            )


def hole_bound(samples: int, seed: int, sizes: tuple[float, ...] = (5.0, 6.0, 7.0, 7.5)) -> None:
    """The most any test can detect, at FALSE_ALARM, of one blunder of |b| = k u in a uniformly
    random direction at a uniformly chosen hole (the rows of hole_rates), for the twin's first
    5 and all 8 holes, tracker u the same per axis and known.

    Linearised Gaussian model of a station: the rigid fit's residuals e = (I − H) y, y ~ N(m,
    v I), H the fit's hat matrix, m the blunder at its hole; they are what a test that does not
    depend on where the station stands can use. Against the mixture of every (hole, direction)
    the most powerful test at level α (Neyman-Pearson) rejects for large
    L(e) = mean_i mean_b exp(bᵀe_i / v − bᵀ(I − H)_ii b / 2v): its power is the largest mean
    detection rate over the directions and holes of ANY test at that false-alarm rate, whether
    it also names the hole or not. Directions: 600 Fibonacci points on the sphere; L's
    threshold and power by simulation (``samples`` stations each). Beside it: a known hole's
    own leave-one-out χ²₃ at α (no multiplicity), and the oracle that also knows the transform
    (χ²₃ with non-centrality k²), an upper bound of both; and the run's own test in the same
    model: how often it names the hole, and its false-alarm rate (:func:`_run_test_rates`)."""
    from scipy import stats

    rng = np.random.default_rng(seed)
    count = 600
    g = np.arange(count) + 0.5
    polar, azimuth = np.arccos(1 - 2 * g / count), np.pi * (1 + 5**0.5) * g
    directions = np.column_stack(
        [np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)]
    )
    print(f"\nupper bound of any datum-hole test at {100 * FALSE_ALARM:g} % false alarms")
    print(f"({samples} simulated stations per cell, seed {seed}; u per axis, |b| = k u)")
    print(
        f"{'holes':>5} {'k':>5} {'any test':>9} {'known hole':>11} {'oracle':>7} "
        f"{'run names':>11} {'run f.a.':>9}"
    )
    for n in (5, 8):
        holes = np.array([xyz for _, xyz in DATUM_HOLES_CPCS_MM[:n]])
        design = np.vstack([np.hstack([-_skew(x), np.eye(3)]) for x in holes])  # 3n × 6
        residual = np.eye(3 * n) - design @ np.linalg.solve(design.T @ design, design.T)
        blocks = [residual[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] for i in range(n)]
        loo = []
        for i in range(n):
            rest = np.delete(design, np.s_[3 * i : 3 * i + 3], axis=0)
            row = design[3 * i : 3 * i + 3]
            loo.append(np.eye(3) + row @ np.linalg.solve(rest.T @ rest, row.T))  # C_i / v
        for k in sizes:
            b = k * directions
            half = [0.5 * np.einsum("ki,ij,kj->k", b, m, b) for m in blocks]
            null = rng.normal(size=(samples, 3 * n)) @ residual.T
            threshold = np.quantile(_log_mixture(null, b, half), 1.0 - FALSE_ALARM)
            y = rng.normal(size=(samples, 3 * n))
            at = rng.integers(n, size=samples)
            towards = rng.normal(size=(samples, 3))
            towards /= np.linalg.norm(towards, axis=1, keepdims=True)
            for i in range(n):
                y[at == i, 3 * i : 3 * i + 3] += k * towards[at == i]
            best = float(np.mean(_log_mixture(y @ residual.T, b, half) > threshold))
            chi2 = stats.chi2.isf(FALSE_ALARM, 3)
            known = np.mean(
                [
                    np.mean(
                        stats.ncx2.sf(chi2, 3, np.einsum("ki,ij,kj->k", b, np.linalg.inv(c), b))
                    )
                    for c in loo
                ]
            )
            oracle = float(stats.ncx2.sf(chi2, 3, k * k))
            runs = _run_test_rates(design, k, samples, rng)
            print(
                f"{n:>5} {k:>5.2f} {100 * best:>8.1f}% {100 * known:>10.1f}% {100 * oracle:>6.1f}% "
                f"{100 * runs[1]:>10.1f}% {100 * runs[0]:>8.3f}%"
            )


def _run_test_rates(
    design: np.ndarray, k: float, samples: int, rng: np.random.Generator
) -> tuple[float, float]:
    """(false alarms, named rate of a blunder of k u) of the run's test (largest T_i of Eq. B1
    against the Šidák χ²₃ threshold) in the linearised station of ``design`` (3n × 6, unit
    variance): r_i = y_i − J_i (J_(i)ᵀ J_(i))⁻¹ J_(i)ᵀ y_(i), C_i = the covariance of r_i."""
    from scipy import stats

    n = design.shape[0] // 3
    maps, inverses = [], []
    for i in range(n):
        own = np.arange(3 * i, 3 * i + 3)
        rest = np.delete(np.arange(3 * n), own)
        fit = np.linalg.solve(design[rest].T @ design[rest], design[rest].T)
        m = np.zeros((3, 3 * n))
        m[:, own] = np.eye(3)
        m[:, rest] = -design[own] @ fit
        maps.append(m)
        inverses.append(np.linalg.inv(m @ m.T))
    threshold = stats.chi2.isf(1.0 - (1.0 - FALSE_ALARM) ** (1.0 / n), 3)

    def statistic(y: np.ndarray) -> np.ndarray:
        return np.stack(
            [
                np.einsum("si,ij,sj->s", y @ m.T, c, y @ m.T)
                for m, c in zip(maps, inverses, strict=True)
            ],
            1,
        )

    y = rng.normal(size=(samples, 3 * n))
    false_alarms = float(np.mean(statistic(y).max(axis=1) > threshold))
    at = rng.integers(n, size=samples)
    towards = rng.normal(size=(samples, 3))
    towards /= np.linalg.norm(towards, axis=1, keepdims=True)
    for i in range(n):
        y[at == i, 3 * i : 3 * i + 3] += k * towards[at == i]
    t = statistic(y)
    named = float(np.mean((t.max(axis=1) > threshold) & (t.argmax(axis=1) == at)))
    return false_alarms, named


def _log_mixture(e: np.ndarray, b: np.ndarray, half: list[np.ndarray]) -> np.ndarray:
    """log L(e) of hole_bound: the mean over holes i and blunders b_k of
    exp(b_kᵀ e_i − half_i[k]), per row of the residuals e (s, 3n), in units of √v; in chunks
    of rows (each term is rows × blunders)."""
    out = np.empty(e.shape[0])
    for start in range(0, e.shape[0], 4096):
        rows = e[start : start + 4096]
        terms = []
        for i, quadratic in enumerate(half):
            a = rows[:, 3 * i : 3 * i + 3] @ b.T - quadratic
            top = a.max(axis=1)
            terms.append(top + np.log(np.mean(np.exp(a - top[:, None]), axis=1)))
        stacked = np.stack(terms, axis=1)
        top = stacked.max(axis=1)
        out[start : start + 4096] = top + np.log(np.mean(np.exp(stacked - top[:, None]), axis=1))
    return out


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _rotation(vector: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(vector))
    k = vector / angle
    skew = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.asarray(np.eye(3) + np.sin(angle) * skew + (1 - np.cos(angle)) * skew @ skew)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=17)
    parser.add_argument("--stations", type=int, default=20000)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--only", help="non-linearity designs whose name contains this")
    parser.add_argument(
        "--hole-bound",
        type=int,
        default=0,
        metavar="N",
        help="print the upper bound of any datum-hole test (N simulated stations per cell)",
    )
    args = parser.parse_args()
    if args.hole_bound > 0:
        hole_bound(args.hole_bound, args.seed)
    if args.stations > 0:
        hole_rates(args.stations, args.seed)
    if args.repeats > 0:
        nonlinearity_rates(args.repeats, args.seed, args.only)


if __name__ == "__main__":
    main()
