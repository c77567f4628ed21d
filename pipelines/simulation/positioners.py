"""Positioners in the twin: rigid motions per stage, tilted target faces, warming brackets.

Three positioners watched by 13 sensors (the ``positioners`` scenario):

- ``SP`` — 3 sensors, near-orthogonal beams: a translation;
- ``HP`` — 6 sensors in a 3-2-1 layout (3 beams along z, 2 along y, 1 along x, lever arms of
  about 250 mm): a rigid motion;
- ``AP`` — 4 sensors, one target face tilted 12° from the beam: a translation; its brackets warm
  by up to :data:`WARM_RISE_K` over the stages.

Readings come from the exact intersection of each beam with its moved target face (no
linearisation): the face through P with normal n moves to R (P − r) + r + u, R n, with R the
exact rotation of the rotation vector θ, and the probe origin moves by α L ΔT along its beam,
so δ = n' · (P' − O') / (n' · t) (+ the probe's zero drift z ΔT).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import polars as pl
from numpy.typing import ArrayLike, NDArray

from pipelines.simulation.assembly import Timeline
from pipelines.simulation.truths import NOMINAL_CPCS, SensorTruth, station_transform, unit

#: Temperature rise of the warm positioner's brackets at the last stage [K].
WARM_RISE_K = 2.5
#: Temperature rise of the other brackets at the last stage [K].
MILD_RISE_K = 0.4
#: Bracket expansion coefficient (aluminium) [1/K] and length along the beam [mm].
BRACKET_CTE_PER_K = 23e-6
BRACKET_LEVER_MM = 80.0
#: Probe zero drift [µm/K].
ZERO_DRIFT_UM_PER_K = 0.1
#: σ of a temperature probe reading [K].
TEMPERATURE_SIGMA_K = 0.01
#: u of the declared target normals [rad] (sensors.csv target_u_rad).
TARGET_NORMAL_U_RAD = 1e-3
#: Tilt of AP's tilted target face [°].
TILTED_FACE_DEG = 12.0
#: Base temperature of every probe [°C].
BASE_TEMP_C = 20.0


@dataclass(frozen=True)
class PositionerSensor:
    """One sensor of a positioner layout in the WCS (before calibration jitter)."""

    sensor_id: str
    positioner: str
    origin_wcs_mm: tuple[float, float, float]
    direction_wcs: tuple[float, float, float]
    face_tilt_deg: float = 0.0


def _layout() -> tuple[PositionerSensor, ...]:
    sp = (-1600.0, -700.0, 120.0)
    hp = (-1800.0, -200.0, 100.0)
    ap = (-1800.0, -480.0, 110.0)

    def at(
        base: tuple[float, float, float], dx: float, dy: float, dz: float
    ) -> tuple[float, float, float]:
        return (base[0] + dx, base[1] + dy, base[2] + dz)

    return (
        PositionerSensor("SP.x", "SP", at(sp, -40, 5, 0), (0.98, 0.1, -0.17)),
        PositionerSensor("SP.y", "SP", at(sp, 5, -40, 0), (-0.1, 0.97, -0.2)),
        PositionerSensor("SP.z", "SP", at(sp, 0, 0, 40), (0.15, 0.1, -0.98)),
        PositionerSensor("HP.z1", "HP", at(hp, -200, -150, 60), (0.02, 0.03, -1.0)),
        PositionerSensor("HP.z2", "HP", at(hp, 200, -150, 60), (-0.03, 0.02, -1.0)),
        PositionerSensor("HP.z3", "HP", at(hp, 0, 200, 60), (0.01, -0.02, -1.0)),
        PositionerSensor("HP.y1", "HP", at(hp, -200, -260, 0), (0.02, 1.0, 0.05)),
        PositionerSensor("HP.y2", "HP", at(hp, 200, -260, 0), (-0.03, 1.0, 0.04)),
        PositionerSensor("HP.x1", "HP", at(hp, -260, 100, 0), (1.0, 0.02, -0.05)),
        PositionerSensor("AP.1", "AP", at(ap, -40, 0, 10), (0.7, 0.0, -0.7)),
        PositionerSensor("AP.2", "AP", at(ap, 0, -40, 10), (0.0, 0.7, -0.7), TILTED_FACE_DEG),
        PositionerSensor("AP.3", "AP", at(ap, 40, 40, 10), (-0.6, -0.6, -0.5)),
        PositionerSensor("AP.4", "AP", at(ap, 0, 0, 50), (0.05, -0.05, -1.0)),
    )


LAYOUT: tuple[PositionerSensor, ...] = _layout()
#: Positioner → (model, the reference point r in WCS [mm]).
POSITIONERS: dict[str, tuple[str, tuple[float, float, float]]] = {
    "SP": ("translation", (-1590.0, -690.0, 100.0)),
    "HP": ("rigid", (-1800.0, -180.0, 80.0)),
    "AP": ("translation", (-1790.0, -470.0, 90.0)),
}
#: The positioner whose brackets warm by WARM_RISE_K.
WARM_POSITIONER = "AP"

#: Settled motion after each of the six stages [µm] (translation) per positioner.
_TRANSLATION_UM: dict[str, tuple[tuple[float, float, float], ...]] = {
    "SP": ((0, 0, 0), (4, -6, 2), (8, -3, 5), (12, 2, 6), (10, 5, 9), (14, 7, 4)),
    "HP": ((0, 0, 0), (-3, 5, -8), (-6, 9, -12), (-4, 14, -10), (-9, 11, -15), (-7, 16, -18)),
    "AP": ((0, 0, 0), (5, 5, -3), (9, 2, -6), (6, -4, -9), (11, -2, -5), (13, 3, -8)),
}
#: Settled rotation after each stage [µrad] (HP only; the translation positioners do not turn).
_ROTATION_URAD: tuple[tuple[float, float, float], ...] = (
    (0, 0, 0),
    (15, -10, 20),
    (30, -25, 35),
    (25, -40, 50),
    (45, -30, 60),
    (40, -50, 80),
)


def settled_motion(positioner: str) -> NDArray[np.float64]:
    """Settled (dx, dy, dz [µm], rx, ry, rz [µrad]) after each stage, shape (6, 6)."""
    translation = np.array(_TRANSLATION_UM[positioner], dtype=np.float64)
    rotation = (
        np.array(_ROTATION_URAD, dtype=np.float64)
        if POSITIONERS[positioner][0] == "rigid"
        else np.zeros_like(translation)
    )
    return np.hstack([translation, rotation])


def rotation_vectors_to_matrices(theta_rad: ArrayLike) -> NDArray[np.float64]:
    """Exact rotation matrices (n, 3, 3) of rotation vectors (n, 3) [rad] (Rodrigues)."""
    theta = np.atleast_2d(np.asarray(theta_rad, dtype=np.float64))
    angle = np.linalg.norm(theta, axis=1)
    safe = np.where(angle > 0, angle, 1.0)
    k = theta / safe[:, None]
    skew = np.zeros((theta.shape[0], 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    sin = np.sin(angle)[:, None, None]
    cos = (1.0 - np.cos(angle))[:, None, None]
    return np.asarray(np.eye(3) + sin * skew + cos * (skew @ skew))


def exact_face_readings_mm(
    origin_mm: ArrayLike,
    direction: ArrayLike,
    face_point_mm: ArrayLike,
    face_normal: ArrayLike,
    motion: ArrayLike,
    reference_mm: ArrayLike,
    probe_shift_mm: ArrayLike = 0.0,
) -> NDArray[np.float64]:
    """Readings of one beam on its target face moved by each rigid motion, exactly [mm].

    Parameters
    ----------
    origin_mm, direction : array, shape (3,)
        The beam O + δ t (WCS).
    face_point_mm, face_normal : array, shape (3,)
        The face at rest: a point P and its unit normal n.
    motion : array, shape (n, 6)
        (u [µm], θ [µrad]) of the positioner's reference point, one row per sample.
    reference_mm : array, shape (3,)
        r [mm].
    probe_shift_mm : array, shape (n,) or scalar
        Bracket expansion moving the probe along +t [mm].

    Returns
    -------
    array, shape (n,)
        δ = n' · (P' − O') / (n' · t), P' = R (P − r) + r + u, n' = R n, O' = O + shift t.
    """
    x = np.atleast_2d(np.asarray(motion, dtype=np.float64))
    o = np.asarray(origin_mm, dtype=np.float64)
    t = np.asarray(direction, dtype=np.float64)
    p = np.asarray(face_point_mm, dtype=np.float64)
    n = np.asarray(face_normal, dtype=np.float64)
    r = np.asarray(reference_mm, dtype=np.float64)
    rotations = rotation_vectors_to_matrices(x[:, 3:] * 1e-6)
    moved_point = rotations @ (p - r) + r + x[:, :3] * 1e-3
    moved_normal = rotations @ n
    shift = np.broadcast_to(np.asarray(probe_shift_mm, dtype=np.float64), (x.shape[0],))
    moved_origin = o + shift[:, None] * t
    numerator = np.einsum("ij,ij->i", moved_normal, moved_point - moved_origin)
    return np.asarray(numerator / (moved_normal @ t))


def face_normal(direction: ArrayLike, tilt_deg: float, seed_axis: ArrayLike) -> NDArray[np.float64]:
    """−t tilted by ``tilt_deg`` about the axis ⊥ t nearest ``seed_axis`` [-]."""
    t = unit(direction)
    axis = np.asarray(seed_axis, dtype=np.float64)
    axis = unit(axis - (axis @ t) * t)
    angle = np.deg2rad(tilt_deg)
    return unit(-t * np.cos(angle) + np.cross(axis, -t) * np.sin(angle))


def sensor_truths(
    rng: np.random.Generator, *, jitter_mm: float, jitter_deg: float
) -> tuple[SensorTruth, ...]:
    """The 13 positioner sensors: WCS O/t of :data:`LAYOUT`, CPCS like the paper's (Table 2)."""
    from pipelines.simulation.truths import tilted_direction

    out = []
    for k, sensor in enumerate(LAYOUT):
        nominal_o, nominal_t = NOMINAL_CPCS[k % len(NOMINAL_CPCS)]
        nominal_origin = np.array(nominal_o)
        nominal_direction = unit(nominal_t)
        origin_cpcs = nominal_origin + rng.normal(0.0, 1.0, size=3) * jitter_mm
        direction_cpcs = tilted_direction(nominal_direction, np.deg2rad(jitter_deg), rng)
        spin = float(rng.uniform(0.0, 2.0 * np.pi))
        t_wcs = unit(sensor.direction_wcs)
        rotation, translation = station_transform(
            origin_cpcs, direction_cpcs, sensor.origin_wcs_mm, t_wcs, spin
        )
        out.append(
            SensorTruth(
                sensor_id=sensor.sensor_id,
                positioner=sensor.positioner,
                nominal_origin_cpcs_mm=nominal_origin,
                nominal_direction_cpcs=nominal_direction,
                origin_cpcs_mm=origin_cpcs,
                direction_cpcs=direction_cpcs,
                origin_wcs_mm=np.array(sensor.origin_wcs_mm, dtype=np.float64),
                direction_wcs=t_wcs,
                cpcs2wcs_rotation=rotation,
                cpcs2wcs_translation_mm=translation,
            )
        )
    return tuple(out)


