"""Plan requests and plan folders (docs/planning.md): the only code that reads or writes them.

A request folder is a dataset folder without the logs: dataset.toml (with [hexapod] travel_mm,
tilt_deg and a [plan] table, docs/dataset.md), sensors.csv with the nominal o_*/t_* columns, and
calibration/plane.csv or plane_points.csv. `--nominal RESULTS_DIR/calibration.csv` replaces the
nominal O/t by an earlier calibration (the mean over its repeats, weighted method, CPCS frame).

A plan folder holds poses.csv, validation_poses.csv, plan.gcs, plan.json and plan.html.
"""

import dataclasses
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
from pipelines.planning.criterion import (
    CRITERIA,
    DEFAULT_TARGET_SD_UM,
    DEFAULT_TARGET_T_DEG,
    DesignCriterion,
)
from pipelines.planning.design import PlanSettings, SensorNominal
from pipelines.planning.gcs import PIVOT_AXES, GcsSettings, check_gcs_settings, gcs_script
from pipelines.planning.hexapod import HexapodGeometry, check_geometry, h811_geometry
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
from pipelines.planning.request import (
    RECOMMENDED_METHOD,
    Plan,
    PlanRequest,
    sensor_limits,
    target_warnings,
)
from pipelines.settings import DEFAULT_CHARACTERISTIC_MAX_ORDER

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
CHECK_FILE = "plan_check.gcs"
#: [gcs] keys of dataset.toml: name → type (planning.gcs.GcsSettings), docs/dataset.md.
GCS_KEYS: dict[str, type] = {
    "settle_ms": int,
    "trigger": str,
    "trigger_line": int,
    "pulse_ms": int,
    "velocity": float,
    "macro_poses": int,
}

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
    "target_sd_um": (float, None),
    "target_t_deg": (float, None),
    "criterion": (str, "weakest"),
    "characteristic_order": (int, DEFAULT_CHARACTERISTIC_MAX_ORDER),
}
#: k of the error ball made from a nominal calibration's stated standard uncertainties.
NOMINAL_BALL_K = 3.0
#: Which method's rows of a nominal calibration.csv to plan from, first found wins: robust is
#: the one that stays unbiased on a non-linear probe (docs/planning.md).
NOMINAL_METHODS = ("robust", "weighted", "unweighted")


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
    if kind is str:
        if value not in CRITERIA:
            raise _fail(f"[plan] {key} must be one of {list(CRITERIA)}, got {value!r}")
        return value, True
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


@dataclass(frozen=True)
class NominalCalibration:
    """One sensor's nominal from an earlier calibration.csv (CPCS).

    Attributes
    ----------
    origin_mm, direction : arrays, shape (3,)
        Mean O [mm] and unit t over the repeats of ``method``.
    u_origin_mm : float
        √(u_x² + u_y² + u_z²) of O [mm]: the mean stated u, or the SD over repeats if larger;
        NaN when calibration.csv states none.
    u_direction_deg : float
        The same for t [°].
    method : str
    """

    origin_mm: NDArray[np.float64]
    direction: NDArray[np.float64]
    u_origin_mm: float
    u_direction_deg: float
    method: str

    def error_ball(self) -> tuple[float, float] | None:
        """(k·u_O [mm], k·u_t [°]) with k = NOMINAL_BALL_K, or None without stated u."""
        if not (math.isfinite(self.u_origin_mm) and math.isfinite(self.u_direction_deg)):
            return None
        return NOMINAL_BALL_K * self.u_origin_mm, NOMINAL_BALL_K * self.u_direction_deg


def _spread(values: NDArray[np.float64]) -> float:
    """RMS distance of the rows from their mean (0 for one row)."""
    return float(np.sqrt(np.mean(np.sum((values - values.mean(axis=0)) ** 2, axis=1))))


