"""Plan requests and plan folders (docs/planning.md): the only code that reads or writes them.

A request folder is a dataset folder without the logs: dataset.toml (with [hexapod] travel_mm,
tilt_deg and a [plan] table, docs/dataset.md), sensors.csv with the nominal o_*/t_* columns, and
calibration/plane.csv or plane_points.csv. `--nominal RESULTS_DIR/calibration.csv` replaces the
nominal O/t by an earlier calibration (the mean over its repeats, weighted method, CPCS frame).

A plan folder holds poses.csv, validation_poses.csv, plan.gcs, plan.json and plan.html.
"""

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
from numpy.typing import NDArray

from pipelines.errors import InputError
from pipelines.iotools.dataset import _read_planes, _Reader, _required, _sensor_specs
from pipelines.iotools.files import MANIFEST, resolve_input_files
from pipelines.iotools.manifest import parse_manifest
from pipelines.iotools.results import read_table, write_json, write_table
from pipelines.planning.checks import check_plan_request, excluded_sensors
from pipelines.planning.design import PlanSettings, SensorNominal
from pipelines.planning.gcs import gcs_script
from pipelines.planning.information import NoiseModel
from pipelines.planning.limits import (
    DEFAULT_DIRECTION_ERROR_DEG,
    DEFAULT_MARGIN_MM,
    DEFAULT_MAX_TILT_DEG,
    DEFAULT_ORIGIN_ERROR_MM,
    DEFAULT_TILT_LIMITS_DEG,
    DEFAULT_TRAVEL_MM,
    PlanLimits,
)
from pipelines.planning.request import Plan, PlanRequest

POSES_FILE = "poses.csv"
VALIDATION_FILE = "validation_poses.csv"
GCS_FILE = "plan.gcs"
JSON_FILE = "plan.json"
HTML_FILE = "plan.html"
PLAN_SCHEMA_VERSION = 1
DEFAULT_POSES = 525  # as many as the paper's grid
DEFAULT_REPEATS = 1
#: O error the plan stays robust to when the nominal comes from an earlier calibration [mm].
CALIBRATED_ORIGIN_ERROR_MM = 0.1
POSE_COLUMNS = ("alpha_deg", "beta_deg", "gamma_deg", "l_mm", "m_mm", "n_mm")

#: [plan] keys of dataset.toml: name → (type, default). Documented in docs/dataset.md.
PLAN_KEYS: dict[str, tuple[type, Any]] = {
    "poses": (int, DEFAULT_POSES),
    "repeats": (int, DEFAULT_REPEATS),
    "max_tilt_deg": (float, DEFAULT_MAX_TILT_DEG),
    "seed": (int, 0),
    "spread_fraction": (float, 0.2),
    "margin_mm": (float, DEFAULT_MARGIN_MM),
    "origin_error_mm": (float, DEFAULT_ORIGIN_ERROR_MM),
    "direction_error_deg": (float, DEFAULT_DIRECTION_ERROR_DEG),
    "reading_sigma_um": (float, 2.0),
    "validation_poses": (int, 8),
}


def _fail(message: str) -> InputError:
    return InputError(message, file=MANIFEST)


def _triple(
    section: dict[str, Any], key: str, default: tuple[float, float, float]
) -> tuple[tuple[float, float, float], bool]:
    if key not in section:
        return default, False
    value = section[key]
    if (
        not isinstance(value, list)
        or len(value) != 3
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        or not all(math.isfinite(v) and v > 0 for v in value)
    ):
        raise _fail(f"[hexapod] {key} must be 3 positive numbers, got {value!r}")
    return (float(value[0]), float(value[1]), float(value[2])), True


def _plan_value(section: dict[str, Any], key: str) -> tuple[Any, bool]:
    kind, default = PLAN_KEYS[key]
    if key not in section:
        return default, False
    value = section[key]
    if kind is int:
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise _fail(f"[plan] {key} must be an integer ≥ 0, got {value!r}")
        return value, True
    if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
        raise _fail(f"[plan] {key} must be a number, got {value!r}")
    return float(value), True