def temperature_rise_k(
    positioner: str, time_s: NDArray[np.float64], timeline_ends: NDArray[np.float64]
) -> NDArray[np.float64]:
    """True bracket temperature rise [K]: flat through the baseline stage, then a smooth
    warm-up to WARM_RISE_K (the warm positioner) or MILD_RISE_K at the end of the last stage."""
    rise = WARM_RISE_K if positioner == WARM_POSITIONER else MILD_RISE_K
    start, end = float(timeline_ends[0]), float(timeline_ends[-1])
    progress = np.clip((time_s - start) / (end - start), 0.0, 1.0)
    return np.asarray(rise * progress * progress * (3.0 - 2.0 * progress))


Probe = Callable[[NDArray[np.float64], float, np.random.Generator], NDArray[np.float64]]


def monitoring(
    sensors: tuple[SensorTruth, ...],
    phases: NDArray[np.float64],
    timeline: Timeline,
    probe: Probe,
    rng: np.random.Generator,
    *,
    frequency_hz: float,
    time_column: Callable[[NDArray[np.float64]], pl.Series],
) -> tuple[dict[str, pl.DataFrame], dict[str, Any], dict[str, dict[str, Any]]]:
    """Streams, temperatures and positioners.csv of the positioners scenario, and their truth.

    Returns
    -------
    tables : dict
        monitoring/distances.csv, monitoring/temperatures.csv, positioners.csv.
    truth : dict
        Per positioner: model, reference point, settled motion per stage, warm-up.
    columns : dict
        Per sensor: the sensors.csv columns target_n*, target_u_rad, temp_probe, cte_per_k,
        lever_mm, zero_drift_um_per_k (declared normal with a seeded tilt of u = target_u_rad).
    """
    paths, truth = _motion_paths(timeline, rng, frequency_hz)
    frames, columns = [], {}
    for sensor, phase in zip(sensors, phases, strict=True):
        frame, columns[sensor.sensor_id] = _sensor_stream(
            sensor, float(phase), paths, timeline, probe, rng, time_column, truth
        )
        frames.append(frame)
    temperatures = _temperatures(timeline, rng, time_column)
    for name in POSITIONERS:
        truth[name]["stage_rise_k"] = {
            stage: float(
                temperature_rise_k(name, np.array([timeline.ends_s[k]]), timeline.ends_s)[0]
            )
            for k, stage in enumerate(timeline.stages)
        }
    positioners = pl.DataFrame(
        {
            "positioner": list(POSITIONERS),
            "ref_x_mm": [r[0] for _, r in POSITIONERS.values()],
            "ref_y_mm": [r[1] for _, r in POSITIONERS.values()],
            "ref_z_mm": [r[2] for _, r in POSITIONERS.values()],
        }
    )
    tables = {
        "monitoring/distances.csv": pl.concat(frames),
        "monitoring/temperatures.csv": temperatures,
        "positioners.csv": positioners,
    }
    return tables, truth, columns