def read_nominal_calibration(path: Path) -> dict[str, NominalCalibration]:
    """Per sensor the mean O, t and their u of a calibration.csv (CPCS).

    Each sensor's nominal comes from the method whose stated u of O is smallest (its repeats'
    spread counted), ties and rows without u in NOMINAL_METHODS order: the best-known estimate,
    whose own uncertainty then sizes the plan's robustness ball."""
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
    rank = {method: index for index, method in enumerate(NOMINAL_METHODS)}
    out: dict[str, NominalCalibration] = {}
    for (sid,), rows in frame.group_by(["sensor_id"], maintain_order=True):
        candidates = [
            _nominal_of(group, str(method))
            for (method,), group in rows.group_by(["method"], maintain_order=True)
        ]
        out[str(sid)] = min(
            candidates,
            key=lambda c: (
                c.u_origin_mm if math.isfinite(c.u_origin_mm) else math.inf,
                rank.get(c.method, len(rank)),
            ),
        )
    return out


def _nominal_of(group: pl.DataFrame, method: str) -> NominalCalibration:
    """One sensor and method's mean O and t over its repeats, with their stated u."""
    origins = group.select("o_x_mm", "o_y_mm", "o_z_mm").to_numpy().astype(np.float64)
    ts = group.select("t_x", "t_y", "t_z").to_numpy().astype(np.float64)
    ts = ts / np.linalg.norm(ts, axis=1, keepdims=True)
    t = ts.mean(axis=0)
    u_o, u_t = math.nan, math.nan
    if {"u_o_x_um", "u_o_y_um", "u_o_z_um", "u_t_deg"} <= set(group.columns):
        u = group.select("u_o_x_um", "u_o_y_um", "u_o_z_um").to_numpy().astype(np.float64)
        u_o = max(float(np.sqrt(np.mean(np.sum(u**2, axis=1)))) / 1000.0, _spread(origins))
        spread_t = math.degrees(_spread(ts))
        u_t = max(float(np.sqrt(np.mean(group["u_t_deg"].to_numpy() ** 2))), spread_t)
    return NominalCalibration(origins.mean(axis=0), t / np.linalg.norm(t), u_o, u_t, method)


@dataclass
class _Sections:
    """dataset.toml's tables that a plan reads, and the defaults it used so far."""

    manifest: Any
    hexapod: dict[str, Any]
    plan: dict[str, Any]
    gcs: dict[str, Any]
    warnings: list[str]
    defaults: list[str]


def _read_sections(reader: _Reader) -> _Sections:
    if not reader.has(MANIFEST):
        raise InputError("required file is missing (the manifest)", file=MANIFEST)
    data = reader.read(MANIFEST)
    manifest, warnings = parse_manifest(data)
    document = tomllib.loads(data.decode("utf-8-sig"))
    tables = {}
    for name in ("hexapod", "plan", "gcs"):
        tables[name] = document.get(name, {})
        if not isinstance(tables[name], dict):
            raise _fail(f"[{name}] must be a table, got {tables[name]!r}")
    return _Sections(manifest, tables["hexapod"], tables["plan"], tables["gcs"], warnings, [])


def _hexapod_limits(
    sections: _Sections,
) -> tuple[tuple[float, float, float], tuple[float, float, float], str]:
    """[hexapod] travel_mm, tilt_deg (defaults recorded) and pivot_axes."""
    travel, had = _triple(sections.hexapod, "travel_mm", DEFAULT_TRAVEL_MM)
    if not had:
        sections.defaults.append(f"[hexapod] travel_mm = {list(DEFAULT_TRAVEL_MM)}")
    tilt_limits, had = _triple(sections.hexapod, "tilt_deg", DEFAULT_TILT_LIMITS_DEG)
    if not had:
        sections.defaults.append(f"[hexapod] tilt_deg = {list(DEFAULT_TILT_LIMITS_DEG)}")
    pivot_axes = sections.hexapod.get("pivot_axes", "RST")
    if pivot_axes not in PIVOT_AXES:
        raise _fail(f'[hexapod] pivot_axes must be "RST" or "XYZ", got {pivot_axes!r}')
    return travel, tilt_limits, str(pivot_axes)