@dataclass(frozen=True)
class RequestOverrides:
    """Command-line settings that win over dataset.toml's [plan] table (None = not given)."""

    poses: int | None = None
    repeats: int | None = None
    max_tilt_deg: float | None = None
    seed: int | None = None
    nominal_csv: Path | None = None


def read_nominal_calibration(
    path: Path,
) -> dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """Mean O and unit t per sensor of a calibration.csv (weighted, CPCS; else any method)."""
    if not path.is_file():
        raise InputError("nominal calibration not found", file=str(path))
    frame = read_table(path)
    needed = {"sensor_id", "method", "frame", "o_x_mm", "o_y_mm", "o_z_mm", "t_x", "t_y", "t_z"}
    missing = sorted(needed - set(frame.columns))
    if missing:
        raise InputError(f"not a calibration.csv: columns {missing} are missing", file=str(path))
    frame = frame.filter(pl.col("frame") == "cpcs")
    if frame.is_empty():
        raise InputError("holds no CPCS rows (frame = cpcs): nothing to plan from", file=str(path))
    weighted = frame.filter(pl.col("method") == "weighted")
    frame = weighted if not weighted.is_empty() else frame
    means = frame.group_by("sensor_id", maintain_order=True).agg(
        pl.col(c).mean() for c in ("o_x_mm", "o_y_mm", "o_z_mm", "t_x", "t_y", "t_z")
    )
    out: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
    for row in means.iter_rows(named=True):
        origin = np.array([row["o_x_mm"], row["o_y_mm"], row["o_z_mm"]], dtype=np.float64)
        t = np.array([row["t_x"], row["t_y"], row["t_z"]], dtype=np.float64)
        out[str(row["sensor_id"])] = (origin, t / np.linalg.norm(t))
    return out


