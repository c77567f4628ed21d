"""Results folders for the report tests, following docs/INTERNAL_API.md "The results folder".

``full`` is a plausible run of the paper's six positioner sensors (plus one that failed), three
calibration repeats, both methods, both frames, validation planes for five sensors and hold-out
samples for one, registration, monitoring through the paper's six assembly stages and quarantined
rows. ``minimal`` is a CPCS-only run with no repeats, no monitoring and no accuracy data. The
numbers are synthetic (seeded numpy), built so the tables agree with the detail files.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest

from pipelines.reporting import ReportPaths, render_report

STAGES = ("Prewrite", "Spar", "Actuator", "Hinge", "Lower panel", "Upper panel")
STAGE_LENGTH_S = 1200.0
SENSORS = {  # sensor_id -> (positioner, O^W [mm] and t^W from the paper's Table 3)
    "SP1": ("SP 1", (-1680.845, -748.645, 123.805), (-0.028, 0.910, -0.414)),
    "AP1": ("AP 1", (-1871.246, -480.598, 109.775), (0.326, -0.197, -0.925)),
    "AP2": ("AP 2", (-1742.015, -469.605, 106.003), (-0.116, 0.993, 0.021)),
    "HP1": ("HP 1", (-1870.849, -229.299, 115.794), (0.007, -0.210, -0.978)),
    "HP2": ("HP 2", (-1717.989, -209.531, 81.399), (0.279, 0.946, -0.163)),
    "SP2": ("SP 2", (-1672.594, 571.228, 113.139), (0.080, 0.992, -0.096)),
}
FAILED = {"TP9": ("Spare", "poses never tilt the plane: t is unobservable")}
HOLDOUT_SENSOR = "HP2"
METHODS = ("weighted", "unweighted")
N_REPEATS = 3
N_POSES = 441
BINS = 20
HOLES = ("H1", "H2", "H3", "H4")


@dataclass(frozen=True)
class Names:
    """Free-text names the fixture writes, so a test can plant hostile text in them."""

    stages: tuple[str, ...] = STAGES
    positioners: tuple[str, ...] = tuple(p for p, _, _ in SENSORS.values())
    failed_message: str = FAILED["TP9"][1]
    warning: str = "validation planes missing for HP2: accuracy from 5-fold hold-out"


def _unit(vector: np.ndarray) -> np.ndarray:
    return np.asarray(vector / np.linalg.norm(vector), dtype=float)


def _write_csv(frame: pl.DataFrame, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    frame.write_csv(path)


def _box(errors_um: np.ndarray) -> dict[str, float]:
    quantiles = np.quantile(errors_um, [0.0, 0.25, 0.5, 0.75, 1.0], method="linear")
    return {
        "min_um": float(quantiles[0]),
        "q1_um": float(quantiles[1]),
        "median_um": float(quantiles[2]),
        "q3_um": float(quantiles[3]),
        "max_um": float(quantiles[4]),
        "rms_um": float(np.sqrt(np.mean(errors_um**2))),
    }


def _calibration_tables(
    rng: np.random.Generator,
    folder: Path,
    sensors: dict[str, str],
    frames: tuple[str, ...],
    n_repeats: int,
) -> dict[str, float]:
    """Write calibration.csv/.parquet, details/samples.parquet, bins.csv, uncertainty.csv."""
    cal_rows, sample_frames, bin_rows, unc_rows = [], [], [], []
    epsilon_um: dict[str, float] = {}
    for index, sensor in enumerate(sensors):
        o_wcs = np.array(SENSORS.get(sensor, ("", (-1700.0, 0.0, 100.0), (0, 1, 0)))[1])
        t_wcs = _unit(np.array(SENSORS.get(sensor, ("", (0, 0, 0), (0.0, 1.0, 0.0)))[2]))
        o_cpcs = np.array([18.0 - 15.0 * index, -132.0 + 45.0 * index, 131.7])
        t_cpcs = _unit(np.array([0.01 * index - 0.02, 0.30, -0.95]))
        eps_um = 3.0 + 0.4 * index
        epsilon_um[sensor] = eps_um
        for repeat in range(n_repeats):
            delta_mm = np.clip(rng.normal(2.0, 0.6, N_POSES), 0.35, 3.9)
            counts, edges = np.histogram(delta_mm, bins=BINS)
            weights_bin = counts / counts.max()
            which = np.clip(np.searchsorted(edges, delta_mm, side="right") - 1, 0, BINS - 1)
            n_filtered = int(np.sum((delta_mm < 0.4) | (delta_mm > 3.8)))
            for k in range(BINS):
                bin_rows.append(
                    {
                        "sensor_id": sensor,
                        "repeat": repeat,
                        "bin": k,
                        "lo_mm": edges[k],
                        "hi_mm": edges[k + 1],
                        "count": int(counts[k]),
                        "weight": weights_bin[k],
                    }
                )
            for method in METHODS:
                scale = 2.5 if method == "weighted" else 6.0
                bias = 0.0 if method == "weighted" else 4.0 * (delta_mm - 2.0)
                residual_um = rng.normal(0.0, scale, N_POSES) + bias
                sample_frames.append(
                    pl.DataFrame(
                        {
                            "sensor_id": sensor,
                            "repeat": repeat,
                            "method": method,
                            "delta_mm": delta_mm,
                            "weight": weights_bin[which],
                            "residual_um": residual_um,
                        }
                    )
                )
                jitter_o_mm = rng.normal(0.0, [0.005, 0.008, 0.001])
                jitter_t = rng.normal(0.0, 4e-4, 3)
                method_shift_mm = 0.0 if method == "weighted" else 0.012
                rms_um = float(np.sqrt(np.mean(residual_um**2)))
                for frame in frames:
                    origin = (o_wcs if frame == "wcs" else o_cpcs) + jitter_o_mm + method_shift_mm
                    direction = _unit((t_wcs if frame == "wcs" else t_cpcs) + jitter_t)
                    cal_rows.append(
                        {
                            "sensor_id": sensor,
                            "repeat": repeat,
                            "method": method,
                            "frame": frame,
                            "o_x_mm": origin[0],
                            "o_y_mm": origin[1],
                            "o_z_mm": origin[2],
                            "t_x": direction[0],
                            "t_y": direction[1],
                            "t_z": direction[2],
                            "residual_rms_um": rms_um,
                            "n_samples": N_POSES - n_filtered,
                            "n_filtered": n_filtered,
                            "epsilon_um": eps_um if method == "weighted" else 0.0,
                        }
                    )
                unc_rows.append(
                    {
                        "sensor_id": sensor,
                        "repeat": repeat,
                        "method": method,
                        "sd_o_x_um": 0.8,
                        "sd_o_y_um": 1.1,
                        "sd_o_z_um": 0.3,
                        "sd_t_deg": 0.004,
                    }
                )
    calibration = pl.DataFrame(cal_rows)
    _write_csv(calibration, folder / "calibration.csv")
    calibration.write_parquet(folder / "calibration.parquet")
    pl.concat(sample_frames).write_parquet(folder / "details" / "samples.parquet")
    _write_csv(pl.DataFrame(bin_rows), folder / "details" / "bins.csv")
    _write_csv(pl.DataFrame(unc_rows), folder / "details" / "uncertainty.csv")
    return epsilon_um


def _accuracy_tables(rng: np.random.Generator, folder: Path, sensors: list[str]) -> None:
    rows, error_frames = [], []
    for sensor in sensors:
        source = "holdout" if sensor == HOLDOUT_SENSOR else "validation"
        n = 60 if source == "validation" else N_POSES
        for method in METHODS:
            if method == "weighted":
                errors_um = rng.normal(1.0, 4.0, n)
            else:
                errors_um = rng.normal(-2.0, 12.0, n)
            rows.append({"sensor_id": sensor, "method": method, "n": n, **_box(errors_um)})
            error_frames.append(
                pl.DataFrame(
                    {"sensor_id": sensor, "method": method, "source": source, "error_um": errors_um}
                )
            )
    _write_csv(pl.DataFrame(rows), folder / "accuracy.csv")
    pl.concat(error_frames).write_parquet(folder / "details" / "accuracy_errors.parquet")


def _repeatability_table(folder: Path, frame: str) -> None:
    calibration = pl.read_csv(folder / "calibration.csv").filter(pl.col("frame") == frame)
    rows = []
    for (sensor, method), group in calibration.group_by(
        ["sensor_id", "method"], maintain_order=True
    ):
        origins = group.select("o_x_mm", "o_y_mm", "o_z_mm").to_numpy()
        directions = group.select("t_x", "t_y", "t_z").to_numpy()
        mean_t = _unit(directions.mean(axis=0))
        angles_deg = np.degrees(np.arccos(np.clip(directions @ mean_t, -1.0, 1.0)))
        sd_o_um = origins.std(axis=0, ddof=1) * 1000.0
        rows.append(
            {
                "sensor_id": sensor,
                "method": method,
                "n_repeats": len(group),
                "o_x_mm": origins[:, 0].mean(),
                "o_y_mm": origins[:, 1].mean(),
                "o_z_mm": origins[:, 2].mean(),
                "t_x": mean_t[0],
                "t_y": mean_t[1],
                "t_z": mean_t[2],
                "sd_o_x_um": sd_o_um[0],
                "sd_o_y_um": sd_o_um[1],
                "sd_o_z_um": sd_o_um[2],
                "sd_t_deg": float(np.sqrt(np.sum(angles_deg**2) / (len(group) - 1))),
            }
        )
    _write_csv(pl.DataFrame(rows), folder / "repeatability.csv")


def _registration_table(
    rng: np.random.Generator, folder: Path, sensors: list[str]
) -> dict[str, float]:
    rows, rms_um = [], {}
    for sensor in sensors:
        residuals_um = rng.normal(0.0, 7.0, (len(HOLES), 3))
        norms_um = np.linalg.norm(residuals_um, axis=1)
        rms_um[sensor] = float(np.sqrt(np.mean(norms_um**2)))
        for hole, vector, norm in zip(HOLES, residuals_um, norms_um, strict=True):
            rows.append(
                {
                    "sensor_id": sensor,
                    "hole_id": hole,
                    "dx_um": vector[0],
                    "dy_um": vector[1],
                    "dz_um": vector[2],
                    "residual_um": norm,
                }
            )
    _write_csv(pl.DataFrame(rows), folder / "details" / "registration.csv")
    return rms_um


def _monitoring_tables(
    rng: np.random.Generator,
    folder: Path,
    sensors: list[str],
    positioners: dict[str, str],
    stages: tuple[str, ...],
) -> None:
    time_s = np.arange(0.0, STAGE_LENGTH_S * len(stages), 2.0)
    stage_rows = [
        {"stage": name, "start_s": k * STAGE_LENGTH_S, "end_s": (k + 1) * STAGE_LENGTH_S}
        for k, name in enumerate(stages)
    ]
    _write_csv(pl.DataFrame(stage_rows), folder / "details" / "stages.csv")
    series, summary = [], []
    for index, sensor in enumerate(sensors):
        direction = _unit(np.array(SENSORS[sensor][2]))
        stage_index = np.minimum((time_s // STAGE_LENGTH_S).astype(int), len(stages) - 1)
        amplitude_um = np.where(stage_index == 0, 2.0, 10.0 + 8.0 * ((index + stage_index) % 4))
        steps_um = np.cumsum(np.r_[0.0, rng.normal(0.0, 1.2, len(stages) - 1)])
        offset_um = (
            amplitude_um * np.sin(time_s / (37.0 + 5 * index)) * rng.uniform(0.3, 1.0, time_s.size)
            + steps_um[stage_index]
            + rng.normal(0.0, 0.5, time_s.size)
        )
        offset_um[stage_index == 0] -= np.median(offset_um[stage_index == 0])
        displacement = offset_um[:, None] * direction[None, :]
        series.append(
            pl.DataFrame(
                {
                    "sensor_id": sensor,
                    "positioner": positioners[sensor],
                    "time_s": time_s,
                    "offset_um": offset_um,
                    "dx_um": displacement[:, 0],
                    "dy_um": displacement[:, 1],
                    "dz_um": displacement[:, 2],
                }
            )
        )
        for k, name in enumerate(stages):
            inside = stage_index == k
            settled = inside & (time_s >= (k + 0.75) * STAGE_LENGTH_S)
            after_um = float(np.median(offset_um[settled])) * direction
            summary.append(
                {
                    "sensor_id": sensor,
                    "positioner": positioners[sensor],
                    "stage": name,
                    "d_min_um": float(offset_um[inside].min()),
                    "d_max_um": float(offset_um[inside].max()),
                    "dx_um": after_um[0],
                    "dy_um": after_um[1],
                    "dz_um": after_um[2],
                }
            )
    pl.concat(series).write_parquet(folder / "details" / "monitoring_series.parquet")
    _write_csv(pl.DataFrame(summary), folder / "monitoring.csv")


def _quarantine(folder: Path) -> list[dict[str, object]]:
    rows = pl.DataFrame(
        {
            "line": [17, 230, 231],
            "rule": "delta_mm is NaN",
            "sensor_id": ["SP1", "AP2", "AP2"],
            "repeat": [0, 1, 1],
            "sample": [15, 227, 228],
            "delta_mm": [None, None, None],
        }
    )
    _write_csv(rows, folder / "quarantine" / "poses__nan.csv")
    outside = pl.DataFrame(
        {
            "line": [42],
            "rule": "time outside every stage",
            "sensor_id": ["HP1"],
            "time": [99999.0],
            "delta_mm": [1.9],
        }
    )
    _write_csv(outside, folder / "quarantine" / "distances__outside_stages.csv")
    return [
        {
            "table": "calibration/poses.csv",
            "rule": "delta_mm is NaN",
            "rows": 3,
            "file": "quarantine/poses__nan.csv",
        },
        {
            "table": "monitoring/distances.csv",
            "rule": "time outside every stage",
            "rows": 1,
            "file": "quarantine/distances__outside_stages.csv",
        },
    ]


def _run_json(
    folder: Path,
    *,
    dataset_id: str,
    frame: str,
    sensors: dict[str, dict[str, object]],
    quarantine: list[dict[str, object]],
    warnings: list[str],
    settings: dict[str, object],
    exit_code: int,
) -> None:
    run = {
        "schema_version": 1,
        "dataset": {
            "id": dataset_id,
            "path": f"/data/{dataset_id}",
            "content_hash": "sha256:" + "3f9a" * 16,
            "files": {"sensors.csv": "ab12" * 16, "calibration/poses.csv": "cd34" * 16},
        },
        "software": {
            "name": "microdisp",
            "version": "0.1.0",
            "python": "3.12.3",
            "numpy": "2.5.5",
            "scipy": "1.18.0",
        },
        "started_at": "2026-12-01T02:00:00Z",
        "finished_at": "2026-12-01T02:03:41Z",
        "settings": settings,
        "frame": frame,
        "sensors": sensors,
        "quarantine": quarantine,
        "warnings": warnings,
        "timings_s": {"ingest": 0.4, "calibrate": 12.1, "report": 3.0},
        "exit_code": exit_code,
    }
    (folder / "run.json").write_text(json.dumps(run, indent=2), encoding="utf-8")


def write_full_results(folder: Path, names: Names = Names(), seed: int = 7) -> Path:
    """Write the complete results folder of a six-sensor tailplane run into ``folder``."""
    rng = np.random.default_rng(seed)
    (folder / "details").mkdir(parents=True, exist_ok=True)
    ok = list(SENSORS)
    positioners = dict(zip(ok, names.positioners, strict=True))
    epsilon_um = _calibration_tables(
        rng, folder, {s: positioners[s] for s in ok}, ("cpcs", "wcs"), N_REPEATS
    )
    _accuracy_tables(rng, folder, ok)
    _repeatability_table(folder, "wcs")
    registration_rms_um = _registration_table(rng, folder, ok)
    _monitoring_tables(rng, folder, ok, positioners, names.stages)
    sensors: dict[str, dict[str, object]] = {
        sensor: {
            "status": "ok",
            "message": "",
            "positioner": positioners[sensor],
            "accuracy_source": "holdout" if sensor == HOLDOUT_SENSOR else "validation",
            "epsilon_um": epsilon_um[sensor],
            "registration_rms_um": registration_rms_um[sensor],
            "warnings": [],
        }
        for sensor in ok
    }
    for sensor, (positioner, _message) in FAILED.items():
        sensors[sensor] = {
            "status": "failed",
            "message": names.failed_message,
            "positioner": positioner,
        }
    settings: dict[str, object] = {
        "bins": BINS,
        "epsilon_mm": None,
        "pivot_mm": [0.0, 0.0, 0.0],
        "baseline_stage": None,
        "settled_fraction": 0.25,
        "tolerance_um": 76.0,
        "holdout_folds": 5,
        "tracker_mpe_um": [15.0, 6.0],
        "working_range_m": 7.0,
    }
    _run_json(
        folder,
        dataset_id="tailplane-2026-12-01",
        frame="wcs",
        sensors=sensors,
        quarantine=_quarantine(folder),
        warnings=[names.warning],
        settings=settings,
        exit_code=2,
    )
    return folder


def write_minimal_results(folder: Path, seed: int = 3) -> Path:
    """Write a CPCS-only, single-run, no-monitoring, no-accuracy results folder."""
    rng = np.random.default_rng(seed)
    (folder / "details").mkdir(parents=True, exist_ok=True)
    sensors = {"S1": "bench", "S2": "bench"}
    epsilon_um = _calibration_tables(rng, folder, sensors, ("cpcs",), 1)
    empty = {
        "accuracy.csv": "sensor_id,method,n,min_um,q1_um,median_um,q3_um,max_um,rms_um",
        "repeatability.csv": "sensor_id,method,n_repeats,o_x_mm,o_y_mm,o_z_mm,t_x,t_y,t_z,"
        "sd_o_x_um,sd_o_y_um,sd_o_z_um,sd_t_deg",
        "monitoring.csv": "sensor_id,positioner,stage,d_min_um,d_max_um,dx_um,dy_um,dz_um",
    }
    for name, header in empty.items():
        (folder / name).write_text(header + "\n", encoding="utf-8")
    pl.DataFrame(
        schema={
            "sensor_id": pl.String,
            "method": pl.String,
            "source": pl.String,
            "error_um": pl.Float64,
        }
    ).write_parquet(folder / "details" / "accuracy_errors.parquet")
    run_sensors: dict[str, dict[str, object]] = {
        s: {
            "status": "ok",
            "message": "",
            "positioner": p,
            "accuracy_source": None,
            "epsilon_um": epsilon_um[s],
            "registration_rms_um": None,
            "warnings": [],
        }
        for s, p in sensors.items()
    }
    settings: dict[str, object] = {
        "bins": BINS,
        "epsilon_mm": None,
        "pivot_mm": [0.0, 0.0, 12.5],
        "baseline_stage": None,
        "settled_fraction": 0.25,
        "tolerance_um": 76.0,
        "holdout_folds": 5,
        "tracker_mpe_um": [15.0, 6.0],
    }
    _run_json(
        folder,
        dataset_id="bench-minimal",
        frame="cpcs",
        sensors=run_sensors,
        quarantine=[],
        warnings=[],
        settings=settings,
        exit_code=0,
    )
    return folder


@pytest.fixture(scope="session")
def full_results(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A complete results folder (not yet rendered)."""
    return write_full_results(tmp_path_factory.mktemp("full") / "tailplane-2026-12-01")