def _motion_paths(
    timeline: Timeline, rng: np.random.Generator, frequency_hz: float
) -> tuple[dict[str, NDArray[np.float64]], dict[str, Any]]:
    """Each positioner's rigid-motion path (n_times, 6) [µm, µrad] and its truth entry."""
    from pipelines.simulation.assembly import offset_series_um

    n_stages = len(timeline.stages)
    paths: dict[str, NDArray[np.float64]] = {}
    truth: dict[str, Any] = {}
    for name, (model, reference) in POSITIONERS.items():
        settled = settled_motion(name)
        vibration = np.where(np.arange(n_stages) > 0, 3.0, 0.0)
        paths[name] = np.stack(
            [
                offset_series_um(
                    timeline,
                    settled[:, c],
                    vibration,
                    frequency_hz=frequency_hz,
                    phases_rad=rng.uniform(0.0, 2.0 * np.pi, n_stages),
                )
                for c in range(6)
            ],
            axis=1,
        )
        stage_truth: dict[str, dict[str, float | None]] = {
            stage: dict(zip(_NAMES, map(float, settled[k]), strict=True))
            for k, stage in enumerate(timeline.stages)
        }
        if model == "translation":
            for entry in stage_truth.values():
                for key in _NAMES[3:]:
                    entry[key] = None
        truth[name] = {
            "model": model,
            "reference_wcs_mm": list(reference),
            "probe_id": f"T.{name}",
            "warm_rise_k": WARM_RISE_K if name == WARM_POSITIONER else MILD_RISE_K,
            "stages": stage_truth,
        }
    return paths, truth