def _hexapod_geometry(sections: _Sections) -> HexapodGeometry:
    """[hexapod] base_joints_mm, platform_joints_mm, strut_mm (all three), else the H-811-class
    default (recorded in defaults_used)."""
    keys = ("base_joints_mm", "platform_joints_mm", "strut_mm")
    given = [k for k in keys if k in sections.hexapod]
    if not given:
        sections.defaults.append("[hexapod] joints and strut_mm: the H-811-class default")
        return h811_geometry()
    if len(given) != len(keys):
        missing = sorted(set(keys) - set(given))
        raise _fail(f"[hexapod] {given} given without {missing}: declare all three or none")
    try:
        base = np.asarray(sections.hexapod["base_joints_mm"], dtype=np.float64)
        platform = np.asarray(sections.hexapod["platform_joints_mm"], dtype=np.float64)
        strut = [float(v) for v in sections.hexapod["strut_mm"]]
        if len(strut) != 2:
            raise ValueError(f"strut_mm must be [min, max], got {strut}")
        return check_geometry(HexapodGeometry(base, platform, (strut[0], strut[1])))
    except (TypeError, ValueError) as error:
        raise _fail(f"[hexapod] {error}") from None


def _plan_values(sections: _Sections, given: RequestOverrides) -> dict[str, Any]:
    """[plan] keys (PLAN_KEYS) with the command-line overrides applied."""
    values: dict[str, Any] = {}
    for key in PLAN_KEYS:
        values[key], had = _plan_value(sections.plan, key)
        if not had and key in ("poses", "repeats", "max_tilt_deg"):
            sections.defaults.append(f"[plan] {key} = {values[key]}")
    for key, override in (
        ("poses", given.poses),
        ("repeats", given.repeats),
        ("max_tilt_deg", given.max_tilt_deg),
        ("seed", given.seed),
    ):
        if override is not None:
            values[key] = override
            sections.defaults = [d for d in sections.defaults if not d.startswith(f"[plan] {key} ")]
    if values["repeats"] < 1:
        raise _fail(f"[plan] repeats must be ≥ 1, got {values['repeats']}")
    return values


def _gcs_settings(sections: _Sections, pivot_axes: str) -> GcsSettings:
    """[gcs] (GCS_KEYS) → GcsSettings; the messages name the key and quote the value."""
    section = sections.gcs
    unknown = sorted(set(section) - set(GCS_KEYS))
    if unknown:
        raise _fail(f"[gcs] unknown keys {unknown} (known: {sorted(GCS_KEYS)})")
    values: dict[str, Any] = {}
    for key, kind in GCS_KEYS.items():
        if key not in section:
            continue
        value = section[key]
        ok = isinstance(value, str) if kind is str else (
            isinstance(value, int | float) and not isinstance(value, bool)
        )  # fmt: skip
        if not ok or (kind is int and not isinstance(value, int)):
            raise _fail(f"[gcs] {key} must be {kind.__name__}, got {value!r}")
        values[key] = value
    try:
        return check_gcs_settings(GcsSettings(pivot_axes=pivot_axes, **values))
    except ValueError as error:
        raise _fail(f"[gcs] {error}") from None


def _capped_ball(
    sensor_id: str,
    ball: tuple[float, float],
    values: dict[str, Any],
    nominal: NominalCalibration,
    cad: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
) -> tuple[tuple[float, float], str | None]:
    """A nominal calibration's ball (k × its stated u), each part at most what the request's
    CAD tolerance already bounds: the sensor lies within `origin_error_mm` /
    `direction_error_deg` (or their defaults) of its CAD nominal (sensors.csv), so within that
    plus the calibration's distance from the CAD nominal of the calibration. An earlier
    calibration that knows a sensor less well than that does not widen the ball beyond it (a
    1.2 mm / 23° ball collapses the reading window, and the plan with it). Without a CAD
    nominal the ball stays as stated. A capped ball comes with the warning plan.json carries
    for that sensor."""
    if cad is None:
        return ball, None
    offset_mm = float(np.linalg.norm(nominal.origin_mm - cad[0]))
    cosine = float(nominal.direction @ cad[1] / np.linalg.norm(cad[1]))
    angle_deg = math.degrees(math.acos(min(1.0, max(-1.0, cosine))))
    cap = (
        float(values["origin_error_mm"]) + offset_mm,
        float(values["direction_error_deg"]) + angle_deg,
    )
    if ball[0] <= cap[0] and ball[1] <= cap[1]:
        return ball, None
    capped = (min(ball[0], cap[0]), min(ball[1], cap[1]))
    note = (
        f"sensor {sensor_id}: the nominal's stated uncertainty (k = {NOMINAL_BALL_K:g}: "
        f"{ball[0]:.3g} mm, {ball[1]:.3g}°) exceeds what the CAD tolerance bounds (the "
        f"request's tolerance plus the nominal's {offset_mm:.3g} mm and {angle_deg:.3g}° from "
        f"sensors.csv's); the plan is robust to {capped[0]:.3g} mm and {capped[1]:.3g}° (its "
        "result may need a further stage)"
    )
    return capped, note