@pytest.fixture(scope="session")
def minimal_results(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A minimal results folder (not yet rendered)."""
    return write_minimal_results(tmp_path_factory.mktemp("minimal") / "bench-minimal")


@pytest.fixture(scope="session")
def run_results(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real run of tests/data/broken/valid (two sensors, all three methods, registration,
    uncertainty), without a report."""
    from pipelines.cli import main

    out = tmp_path_factory.mktemp("run")
    valid = Path(__file__).parents[1] / "data" / "broken" / "valid"
    assert main(["run", str(valid), "--out", str(out), "--no-prefect", "--no-report"]) == 0
    return next(p for p in out.iterdir() if p.is_dir())


@pytest.fixture(scope="session")
def full_report(full_results: Path) -> ReportPaths:
    """The full folder rendered once per session (HTML + PDF)."""
    return render_report(full_results)


@pytest.fixture(scope="session")
def minimal_report(minimal_results: Path) -> ReportPaths:
    """The minimal folder rendered once per session (HTML + PDF)."""
    return render_report(minimal_results)


@pytest.fixture
def results_copy(tmp_path: Path) -> Iterator[Callable[[Path], Path]]:
    """Copy a results folder into a fresh temporary folder (for tests that change files)."""

    def copy(source: Path) -> Path:
        target = tmp_path / source.name
        shutil.copytree(source, target)
        return target

    yield copy


@pytest.fixture
def hostile_results(tmp_path: Path) -> Path:
    """A full folder whose free-text fields carry markup and ampersands."""
    names = Names(
        stages=(
            "Prewrite",
            "<script>alert('stage')</script>",
            "Actuator & hinge",
            "Hinge",
            "Lower panel",
            "Upper panel",
        ),
        positioners=("<script>alert(1)</script>", "AP & 1", "AP 2", "HP 1", "HP 2", "SP <b>2</b>"),
        failed_message="probe <img src=x onerror=alert(2)> & cable fault",
        warning="<script>document.title='pwned'</script> & more",
    )
    return write_full_results(tmp_path / "hostile", names)


# --- headless Chromium -------------------------------------------------------------------------

CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)
BROWSER_TIMEOUT_S = 60.0


