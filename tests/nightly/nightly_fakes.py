"""Fake per-dataset pipeline for the nightly tests (fast; no calibration maths).

``fake_process`` has the signature of ``pipelines.flows.dataset.process_dataset``: it reads the
manifest and the nominal O/t of sensors.csv and writes a results folder whose calibrated
parameters are those nominal values plus a small deterministic repeat scatter. A manifest with
``[fake] fail = true`` makes it raise; ``[fake] exit_code = 2`` marks the last sensor failed;
``[fake] u_um = 2.0`` (and ``u_t_deg``) writes details/uncertainty_budget.csv with that u of
the mean for every sensor, method and frame (without it the results carry no u, like results
written before the uncertainty existed).

Importable as a module (``PYTHONPATH=tests/nightly``) so subprocess tests and the Prefect
flow-run subprocesses can load it by ``nightly_fakes:fake_process``.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPEAT_SCATTER_UM = (-1.0, 0.0, 1.0)  # O offsets of the three repeats along x [µm]
WCS_OFFSET_MM = (1000.0, 0.0, 0.0)  # the fake registration: a pure translation
CALLS_ENV = "NIGHTLY_FAKE_CALLS"  # file that receives one line per call
CRASH_AFTER_ENV = "NIGHTLY_FAKE_CRASH_AFTER"  # os._exit on the call after this many


@dataclass(frozen=True)
class FakeOutcome:
    dataset_id: str
    results_dir: Path | None
    exit_code: int
    content_hash: str | None
    sensor_status: dict[str, str] = field(default_factory=dict)
    message: str = ""


_calls = 0


def write_dataset(
    folder: Path,
    dataset_id: str,
    sensors: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]],
    *,
    fail: bool = False,
    exit_code: int = 0,
    u_um: float | None = None,
    u_t_deg: float = 0.01,
) -> Path:
    """Write a minimal dataset folder the fake pipeline understands."""
    (folder / "calibration").mkdir(parents=True, exist_ok=True)
    flags = (["fail = true"] if fail else []) + ([f"exit_code = {exit_code}"] if exit_code else [])
    flags += [f"u_um = {u_um!r}", f"u_t_deg = {u_t_deg!r}"] if u_um is not None else []
    fake = "\n[fake]\n" + "\n".join(flags) + "\n" if flags else ""
    (folder / "dataset.toml").write_text(f'[dataset]\nid = "{dataset_id}"\n{fake}')
    with (folder / "sensors.csv").open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(
            [
                "sensor_id",
                "positioner",
                "range_min_mm",
                "range_max_mm",
                "o_x_mm",
                "o_y_mm",
                "o_z_mm",
                "t_x",
                "t_y",
                "t_z",
            ]
        )
        for sid, (o, t) in sensors.items():
            writer.writerow([sid, "SP 1", 0.0, 4.0, *o, *t])
    (folder / "calibration" / "poses.csv").write_text(
        "sensor_id,sample,alpha_deg,beta_deg,gamma_deg,l_mm,m_mm,n_mm,delta_mm\n"
        + "".join(f"{sid},0,0,0,0,0,0,0,2.0\n" for sid in sensors)
    )
    (folder / "calibration" / "plane.csv").write_text("nx,ny,nz,d_mm\n0,0,1,-10\n")
    return folder


def fake_process(dataset_dir: Path, out_dir: Path, *, settings: Any = None) -> FakeOutcome:
    """Write a results folder for a fake dataset (atomically, replacing an old one)."""
    global _calls
    _calls += 1
    crash_after = os.environ.get(CRASH_AFTER_ENV)
    if crash_after is not None and _calls > int(crash_after):
        os._exit(3)  # simulated crash in the middle of a dataset
    calls_file = os.environ.get(CALLS_ENV)
    manifest = tomllib.loads((Path(dataset_dir) / "dataset.toml").read_text())
    dataset_id = manifest["dataset"]["id"]
    if calls_file:
        with open(calls_file, "a") as handle:
            handle.write(f"{dataset_id}\n")
    fake = manifest.get("fake", {})
    if fake.get("fail"):
        raise RuntimeError(f"fake pipeline failure for {dataset_id}")
    with (Path(dataset_dir) / "sensors.csv").open() as handle:
        sensors = list(csv.DictReader(handle))
    exit_code = int(fake.get("exit_code", 0))
    failed = {sensors[-1]["sensor_id"]} if exit_code == 2 else set()
    final = Path(out_dir) / dataset_id
    tmp = Path(out_dir) / f".{dataset_id}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    cal = [
        "sensor_id,repeat,method,frame,o_x_mm,o_y_mm,o_z_mm,t_x,t_y,t_z,"
        "residual_rms_um,n_samples,epsilon_um"
    ]
    rep = [
        "sensor_id,method,n_repeats,o_x_mm,o_y_mm,o_z_mm,t_x,t_y,t_z,"
        "sd_o_x_um,sd_o_y_um,sd_o_z_um,sd_t_deg"
    ]
    acc = ["sensor_id,method,n,min_um,q1_um,median_um,q3_um,max_um,rms_um"]
    budget = ["sensor_id,repeat,method,frame,source,u_o_x_um,u_o_y_um,u_o_z_um,u_t_deg,in_type_a"]
    status: dict[str, dict[str, str]] = {}
    for s in sensors:
        sid = s["sensor_id"]
        if sid in failed:
            status[sid] = {"status": "failed", "message": "fake: t is unobservable"}
            continue
        status[sid] = {"status": "ok", "message": ""}
        o = [float(s[k]) for k in ("o_x_mm", "o_y_mm", "o_z_mm")]
        t = [float(s[k]) for k in ("t_x", "t_y", "t_z")]
        for method in ("weighted", "unweighted"):
            for repeat, dx_um in enumerate(REPEAT_SCATTER_UM):
                for frame, shift in (("cpcs", (0.0, 0.0, 0.0)), ("wcs", WCS_OFFSET_MM)):
                    ox = o[0] + dx_um / 1000.0 + shift[0]
                    cal.append(
                        f"{sid},{repeat},{method},{frame},{ox!r},{o[1] + shift[1]!r},"
                        f"{o[2] + shift[2]!r},{t[0]!r},{t[1]!r},{t[2]!r},2.5,40,3.0"
                    )
            rep.append(
                f"{sid},{method},3,{o[0]!r},{o[1]!r},{o[2]!r},{t[0]!r},{t[1]!r},{t[2]!r},"
                "1.0,0.0,0.0,0.001"
            )
            acc.append(f"{sid},{method},40,-9.8,-2,0,2,14.1,5.5")
            if "u_um" in fake:
                u, u_t = float(fake["u_um"]), float(fake["u_t_deg"])
                for frame in ("cpcs", "wcs"):
                    budget.append(f"{sid},-1,{method},{frame},combined,{u},{u},{u},{u_t},false")
    (tmp / "calibration.csv").write_text("\n".join(cal) + "\n")
    (tmp / "repeatability.csv").write_text("\n".join(rep) + "\n")
    (tmp / "accuracy.csv").write_text("\n".join(acc) + "\n")
    if "u_um" in fake:
        (tmp / "details").mkdir()
        (tmp / "details" / "uncertainty_budget.csv").write_text("\n".join(budget) + "\n")
    run = {
        "schema_version": 1,
        "dataset": {"id": dataset_id, "content_hash": "sha256:fake"},
        "sensors": status,
        "exit_code": exit_code,
    }
    (tmp / "run.json").write_text(json.dumps(run))
    if final.exists():
        old = Path(out_dir) / f".{dataset_id}.old"
        os.replace(final, old)
        os.replace(tmp, final)
        shutil.rmtree(old)
    else:
        os.replace(tmp, final)
    return FakeOutcome(
        dataset_id, final, exit_code, None, {k: v["status"] for k, v in status.items()}
    )