def read_plan_request(
    path: str | Path, overrides: RequestOverrides | None = None
) -> tuple[PlanRequest, list[str]]:
    """Read a request folder (module docstring) → (PlanRequest, warnings).

    Raises
    ------
    InputError
        Missing or malformed files or settings (the message names the file), or a sensor
        without a nominal O/t.
    """
    root = Path(path)
    if not root.is_dir():
        raise InputError(f"request folder not found: {root}")
    given = overrides or RequestOverrides()
    reader = _Reader(resolve_input_files(root))
    if not reader.has(MANIFEST):
        raise InputError("required file is missing (the manifest)", file=MANIFEST)
    data = reader.read(MANIFEST)
    manifest, warnings = parse_manifest(data)
    document = tomllib.loads(data.decode("utf-8-sig"))
    hexapod = document.get("hexapod", {})
    plan_section = document.get("plan", {})
    if not isinstance(plan_section, dict):
        raise _fail(f"[plan] must be a table, got {plan_section!r}")
    defaults: list[str] = []
    travel, had = _triple(hexapod, "travel_mm", DEFAULT_TRAVEL_MM)
    if not had:
        defaults.append(f"[hexapod] travel_mm = {list(DEFAULT_TRAVEL_MM)}")
    tilt_limits, had = _triple(hexapod, "tilt_deg", DEFAULT_TILT_LIMITS_DEG)
    if not had:
        defaults.append(f"[hexapod] tilt_deg = {list(DEFAULT_TILT_LIMITS_DEG)}")
    values: dict[str, Any] = {}
    for key in PLAN_KEYS:
        values[key], had = _plan_value(plan_section, key)
        if not had and key in ("poses", "repeats", "max_tilt_deg"):
            defaults.append(f"[plan] {key} = {values[key]}")
    for key, override in (
        ("poses", given.poses),
        ("repeats", given.repeats),
        ("max_tilt_deg", given.max_tilt_deg),
        ("seed", given.seed),
    ):
        if override is not None:
            values[key] = override
            defaults = [d for d in defaults if not d.startswith(f"[plan] {key} ")]
    if values["repeats"] < 1:
        raise _fail(f"[plan] repeats must be ≥ 1, got {values['repeats']}")

    sensors_table = _required(reader, "sensors", "the sensor registry")
    warnings.extend(sensors_table.warnings)
    specs = _sensor_specs(sensors_table.frame)
    quarantine: list[Any] = list(sensors_table.quarantine)
    planes, _, plane_errors, _ = _read_planes(
        reader, specs, sensors_table.raw_ids, quarantine, warnings
    )
    for rows in quarantine:
        warnings.append(f"{rows.table}: {rows.count} rows excluded ({rows.rule})")
    excluded = excluded_sensors(  # planning.checks refuses them by name, with the row's rule
        [
            (q.rule, *row)
            for q in quarantine
            if q.table == "sensors.csv"
            for row in q.rows.select("sensor_id", "line").iter_rows()
        ]
    )

    nominal_source = "sensors.csv"
    calibrated: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
    if given.nominal_csv is not None:
        calibrated = read_nominal_calibration(given.nominal_csv)
        nominal_source = str(given.nominal_csv)
        if "origin_error_mm" not in plan_section:
            values["origin_error_mm"] = CALIBRATED_ORIGIN_ERROR_MM
    nominals = []
    for sensor_id, spec in specs.items():
        if sensor_id in plane_errors:
            raise InputError(plane_errors[sensor_id], file="calibration/plane.csv")
        plane = planes.get(sensor_id, planes.get(None))
        if plane is None:
            raise InputError(
                f"no calibration plane for sensor {sensor_id}", file="calibration/plane.csv"
            )
        if sensor_id in calibrated:
            origin, direction = calibrated[sensor_id]
        elif spec.nominal_origin_mm is not None and spec.nominal_direction is not None:
            origin, direction = spec.nominal_origin_mm, spec.nominal_direction
            if calibrated:
                warnings.append(
                    f"sensor {sensor_id}: not in {nominal_source}, nominal from sensors.csv"
                )
        else:
            raise InputError(
                f"sensor {sensor_id} has no nominal o_x_mm … t_z: give them in sensors.csv "
                "or plan with --nominal RESULTS_DIR/calibration.csv",
                file="sensors.csv",
                line=spec.line,
            )
        nominals.append(SensorNominal(sensor_id, origin, direction, plane, spec.range_mm))
    if not nominals and not excluded:
        raise InputError("lists no sensors", file="sensors.csv")
    check_plan_request(  # every refused sensor named, options bounded (planning.checks)
        nominals,
        excluded,
        values["margin_mm"],
        travel,
        values["poses"],
        values["repeats"],
        nominal_source,
    )

    limits = PlanLimits(
        max_tilt_deg=values["max_tilt_deg"],
        tilt_limits_deg=tilt_limits,
        travel_mm=travel,
        range_mm=nominals[0].range_mm,
        margin_mm=values["margin_mm"],
        origin_error_mm=values["origin_error_mm"],
        direction_error_deg=values["direction_error_deg"],
    )
    settings = PlanSettings(
        n_poses=values["poses"],
        spread_fraction=values["spread_fraction"],
        seed=values["seed"],
        noise=NoiseModel(reading_sigma_um=values["reading_sigma_um"]),
        n_validation_poses=values["validation_poses"],
    )
    request = PlanRequest(
        dataset_id=manifest.dataset_id,
        sensors=tuple(nominals),
        limits=limits,
        settings=settings,
        pivot_mm=np.asarray(manifest.pivot_mm, dtype=np.float64),
        repeats=values["repeats"],
        nominal_source=nominal_source,
        defaults_used=tuple(defaults),
    )
    return request, warnings


def _precision(p: Any) -> dict[str, Any]:
    figures: dict[str, Any] = p.as_dict()
    return figures


