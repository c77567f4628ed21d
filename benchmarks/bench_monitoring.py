"""Streamed monitoring: peak memory and time against the stream length (a script, not a test).

Run:  .venv/bin/python benchmarks/bench_monitoring.py [--small 2e6] [--large 2e7] [--format parquet]

Data: data/demo with its monitoring stream replaced by a synthetic one of N samples (6 sensors,
the demo's six stages, a slow drift, a vibration and 0.5 µm noise), written to a temporary folder
in /tmp (never the repository). Each measurement runs in its own subprocess and reports that
process's peak RSS and wall time. The peak is ``VmHWM`` of /proc/self/status, the high-water mark
of the process's own address space: ``getrusage``'s ``ru_maxrss`` is not, because Linux carries
it over ``fork``/``exec`` from the parent — a child started by this script, which has just built
a 2·10⁷-row stream in memory, would report the script's RSS (659 MiB against 457 MiB measured).


- ingest + monitoring: ``read_dataset`` (the row checks, duplicates, ranges, quarantine, the scan)
  and the monitoring passes (exact medians, decimated series) for every sensor;
- the reference: a polars streaming group-by (min, max, median per sensor and stage) of the same
  file, ``collect(engine="streaming")``.

Printed: both for the small and the large stream, the RSS ratio large/small (target ≤ 1.5), the
time ratio ingest+monitoring / polars group-by on the large stream (target ≤ 3), and the shift
case (50 sensors × 8 h × 1 kHz = 1.44·10⁹ samples) extrapolated from the large stream.
"""

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import polars as pl

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "data" / "demo"
SHIFT_SAMPLES = 50 * 8 * 3600 * 1000

PEAK_RSS = """
import resource


def peak_rss():  # VmHWM [bytes]: the peak RSS of this process's own memory (not inherited)
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
"""

CHILD_OURS = (
    PEAK_RSS
    + """
import json, resource, sys, time
began = time.perf_counter()
from pipelines.iotools import read_dataset
from pipelines.monitoring import summarise_statistics
ds = read_dataset(sys.argv[1])
ingest = time.perf_counter() - began
found = ds.monitoring_stream.summaries(ds.manifest.baseline_stage, 0.25)
for sid, f in found.items():
    m = f.medians
    summarise_statistics(
        ds.stages, [0.0, 0.0, 1.0], n_samples=f.n_samples.tolist(), d_min_mm=f.d_min_mm.tolist(),
        d_max_mm=f.d_max_mm.tolist(), settled_count=m.settled_count[0].tolist(),
        settled_middle_mm=m.settled_middle_mm[0], baseline_middle_mm=m.baseline_middle_mm[0],
    )
total = time.perf_counter() - began
usage = resource.getrusage(resource.RUSAGE_SELF)
rss, cpu = peak_rss(), usage.ru_utime + usage.ru_stime
out = {"seconds": total, "ingest_s": ingest, "rss": rss, "cpu": cpu, "sensors": len(found)}
print(json.dumps(out))
"""
)

CHILD_POLARS = (
    PEAK_RSS
    + """
import json, resource, sys, time
import polars as pl
began = time.perf_counter()
stages = json.loads(sys.argv[2])
stage = pl.lit(None, dtype=pl.Int64)
for k, (start, end) in reversed(list(enumerate(stages))):
    stage = pl.when((pl.col("time") >= start) & (pl.col("time") < end)).then(k).otherwise(stage)
path = sys.argv[1]
scan = pl.scan_parquet(path) if path.endswith(".parquet") else pl.scan_csv(path)
out = (
    scan.with_columns(stage.alias("stage"))
    .group_by("sensor_id", "stage")
    .agg(
        pl.col("delta_mm").min().alias("lo"),
        pl.col("delta_mm").max().alias("hi"),
        pl.col("delta_mm").median().alias("m"),
    )
    .collect(engine="streaming")
)
total = time.perf_counter() - began
usage = resource.getrusage(resource.RUSAGE_SELF)
rss, cpu = peak_rss(), usage.ru_utime + usage.ru_stime
print(json.dumps({"seconds": total, "rss": rss, "cpu": cpu, "groups": out.height}))
"""
)