def _sensor_nominals(
    reader: _Reader, given: RequestOverrides, values: dict[str, Any], sections: _Sections
) -> tuple[list[SensorNominal], str, dict[str, str]]:
    """sensors.csv, the planes and the nominal O/t (sensors.csv or --nominal), and the sensors
    whose rows were excluded (refused by name in planning.checks)."""
    sensors_table = _required(reader, "sensors", "the sensor registry")
    sections.warnings.extend(sensors_table.warnings)
    specs = _sensor_specs(sensors_table.frame)
    quarantine: list[Any] = list(sensors_table.quarantine)
    planes, _, plane_errors, _ = _read_planes(
        reader, specs, sensors_table.raw_ids, quarantine, sections.warnings
    )
    for rows in quarantine:
        sections.warnings.append(f"{rows.table}: {rows.count} rows excluded ({rows.rule})")
    excluded = excluded_sensors(  # planning.checks refuses them by name, with the row's rule
        [
            (q.rule, *row)
            for q in quarantine
            if q.table == "sensors.csv"
            for row in q.rows.select("sensor_id", "line").iter_rows()
        ]
    )
    nominal_source = "sensors.csv"
    calibrated: dict[str, NominalCalibration] = {}
    if given.nominal_csv is not None:
        calibrated = read_nominal_calibration(given.nominal_csv)
        nominal_source = str(given.nominal_csv)
    nominals = []
    for sensor_id, spec in specs.items():
        if sensor_id in plane_errors:
            raise InputError(plane_errors[sensor_id], file="calibration/plane.csv")
        plane = planes.get(sensor_id, planes.get(None))
        if plane is None:
            raise InputError(
                f"no calibration plane for sensor {sensor_id}", file="calibration/plane.csv"
            )
        ball: tuple[float, float] | None = None
        ball_note: str | None = None
        if sensor_id in calibrated:
            origin, direction = calibrated[sensor_id].origin_mm, calibrated[sensor_id].direction
            ball = calibrated[sensor_id].error_ball()
            if ball is None:  # calibration.csv without u: the fixed ball of before
                ball = (CALIBRATED_ORIGIN_ERROR_MM, values["direction_error_deg"])
                sections.warnings.append(
                    f"sensor {sensor_id}: {nominal_source} states no uncertainty, robust to "
                    f"{CALIBRATED_ORIGIN_ERROR_MM} mm and {values['direction_error_deg']}°"
                )
            else:
                cad = (
                    None
                    if spec.nominal_origin_mm is None or spec.nominal_direction is None
                    else (spec.nominal_origin_mm, spec.nominal_direction)
                )
                ball, ball_note = _capped_ball(sensor_id, ball, values, calibrated[sensor_id], cad)
        elif spec.nominal_origin_mm is not None and spec.nominal_direction is not None:
            origin, direction = spec.nominal_origin_mm, spec.nominal_direction
            if calibrated:
                sections.warnings.append(
                    f"sensor {sensor_id}: not in {nominal_source}, nominal from sensors.csv"
                )
        else:
            raise InputError(
                f"sensor {sensor_id} has no nominal o_x_mm … t_z: give them in sensors.csv "
                "or plan with --nominal RESULTS_DIR/calibration.csv",
                file="sensors.csv",
                line=spec.line,
            )
        nominals.append(
            SensorNominal(
                sensor_id,
                origin,
                direction,
                plane,
                spec.range_mm,
                error_ball=ball,
                ball_note=ball_note,
            )
        )
    if not nominals and not excluded:
        raise InputError("lists no sensors", file="sensors.csv")
    return nominals, nominal_source, excluded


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
    sections = _read_sections(reader)
    travel, tilt_limits, pivot_axes = _hexapod_limits(sections)
    geometry = _hexapod_geometry(sections)
    values = _plan_values(sections, given)
    gcs = _gcs_settings(sections, pivot_axes)
    nominals, nominal_source, excluded = _sensor_nominals(reader, given, values, sections)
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
        geometry=geometry,
    )
    settings = PlanSettings(
        n_poses=values["poses"],
        spread_fraction=values["spread_fraction"],
        seed=values["seed"],
        noise=NoiseModel(reading_sigma_um=values["reading_sigma_um"]),
        n_validation_poses=values["validation_poses"],
        criterion=_criterion(values),
    )
    request = PlanRequest(
        dataset_id=sections.manifest.dataset_id,
        sensors=tuple(nominals),
        limits=limits,
        settings=settings,
        pivot_mm=np.asarray(sections.manifest.pivot_mm, dtype=np.float64),
        repeats=values["repeats"],
        nominal_source=nominal_source,
        defaults_used=tuple(sections.defaults),
        gcs=gcs,
        target_sd_um=values["target_sd_um"],
        target_t_deg=values["target_t_deg"],
    )
    return request, sections.warnings


