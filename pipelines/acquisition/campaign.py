"""The automated in-situ calibration in two stages (``microdisp calibrate``, the paper's Fig. 5).

    stage 1: plan from the request (CAD nominal, robust to the CAD tolerance of [plan])
             → acquire (hexapod + DAQ) → run
    stage 2: plan with --nominal = stage 1's calibration.csv (robust to 3 × its stated u)
             → acquire → run
    report:  OUT/calibrate.json and a table: per stage and sensor the result of the run's
             recommended method for that sensor (calibration.csv ``recommended``; the plan's
             ``recommended_method`` where the column is absent), CPCS, mean over repeats, its
             stated u and the plan's prediction;
             against the twin's truth too when the request has one (<request>.truth.json).

Layout of OUT: ``stage1/plan``, ``stage1/dataset``, ``stage1/results/<id>``, the same for
``stage2``, and ``calibrate.json``. Rerunning the command resumes: a finished plan is reused, an
acquisition resumes from its journal, a finished run is not redone.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipelines.acquisition.daq import Daq
from pipelines.acquisition.hexapod import AcquisitionError, Hexapod
from pipelines.acquisition.loop import AcquireSettings, acquire
from pipelines.planning.request import RECOMMENDED_METHOD

SUMMARY_FILE = "calibrate.json"
UM_PER_MM = 1000.0


@dataclass(frozen=True)
class StageOptions:
    """What both stages share: poses per run, tilt cap, seed (None = the request's)."""

    poses: int | None = None
    max_tilt_deg: float | None = None
    seed: int | None = None


def _plan(request_dir: Path, out: Path, options: StageOptions, nominal: Path | None) -> None:
    from pipelines.iotools.plans import (
        HTML_FILE,
        JSON_FILE,
        RequestOverrides,
        read_plan_request,
        write_plan,
    )
    from pipelines.planning.request import make_plan
    from pipelines.reporting.plan_page import render_plan_html

    if (out / JSON_FILE).is_file():
        return
    request, _ = read_plan_request(
        request_dir,
        RequestOverrides(
            poses=options.poses,
            max_tilt_deg=options.max_tilt_deg,
            seed=options.seed,
            nominal_csv=nominal,
        ),
    )
    plan = make_plan(request, cap_curve=False)
    document = write_plan(plan, out, {"name": "microdisp calibrate"}, request_folder=request_dir)
    (out / HTML_FILE).write_text(render_plan_html(document), encoding="utf-8")


def _run(dataset: Path, results: Path) -> Path:
    from pipelines.run import run_dataset

    done = [p.parent for p in results.glob("*/calibration.csv")]
    if done:
        return done[0]
    outcome = run_dataset(dataset, results)
    if outcome.results_dir is None or outcome.exit_code == 1:
        raise AcquisitionError(f"the run of {dataset} failed: {outcome.message}")
    return outcome.results_dir


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(
        np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))
    )


def stage_summary(
    results_dir: Path, plan_dir: Path, truth: dict[str, Any] | None
) -> dict[str, Any]:
    """Per sensor: the recommended method's mean O, t, u, the predicted SD, and the error
    against the truth (across the true beam [µm], angle of t [°]) when it is known.

    The method is the run's recommendation for the sensor (calibration.csv ``recommended``);
    a calibration.csv without that column falls back to the plan's ``recommended_method``."""
    import polars as pl

    frame = pl.read_csv(results_dir / "calibration.csv").filter(pl.col("frame") == "cpcs")
    if "recommended" in frame.columns:
        frame = frame.filter(pl.col("recommended"))
    else:
        frame = frame.filter(pl.col("method") == RECOMMENDED_METHOD)
    plan = json.loads((plan_dir / "plan.json").read_text(encoding="utf-8"))
    sensors: dict[str, Any] = {}
    for (sid, method), group in frame.group_by(["sensor_id", "method"], maintain_order=True):
        origin = group.select("o_x_mm", "o_y_mm", "o_z_mm").to_numpy().mean(axis=0)
        t = group.select("t_x", "t_y", "t_z").to_numpy().mean(axis=0)
        t = t / np.linalg.norm(t)
        entry: dict[str, Any] = {
            "method": str(method),
            "origin_cpcs_mm": origin.tolist(),
            "direction_cpcs": t.tolist(),
            "u_o_um": [
                float(group[c].to_numpy().mean()) for c in ("u_o_x_um", "u_o_y_um", "u_o_z_um")
            ],
            "u_t_deg": float(group["u_t_deg"].to_numpy().mean()),
            "predicted": plan["sensors"].get(str(sid), {}).get("plan"),
        }
        if truth is not None and str(sid) in truth.get("sensors", {}):
            true = truth["sensors"][str(sid)]
            o_true = np.asarray(true["origin_cpcs_mm"])
            t_true = np.asarray(true["direction_cpcs"])
            delta = origin - o_true
            across = delta - (delta @ t_true) * t_true
            entry["error_across_um"] = float(np.linalg.norm(across) * UM_PER_MM)
            entry["error_along_um"] = float(abs(delta @ t_true) * UM_PER_MM)
            entry["error_t_deg"] = _angle_deg(t, t_true)
        sensors[str(sid)] = entry
    return {"plan": str(plan_dir), "results": str(results_dir), "sensors": sensors}


def calibrate(
    request_dir: Path,
    out: Path,
    connect: Callable[[], tuple[Hexapod, Daq]],
    settings: AcquireSettings,
    options: StageOptions | None = None,
    say: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Both stages (module docstring); returns the calibrate.json document.

    ``connect`` opens the hexapod and the DAQ for a stage (they are closed after it).
    """
    from pipelines.simulation import truth_path

    options = options or StageOptions()
    truth_file = truth_path(request_dir)
    truth = json.loads(truth_file.read_text()) if truth_file.is_file() else None
    stages: list[dict[str, Any]] = []
    nominal: Path | None = None
    for stage in (1, 2):
        root = out / f"stage{stage}"
        say(f"stage {stage}: plan" + (f" from {nominal}" if nominal else " from the request"))
        _plan(request_dir, root / "plan", options, nominal)
        say(f"stage {stage}: acquire into {root / 'dataset'}")
        hexapod, daq = connect()
        try:
            acquire(root / "plan", request_dir, root / "dataset", hexapod, daq, settings)
        finally:
            daq.close()
            hexapod.close()
        say(f"stage {stage}: run")
        results = _run(root / "dataset", root / "results")
        stages.append({"stage": stage, **stage_summary(results, root / "plan", truth)})
        nominal = results / "calibration.csv"
    document = {
        "kind": "microdisp calibrate",
        "request": str(request_dir),
        "truth": str(truth_file) if truth is not None else None,
        "stages": stages,
    }
    (out / SUMMARY_FILE).write_text(json.dumps(document, indent=2), encoding="utf-8")
    return document
