"""How much the linearised uncertainty adds to calibration time (issue 8: ≤ 20 %).

On the demo dataset: every sensor × repeat × method is calibrated (the run's calibrate stage),
then its budget (Type A + declared Type B, CPCS and WCS), mean budgets, χ² consistency and
self-diagnosis are computed (the run's uncertainty stage). Best of 3 for each. Prints a table.
"""

import time
from pathlib import Path

from pipelines.iotools import read_dataset
from pipelines.registration import Registration
from pipelines.run.record import resolve_settings
from pipelines.run.stages import calibrate_job, calibration_jobs, register_sensor
from pipelines.run.uncertainty import sensor_uncertainty, type_b_inputs

DEMO = Path(__file__).resolve().parents[1] / "data" / "demo"


def main() -> None:
    dataset = read_dataset(DEMO)
    settings = resolve_settings(dataset, None)
    jobs = calibration_jobs(dataset)
    inputs = type_b_inputs(dataset)
    best_fit = best_u = float("inf")
    for _ in range(3):
        began = time.perf_counter()
        results = {job: calibrate_job(dataset, job, settings) for job in jobs}
        best_fit = min(best_fit, time.perf_counter() - began)
        registrations = {sid: register_sensor(dataset, sid) for sid in dataset.sensors}
        began = time.perf_counter()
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
    print(f"{'fits':>6} {'calibrate [s]':>14} {'uncertainty [s]':>16} {'added':>8}")
    print(f"{len(jobs):>6} {best_fit:>14.3f} {best_u:>16.3f} {100 * best_u / best_fit:>7.1f} %")


if __name__ == "__main__":
    main()