def _criterion(values: dict[str, Any]) -> DesignCriterion:
    """[plan] criterion, characteristic_order and the goals → the design criterion; the goals
    scale it (criterion.py), their defaults where the request states none."""
    try:
        return DesignCriterion(
            kind=values["criterion"],
            characteristic_order=values["characteristic_order"],
            target_sd_um=values["target_sd_um"] or DEFAULT_TARGET_SD_UM,
            target_t_deg=values["target_t_deg"] or DEFAULT_TARGET_T_DEG,
        )
    except ValueError as error:
        raise _fail(f"[plan] {error}") from None


def _precision(p: Any) -> dict[str, Any]:
    figures: dict[str, Any] = p.as_dict()
    return figures


def plan_json(
    plan: Plan, software: dict[str, Any], gcs_macros: dict[str, list[str]]
) -> dict[str, Any]:
    """The plan.json document (docs/dataset.md, "Plan folder")."""
    request = plan.request
    warnings = target_warnings(plan)
    sensors = {
        nominal.sensor_id: _sensor_entry(plan, nominal, warnings, gcs_macros)
        for nominal in request.sensors
    }
    return {
        "schema_version": PLAN_SCHEMA_VERSION,
        "kind": "microdisp plan",
        "request": {"dataset_id": request.dataset_id, "nominal_source": request.nominal_source},
        "software": software,
        "warnings": [w for sid in warnings for w in warnings[sid]],
        "recommended_method": RECOMMENDED_METHOD,
        "settings": _settings_entry(request),
        "gcs": _gcs_entry(request, gcs_macros),
        "sensors": sensors,
    }