class Chromium:
    """Debian's chromium, headless, every call bounded by a timeout."""

    def __init__(self, executable: str, scratch: Path) -> None:
        self.executable = executable
        self.scratch = scratch

    def _profile(self) -> str:
        return tempfile.mkdtemp(dir=self.scratch, prefix="profile-")

    def _run(self, *arguments: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [self.executable, *CHROMIUM_FLAGS, f"--user-data-dir={self._profile()}", *arguments],
            capture_output=True,
            text=True,
            timeout=BROWSER_TIMEOUT_S,
            check=False,
        )

    def screenshot(self, url: str, png: Path) -> subprocess.CompletedProcess[str]:
        """Screenshot ``url`` at 1280 × 2000 px into ``png``."""
        return self._run(f"--screenshot={png}", "--window-size=1280,2000", url)

    def dump_dom(self, url: str) -> str:
        """The DOM after parsing, serialised."""
        return self._run("--dump-dom", url).stdout

    def console_errors(self, url: str) -> list[str]:
        """Console errors, uncaught exceptions and failed loads, via the DevTools protocol.

        Falls back to scanning ``--enable-logging=stderr`` for console lines (every line counts
        as an error: the report contains no script that could log) when no websocket client is
        installed.
        """
        try:
            from websockets.sync.client import connect
        except ImportError:  # pragma: no cover - websockets comes with prefect
            result = self._run("--enable-logging=stderr", "--v=0", "--dump-dom", url)
            return [line for line in result.stderr.splitlines() if ":CONSOLE" in line]
        process = subprocess.Popen(
            [
                self.executable,
                *CHROMIUM_FLAGS,
                f"--user-data-dir={self._profile()}",
                "--remote-debugging-port=0",
                "about:blank",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            endpoint = self._devtools_endpoint(process)
            with connect(endpoint, max_size=None, open_timeout=BROWSER_TIMEOUT_S) as socket:
                return _collect_errors(socket, url)
        finally:
            process.kill()
            process.wait(timeout=BROWSER_TIMEOUT_S)

    @staticmethod
    def _devtools_endpoint(process: subprocess.Popen[str]) -> str:
        deadline = time.monotonic() + BROWSER_TIMEOUT_S
        assert process.stderr is not None
        while time.monotonic() < deadline:
            line = process.stderr.readline()
            if not line and process.poll() is not None:
                break
            match = re.search(r"DevTools listening on (ws://\S+)", line)
            if match:
                return match.group(1)
        raise RuntimeError("chromium did not print its DevTools endpoint")


def _collect_errors(socket: Any, url: str) -> list[str]:
    """Open ``url`` in a new target and gather error-level events until load + 1 s."""
    counter = iter(range(1, 10_000))
    session: str | None = None

    def send(method: str, params: dict[str, Any] | None = None) -> int:
        message: dict[str, Any] = {"id": next(counter), "method": method, "params": params or {}}
        if session is not None:
            message["sessionId"] = session
        socket.send(json.dumps(message))
        return int(message["id"])

    def reply(request: int, events: list[dict[str, Any]], deadline: float) -> dict[str, Any]:
        while time.monotonic() < deadline:
            message = json.loads(socket.recv(timeout=max(0.01, deadline - time.monotonic())))
            if message.get("id") == request:
                return dict(message.get("result", {}))
            events.append(message)
        raise TimeoutError(f"no DevTools reply to request {request}")

    events: list[dict[str, Any]] = []
    deadline = time.monotonic() + BROWSER_TIMEOUT_S
    target = reply(send("Target.createTarget", {"url": "about:blank"}), events, deadline)
    attached = reply(
        send("Target.attachToTarget", {"targetId": target["targetId"], "flatten": True}),
        events,
        deadline,
    )
    session = str(attached["sessionId"])
    for method in ("Runtime.enable", "Log.enable", "Page.enable"):
        reply(send(method), events, deadline)
    reply(send("Page.navigate", {"url": url}), events, deadline)
    loaded_at: float | None = None
    while time.monotonic() < deadline:
        if loaded_at is not None and time.monotonic() > loaded_at + 1.0:
            break
        try:
            message = json.loads(socket.recv(timeout=0.2))
        except TimeoutError:
            continue
        events.append(message)
        if message.get("method") == "Page.loadEventFired":
            loaded_at = time.monotonic()
    if loaded_at is None:
        raise TimeoutError(f"page never finished loading: {url}")
    errors = []
    for event in events:
        kind, params = event.get("method"), event.get("params", {})
        if kind == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
            errors.append("console: " + json.dumps(params.get("args")))
        elif kind == "Runtime.exceptionThrown":
            errors.append("exception: " + json.dumps(params.get("exceptionDetails")))
        elif kind == "Log.entryAdded" and params.get("entry", {}).get("level") == "error":
            errors.append("log: " + json.dumps(params.get("entry")))
    return errors


@pytest.fixture(scope="session")
def chromium(tmp_path_factory: pytest.TempPathFactory) -> Chromium:
    """Headless Chromium; skipped when absent, unless CI is set (then the test must run)."""
    executable = shutil.which("chromium") or shutil.which("chromium-browser")
    if executable is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is required under CI (apt install chromium)")
        pytest.skip("chromium is not installed")
    return Chromium(executable, tmp_path_factory.mktemp("chromium"))