def plan_json(plan: Plan, software: dict[str, Any], gcs_macros: dict[str, str]) -> dict[str, Any]:
    """The plan.json document (docs/dataset.md, "Plan folder")."""
    request = plan.request
    limits = request.limits
    settings = request.settings
    sensors: dict[str, Any] = {}
    for nominal in request.sensors:
        sid = nominal.sensor_id
        sp = plan.sensors[sid]
        entry: dict[str, Any] = {
            "range_mm": list(nominal.range_mm),
            "nominal": {
                "origin_cpcs_mm": nominal.origin_mm.tolist(),
                "direction_cpcs": nominal.direction.tolist(),
            },
            "plan": _precision(sp.precision),
            "paper_grid": _precision(sp.grid_precision),
            "worst_nominal": _precision(sp.worst_precision),
            "expected_delta_mm": [
                float(sp.expected_delta_mm.min()),
                float(sp.expected_delta_mm.max()),
            ],
            "distinct_poses": int(np.unique(sp.poses, axis=0).shape[0]),
            "spread_poses": int(sp.spread.sum()),
            "about_spot_fraction": float(np.mean(sp.about_spot)),
            "move_length_mm": sp.move_length_mm,
            "exchanges": sp.exchanges,
            "gcs_macro": gcs_macros[sid],
        }
        if sid in plan.validation:
            v = plan.validation[sid]
            entry["validation"] = {
                "poses": int(v.poses.shape[0]),
                "readings_per_pose": v.readings_per_pose,
                **v.detectable.as_dict(),
            }
        if sid in plan.cap_curves:
            curve = plan.cap_curves[sid]
            entry["tilt_cap_curve"] = {
                "max_tilt_deg": list(curve.caps_deg),
                "sd_o_x_um": [float(p.sd_origin_um[0]) for p in curve.precision],
                "sd_o_y_um": [float(p.sd_origin_um[1]) for p in curve.precision],
                "sd_o_z_um": [float(p.sd_origin_um[2]) for p in curve.precision],
                "sd_o_across_um": [p.sd_across_um for p in curve.precision],
                "sd_t_deg": [p.sd_direction_deg for p in curve.precision],
            }
        sensors[sid] = entry
    return {
        "schema_version": PLAN_SCHEMA_VERSION,
        "kind": "microdisp plan",
        "request": {"dataset_id": request.dataset_id, "nominal_source": request.nominal_source},
        "software": software,
        "settings": {
            "poses": settings.n_poses,
            "repeats": request.repeats,
            "max_tilt_deg": limits.max_tilt_deg,
            "seed": settings.seed,
            "spread_fraction": settings.spread_fraction,
            "margin_mm": limits.margin_mm,
            "origin_error_mm": limits.origin_error_mm,
            "direction_error_deg": limits.direction_error_deg,
            "pivot_mm": request.pivot_mm.tolist(),
            "travel_mm": list(limits.travel_mm),
            "tilt_deg": list(limits.tilt_limits_deg),
            "noise": {
                "reading_sigma_um": settings.noise.reading_sigma_um,
                "translation_sigma_um": settings.noise.translation_sigma_um,
                "rotation_sigma_urad": settings.noise.rotation_sigma_urad,
            },
            "validation_poses": settings.n_validation_poses,
            "validation_readings_per_pose": settings.validation_readings_per_pose,
            "defaults_used": list(request.defaults_used),
        },
        "gcs": {
            "file": GCS_FILE,
            "mapping": "U = alpha_deg, V = beta_deg, W = gamma_deg, X = l_mm, Y = m_mm, "
            "Z = n_mm; SPI R S T = [hexapod] pivot_mm; R = Rx(U) Ry(V) Rz(W) about the pivot",
            "macros": gcs_macros,
            "run": "MAC START <macro> once per repeat; the DAQ logs each pose's reading",
        },
        "sensors": sensors,
    }


def poses_frame(plan: Plan) -> pl.DataFrame:
    """poses.csv: calibration/poses.csv's columns without delta_mm, plus expected_delta_mm."""
    frames = []
    for sid, sp in plan.sensors.items():
        n = sp.poses.shape[0]
        r = plan.request.repeats
        tiled = np.tile(sp.poses, (r, 1))
        columns: dict[str, Any] = {
            "sensor_id": [sid] * (n * r),
            "repeat": np.repeat(np.arange(r, dtype=np.int64), n),
            "sample": np.tile(np.arange(n, dtype=np.int64), r),
        }
        for k, name in enumerate(POSE_COLUMNS):
            columns[name] = tiled[:, k]
        columns["expected_delta_mm"] = np.tile(sp.expected_delta_mm, r)
        frames.append(pl.DataFrame(columns))
    return pl.concat(frames)