def _sensor_entry(
    plan: Plan,
    nominal: SensorNominal,
    warnings: dict[str, list[str]],
    gcs_macros: dict[str, list[str]],
) -> dict[str, Any]:
    """plan.json ``sensors.<id>``: the design's predicted precision, its ball and its macros."""
    request = plan.request
    sid = nominal.sensor_id
    sp = plan.sensors[sid]
    entry: dict[str, Any] = {
        "range_mm": list(nominal.range_mm),
        "nominal": {
            "origin_cpcs_mm": nominal.origin_mm.tolist(),
            "direction_cpcs": nominal.direction.tolist(),
        },
        "plan": _precision(sp.precision),
        "plan_paper_model": None
        if sp.paper_model_precision is None
        else _precision(sp.paper_model_precision),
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
        "strut_margin_mm": sp.strut_margin_mm,
        "error_ball": {
            "origin_error_mm": sensor_limits(request, nominal).origin_error_mm,
            "direction_error_deg": sensor_limits(request, nominal).direction_error_deg,
            "source": "the nominal's stated uncertainty, k = 3, at most the CAD tolerance's bound"
            if nominal.error_ball is not None
            else "[plan] origin_error_mm, direction_error_deg (the CAD tolerance)",
        },
        "warnings": warnings[sid],
        "exchanges": sp.exchanges,
        "gcs_macros": gcs_macros[sid],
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
    return entry


def _settings_entry(request: PlanRequest) -> dict[str, Any]:
    """plan.json ``settings``: what the design was asked for and which defaults it took."""
    limits = request.limits
    settings = request.settings
    return {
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
        "hexapod_geometry": None
        if limits.geometry is None
        else {
            "source": limits.geometry.source,
            "strut_mm": list(limits.geometry.strut_mm),
            "base_joints_mm": np.asarray(limits.geometry.base_joints_mm).tolist(),
            "platform_joints_mm": np.asarray(limits.geometry.platform_joints_mm).tolist(),
        },
        "noise": {
            "reading_sigma_um": settings.noise.reading_sigma_um,
            "translation_sigma_um": settings.noise.translation_sigma_um,
            "rotation_sigma_urad": settings.noise.rotation_sigma_urad,
        },
        "validation_poses": settings.n_validation_poses,
        "target_sd_um": request.target_sd_um,
        "target_t_deg": request.target_t_deg,
        "validation_readings_per_pose": settings.validation_readings_per_pose,
        "criterion": settings.criterion.kind,
        "characteristic_order": settings.criterion.characteristic_order,
        "criterion_scale": {
            "sd_o_across_um": settings.criterion.target_sd_um,
            "sd_t_deg": settings.criterion.target_t_deg,
        },
        "defaults_used": list(request.defaults_used),
    }


def _gcs_entry(request: PlanRequest, gcs_macros: dict[str, list[str]]) -> dict[str, Any]:
    """plan.json ``gcs``: the script files, their axis mapping, macros and how to run them."""
    return {
        "file": GCS_FILE,
        "check_file": CHECK_FILE,
        "mapping": "U = alpha_deg, V = beta_deg, W = gamma_deg, X = l_mm, Y = m_mm, "
        f"Z = n_mm; SPI {' '.join(PIVOT_AXES[request.gcs.pivot_axes])} = [hexapod] "
        "pivot_mm; R = Rx(U) Ry(V) Rz(W) about the pivot",
        "macros": gcs_macros,
        "settings": dataclasses.asdict(request.gcs),
        "run": "send plan_check.gcs line by line (ERR? 0, SVO?/FRF? all 1, SPI? the pivot, "
        "VMO? all 1), then MAC START each of a sensor's macros in order, each to its end, "
        "once per repeat; the DAQ logs each pose's reading",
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


def write_plan(
    plan: Plan,
    out_dir: str | Path,
    software: dict[str, Any],
    request_folder: Path | None = None,
) -> dict[str, Any]:
    """Write poses.csv, validation_poses.csv, plan.gcs and plan.json; return plan.json's content.

    ``request_folder`` is recorded as plan.json ``request.folder`` (absolute), where ``microdisp
    acquire`` finds the request's files for the dataset it writes.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_table(poses_frame(plan), out / POSES_FILE)
    write_table(validation_frame(plan), out / VALIDATION_FILE)
    script = gcs_script(
        {sid: sp.poses for sid, sp in plan.sensors.items()}, plan.request.pivot_mm, plan.request.gcs
    )
    for name, text in ((GCS_FILE, script.text), (CHECK_FILE, script.check_text)):
        temporary = out / f".{name}.tmp"
        temporary.write_text(text, encoding="ascii")
        temporary.replace(out / name)
    document = plan_json(plan, software, script.macros)
    if request_folder is not None:
        document["request"]["folder"] = str(request_folder.resolve())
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