def _sensor_stream(
    sensor: SensorTruth,
    phase: float,
    paths: dict[str, NDArray[np.float64]],
    timeline: Timeline,
    probe: Probe,
    rng: np.random.Generator,
    time_column: Callable[[NDArray[np.float64]], pl.Series],
    truth: dict[str, Any],
) -> tuple[pl.DataFrame, dict[str, Any]]:
    """One sensor's readings from exact beam–face intersections (its bracket warming), its
    sensors.csv columns; its face's truth is added to ``truth``."""
    from pipelines.simulation.truths import tilted_direction

    time = timeline.time_s
    spec = {s.sensor_id: s for s in LAYOUT}[sensor.sensor_id]
    _, reference = POSITIONERS[spec.positioner]
    normal = face_normal(sensor.direction_wcs, spec.face_tilt_deg, (1.0, 0.3, 0.2))
    baseline = float(rng.uniform(1.5, 2.5))
    point = sensor.origin_wcs_mm + baseline * sensor.direction_wcs
    rise = temperature_rise_k(spec.positioner, time, timeline.ends_s)
    exact = exact_face_readings_mm(
        sensor.origin_wcs_mm,
        sensor.direction_wcs,
        point,
        normal,
        paths[spec.positioner],
        reference,
        BRACKET_CTE_PER_K * BRACKET_LEVER_MM * rise,
    )
    exact = exact + ZERO_DRIFT_UM_PER_K * rise * 1e-3
    frame = pl.DataFrame(
        {
            "sensor_id": [sensor.sensor_id] * time.size,
            "time": time_column(time),
            "delta_mm": probe(exact, phase, rng),
        }
    )
    declared = tilted_direction(normal, TARGET_NORMAL_U_RAD, rng)
    columns = {
        "target_nx": float(declared[0]),
        "target_ny": float(declared[1]),
        "target_nz": float(declared[2]),
        "target_u_rad": TARGET_NORMAL_U_RAD,
        "temp_probe": f"T.{spec.positioner}",
        "cte_per_k": BRACKET_CTE_PER_K,
        "lever_mm": BRACKET_LEVER_MM,
        "zero_drift_um_per_k": ZERO_DRIFT_UM_PER_K,
    }
    truth[spec.positioner].setdefault("sensors", {})[sensor.sensor_id] = {
        "face_normal_wcs": normal.tolist(),
        "face_point_wcs_mm": point.tolist(),
        "baseline_reading_mm": baseline,
        "sensitivity_um_per_k": -1e3 * BRACKET_CTE_PER_K * BRACKET_LEVER_MM + ZERO_DRIFT_UM_PER_K,
    }
    return frame, columns


def _temperatures(
    timeline: Timeline,
    rng: np.random.Generator,
    time_column: Callable[[NDArray[np.float64]], pl.Series],
) -> pl.DataFrame:
    """monitoring/temperatures.csv: each positioner's probe every TEMPERATURE_PERIOD_S."""
    time = timeline.time_s
    probe_time = time[:: max(1, round(TEMPERATURE_PERIOD_S / max(time[1] - time[0], 1e-9)))]
    return pl.concat(
        [
            pl.DataFrame(
                {
                    "probe_id": [f"T.{name}"] * probe_time.size,
                    "time": time_column(probe_time),
                    "temp_c": BASE_TEMP_C
                    + temperature_rise_k(name, probe_time, timeline.ends_s)
                    + rng.normal(0.0, TEMPERATURE_SIGMA_K, probe_time.size),
                }
            )
            for name in POSITIONERS
        ]
    )


_NAMES = ("dx_um", "dy_um", "dz_um", "rx_urad", "ry_urad", "rz_urad")
#: Temperature probes are logged every this many seconds [s].
TEMPERATURE_PERIOD_S = 5.0
