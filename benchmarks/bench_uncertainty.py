"""How much the linearised uncertainty adds to calibration time (issue 8: ≤ 20 %).

On the demo dataset: every sensor × repeat × method is calibrated (the run's calibrate stage),
then its budget (Type A + declared Type B, CPCS and WCS), mean budgets, χ² consistency and
self-diagnosis are computed (the run's uncertainty stage). Best of 3 for each, in wall time and
in this process's CPU time (the steadier figure on a shared machine). Prints a table and the load.
"""

import time
from pathlib import Path

from pipelines.iotools import read_dataset
from pipelines.registration import Registration
from pipelines.run.record import resolve_settings
from pipelines.run.stages import calibrate_job, calibration_jobs, register_sensor
from pipelines.run.uncertainty import sensor_uncertainty, type_b_inputs

DEMO = Path(__file__).resolve().parents[1] / "data" / "demo"
LOADAVG = Path("/proc/loadavg")


def main() -> None:
    dataset = read_dataset(DEMO)
    settings = resolve_settings(dataset, None)
    jobs = calibration_jobs(dataset)
    inputs = type_b_inputs(dataset)
    best_fit = best_u = cpu_fit = cpu_u = float("inf")
    for _ in range(3):
        began, cpu = time.perf_counter(), time.process_time()
        results = {job: calibrate_job(dataset, job, settings) for job in jobs}
        best_fit = min(best_fit, time.perf_counter() - began)
        cpu_fit = min(cpu_fit, time.process_time() - cpu)
        registrations = {sid: register_sensor(dataset, sid) for sid in dataset.sensors}
        began, cpu = time.perf_counter(), time.process_time()
        for sid in dataset.sensors:
            mine = {(j.repeat, j.method): r for j, r in results.items() if j.sensor_id == sid}
            registration = registrations[sid]
            sensor_uncertainty(
                dataset,
                sid,
                mine,  # type: ignore[arg-type]
                registration if isinstance(registration, Registration) else None,
                settings.pivot_mm,
                inputs,
            )
        best_u = min(best_u, time.perf_counter() - began)
        cpu_u = min(cpu_u, time.process_time() - cpu)
    print(f"{'fits':>6} {'time':>5} {'calibrate [s]':>14} {'uncertainty [s]':>16} {'added':>8}")
    for name, fit, u in (("wall", best_fit, best_u), ("cpu", cpu_fit, cpu_u)):
        print(f"{len(jobs):>6} {name:>5} {fit:>14.3f} {u:>16.3f} {100 * u / fit:>7.1f} %")
    if LOADAVG.exists():
        print("load average:", " ".join(LOADAVG.read_text().split()[:3]))


if __name__ == "__main__":
    main()