def make_dataset(folder: Path, n_samples: int, fmt: str) -> tuple[Path, list[tuple[float, float]]]:
    """The demo dataset with a synthetic stream of n_samples (6 sensors, time-ordered)."""
    shutil.copytree(DEMO, folder)
    (folder / "monitoring" / "distances.csv").unlink()
    stages = pl.read_csv(DEMO / "monitoring" / "stages.csv")
    sensors = pl.read_csv(DEMO / "sensors.csv")["sensor_id"].to_list()
    per_sensor = n_samples // len(sensors)
    end = float(stages["end"].max())
    rng = np.random.default_rng(2021)
    time_s = np.linspace(0.0, end, per_sensor)
    chunk = 1_000_000
    target = folder / "monitoring" / f"distances.{fmt}"
    frames = []
    for lo in range(0, per_sensor, chunk):
        t = time_s[lo : lo + chunk]
        for k, sid in enumerate(sensors):
            delta = 2.0 + 1e-5 * t * (k + 1) + 3e-4 * np.sin(0.2 * t + k)
            delta += rng.normal(0.0, 5e-4, t.size)
            frames.append(pl.DataFrame({"sensor_id": sid, "time": t, "delta_mm": delta}))
    stream = pl.concat(frames)
    if fmt == "parquet":
        stream.write_parquet(target, row_group_size=1 << 20)
    else:
        stream.write_csv(target)
    windows = list(zip(stages["start"].to_list(), stages["end"].to_list(), strict=True))
    return target, windows


def measure(code: str, *args: str) -> dict[str, float]:
    """Run one measurement in a fresh subprocess; its JSON line."""
    done = subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, check=False, cwd=ROOT
    )
    if done.returncode:
        raise SystemExit(f"measurement failed:\n{done.stderr}")
    result: dict[str, float] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--small", type=float, default=2e6, help="samples of the small stream")
    parser.add_argument("--large", type=float, default=2e7, help="samples of the large stream")
    parser.add_argument("--format", choices=("parquet", "csv"), default="parquet")
    args = parser.parse_args()
    rows = {}
    with tempfile.TemporaryDirectory(prefix="microdisp-bench-monitoring-", dir="/tmp") as tmp:
        for label, n in (("small", int(args.small)), ("large", int(args.large))):
            folder = Path(tmp) / label
            target, windows = make_dataset(folder, n, args.format)
            ours = measure(CHILD_OURS, str(folder))
            reference = measure(CHILD_POLARS, str(target), json.dumps(windows))
            rows[label] = (n, ours, reference)
            shutil.rmtree(folder)
    print(f"stream format: {args.format}, 6 sensors, 6 stages (each measurement its own process)")
    print(
        f"{'samples':>10} {'ours wall s':>11} {'ours CPU s':>10} {'ours RSS MiB':>12} "
        f"{'polars wall s':>13} {'polars CPU s':>12} {'polars RSS MiB':>14}"
    )
    for n, ours, ref in rows.values():
        print(
            f"{n:10.3g} {ours['seconds']:11.2f} {ours['cpu']:10.2f} {ours['rss'] / 2**20:12.0f} "
            f"{ref['seconds']:13.2f} {ref['cpu']:12.2f} {ref['rss'] / 2**20:14.0f}"
        )
    n_large, large, ref_large = rows["large"]
    n_small, small, _ = rows["small"]
    print(f"peak RSS large/small: {large['rss'] / small['rss']:.2f} (target ≤ 1.5)")
    print(
        "ingest+monitoring / polars streaming group-by, large stream: "
        f"wall {large['seconds'] / ref_large['seconds']:.2f}, "
        f"CPU {large['cpu'] / ref_large['cpu']:.2f} (target ≤ 3)"
    )
    # the shift: the per-sample cost between the two streams, plus the fixed start-up cost
    for what in ("seconds", "cpu"):
        per_sample = (large[what] - small[what]) / (n_large - n_small)
        fixed = small[what] - per_sample * n_small
        shift_s = fixed + per_sample * SHIFT_SAMPLES
        print(
            f"shift (50 sensors × 8 h × 1 kHz = {SHIFT_SAMPLES:.3g} samples), extrapolated "
            f"{'wall' if what == 'seconds' else 'CPU'}: {shift_s / 60:.0f} min "
            f"({per_sample * 1e9:.0f} ns/sample + {fixed:.1f} s fixed)"
        )
    print(
        f"shift peak RSS ≈ {large['rss'] / 2**20:.0f} MiB (flat in stream length: batches of 2^20 "
        "rows; histograms bounded at 2^22 cells, collected candidates at 2^23 values)"
    )


if __name__ == "__main__":
    main()