def validation_frame(plan: Plan) -> pl.DataFrame:
    """validation_poses.csv: sensor_id, pose_id, the pose, expected_delta_mm, readings."""
    frames = []
    for sid, v in plan.validation.items():
        k = v.poses.shape[0]
        columns: dict[str, Any] = {
            "sensor_id": [sid] * k,
            "pose_id": np.arange(k, dtype=np.int64),
        }
        for j, name in enumerate(POSE_COLUMNS):
            columns[name] = v.poses[:, j]
        columns["expected_delta_mm"] = v.expected_delta_mm
        columns["readings"] = np.full(k, v.readings_per_pose, dtype=np.int64)
        frames.append(pl.DataFrame(columns))
    if not frames:
        return pl.DataFrame(
            schema={
                "sensor_id": pl.String,
                "pose_id": pl.Int64,
                **{c: pl.Float64 for c in POSE_COLUMNS},
            }
        )
    return pl.concat(frames)


def write_plan(plan: Plan, out_dir: str | Path, software: dict[str, Any]) -> dict[str, Any]:
    """Write poses.csv, validation_poses.csv, plan.gcs and plan.json; return plan.json's content."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_table(poses_frame(plan), out / POSES_FILE)
    write_table(validation_frame(plan), out / VALIDATION_FILE)
    text, macros = gcs_script(
        {sid: sp.poses for sid, sp in plan.sensors.items()}, plan.request.pivot_mm
    )
    temporary = out / f".{GCS_FILE}.tmp"
    temporary.write_text(text, encoding="ascii")
    temporary.replace(out / GCS_FILE)
    document = plan_json(plan, software, macros)
    write_json(document, out / JSON_FILE)
    return document


@dataclass(frozen=True)
class PlanFolder:
    """A plan folder read back (for `simulate --plan`).

    Attributes
    ----------
    root : Path
    document : dict
        plan.json.
    pivot_mm : tuple of float
    poses : dict of str to array, shape (repeats, n, 6)
    validation_poses : dict of str to array, shape (v, 6)
    validation_readings : dict of str to int
    """

    root: Path
    document: dict[str, Any]
    pivot_mm: tuple[float, float, float]
    poses: dict[str, NDArray[np.float64]]
    validation_poses: dict[str, NDArray[np.float64]]
    validation_readings: dict[str, int]


def read_plan(path: str | Path) -> PlanFolder:
    """Read a plan folder written by write_plan."""
    from pipelines.iotools.results import read_run_json

    root = Path(path)
    if not (root / JSON_FILE).is_file() or not (root / POSES_FILE).is_file():
        raise InputError(f"not a plan folder: {JSON_FILE} or {POSES_FILE} is missing in {root}")
    document = read_run_json(root / JSON_FILE, required=True)
    if document.get("kind") != "microdisp plan":
        raise InputError("not a microdisp plan", file=JSON_FILE)
    pivot = tuple(float(v) for v in document["settings"]["pivot_mm"])
    frame = read_table(root / POSES_FILE).sort(["sensor_id", "repeat", "sample"])
    poses: dict[str, NDArray[np.float64]] = {}
    for (sid,), group in frame.group_by(["sensor_id"], maintain_order=True):
        repeats = group["repeat"].n_unique()
        values = group.select(POSE_COLUMNS).to_numpy().astype(np.float64)
        poses[str(sid)] = values.reshape(repeats, -1, 6)
    validation: dict[str, NDArray[np.float64]] = {}
    readings: dict[str, int] = {}
    if (root / VALIDATION_FILE).is_file():
        vframe = read_table(root / VALIDATION_FILE)
        if vframe.height:
            vframe = vframe.sort(["sensor_id", "pose_id"])
            for (sid,), group in vframe.group_by(["sensor_id"], maintain_order=True):
                validation[str(sid)] = group.select(POSE_COLUMNS).to_numpy().astype(np.float64)
                readings[str(sid)] = int(group["readings"][0])
    return PlanFolder(root, document, (pivot[0], pivot[1], pivot[2]), poses, validation, readings)
