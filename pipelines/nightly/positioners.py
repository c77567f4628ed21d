"""Nightly drift per positioner: the sensors' recalibration mapped through the positioner model
(docs/operations.md, "Drift per positioner"; method.md §9). Pure numpy, no I/O.

Each night re-calibrates and re-registers every sensor. When sensor j's O_j or t_j changes
between two nights, the same reading δ_j puts the monitored point P_j = O_j + δ_j t_j elsewhere,
and the positioner solve reads that as a motion of the positioner. At tonight's working reading
δ_j (run.json ``verdicts``' ``working_delta_mm``) the shift of the monitored point is

    ΔP_j = (O_j − O_j,ref) + δ_j (t_j − t_j,ref)                                  (D1)

and by (P1) it is the reading change y_j = n_j · ΔP_j / (n_j · t_j) of a face moved by ΔP_j. The
positioner's apparent motion is the weighted least-squares solve (P3) of those y on tonight's
layout,

    x = M y,  Cov(x) = M diag(v) Mᵀ,  v_j = Σ_i n_ji² (u²_P,ji + u²_Pref,ji) / (n_j · t_j)²   (D2)

with u_P,i the standard uncertainty of the monitored point per WCS axis (run.json ``verdicts``'
``u_point_um``, Eq. P1 of the verdicts: the O–t correlation of each night's fit in it; the
axes are taken as independent). The reference is the sensors' of the ``previous`` night, or the
component-wise ``median`` of the last N nights (O, and t renormalised) with
u_ref² = c · mean(u²) / N (c = π/2 for N ≥ 3), as the per-sensor drift
(:func:`pipelines.nightly.drift.median_parameters`, :func:`~pipelines.nightly.drift.reference_u`).
The positioner is flagged when a component leaves its band: max_i |x_i| / u_i > k (the per-sensor
u test, ISO 13528 E_n with k); the test does not apply when a u is unknown.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pipelines.nightly.drift import ParameterSet, Reference, median_parameters, reference_u, unit
from pipelines.nightly.settings import NightlySettings
from pipelines.positioners import COMPONENTS, LayoutError, Model, SensorGeometry, check_layout
from pipelines.positioners.model import gain_matrix

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PositionerNight:
    """One positioner × method of one night: its sensors' WCS geometry (layout order).

    Attributes
    ----------
    positioner, method : str
    model : {"translation", "rigid"}
    sensor_ids : tuple of str
    reference_mm : array, shape (3,)
        r, the point whose motion is reported [mm].
    origin_mm, direction, normal : array, shape (m, 3)
        O [mm], unit t and unit n of each sensor (WCS).
    working_delta_mm : array, shape (m,)
        δ_j, the working reading [mm].
    u_point_um : array, shape (m, 3)
        u of the monitored point P_j per WCS axis [µm]; NaN when unknown.
    """

    positioner: str
    method: str
    model: Model
    sensor_ids: tuple[str, ...]
    reference_mm: FloatArray
    origin_mm: FloatArray
    direction: FloatArray
    normal: FloatArray
    working_delta_mm: FloatArray
    u_point_um: FloatArray


@dataclass(frozen=True)
class PositionerDrift:
    """The apparent motion of a positioner against one reference (D1–D2).

    Attributes
    ----------
    reference : {"previous", "median"}
    n_history : int
        Earlier nights the reference is built from (0: none, motion NaN).
    motion : array, shape (6,)
        dx, dy, dz [µm], rx, ry, rz [µrad] (rotations NaN for ``translation``).
    u : array, shape (6,)
        Standard uncertainties of ``motion`` (k = 1), NaN where it is or the test does not apply.
    k : float
    ratio_u : float
        max_i |motion_i| / u_i; NaN when the test does not apply.
    flagged : bool
        ``ratio_u > k``.
    u_test : str
        ``applied`` or ``not applied: <why>``.
    """

    reference: Reference
    n_history: int
    motion: FloatArray = field(default_factory=lambda: np.full(6, np.nan))
    u: FloatArray = field(default_factory=lambda: np.full(6, np.nan))
    k: float = math.nan
    ratio_u: float = math.nan
    flagged: bool = False
    u_test: str = "not applied: no earlier night of this positioner to compare with"


def _as_sets(night: PositionerNight) -> list[ParameterSet]:
    """Each sensor's O, t and u(P) in the per-sensor drift's form (u(P) in u_origin_um)."""
    return [
        ParameterSet(
            origin_mm=night.origin_mm[j],
            direction=night.direction[j],
            sd_origin_um=np.full(3, np.nan),
            sd_direction_deg=math.nan,
            n_repeats=1,
            u_origin_um=night.u_point_um[j],
            u_direction_deg=0.0,
        )
        for j in range(len(night.sensor_ids))
    ]


def reference_geometry(
    basis: Sequence[PositionerNight], *, median: bool
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The reference O (m, 3) [mm], t (m, 3) and u(P) (m, 3) [µm] over the basis nights."""
    per_night = [_as_sets(night) for night in basis]
    origins, directions, u_points = [], [], []
    for j in range(len(basis[-1].sensor_ids)):
        sets = [night[j] for night in per_night]
        if median:
            origin, direction = median_parameters(sets)
        else:
            origin, direction = sets[-1].origin_mm, unit(sets[-1].direction)
        origins.append(origin)
        directions.append(direction)
        u_points.append(reference_u(sets, median=median)[0])
    return np.array(origins), np.array(directions), np.array(u_points)


def apparent_motion(
    tonight: PositionerNight,
    origin_ref_mm: FloatArray,
    direction_ref: FloatArray,
    u_ref_point_um: FloatArray,
    k: float,
) -> tuple[FloatArray, FloatArray, float, bool, str]:
    """(D1–D2): (motion (6,), u (6,), ratio_u, flagged, u_test)."""
    delta = tonight.working_delta_mm[:, np.newaxis]
    shift_um = 1e3 * (
        (tonight.origin_mm - origin_ref_mm) + delta * (tonight.direction - direction_ref)
    )
    incidence = np.einsum("ij,ij->i", tonight.normal, tonight.direction)
    y = np.einsum("ij,ij->i", tonight.normal, shift_um) / incidence  # (D1) as a reading change
    variance = np.einsum(
        "ij,ij->i",
        np.square(tonight.normal),
        np.square(tonight.u_point_um) + np.square(u_ref_point_um),
    ) / np.square(incidence)  # (D2)
    geometry = [
        SensorGeometry(
            sid, tonight.origin_mm[j], tonight.direction[j], tonight.normal[j], float(delta[j, 0])
        )
        for j, sid in enumerate(tonight.sensor_ids)
    ]
    layout = check_layout(tonight.positioner, geometry, tonight.reference_mm, model=tonight.model)
    motion = np.full(6, np.nan)
    u = np.full(6, np.nan)
    if not np.all(np.isfinite(variance)):
        weights = np.ones_like(y)
        motion[: layout.n_parameters] = gain_matrix(layout.design, weights) @ y
        return (
            motion,
            u,
            math.nan,
            False,
            "not applied: a sensor's u of its monitored point is unknown",
        )
    if not np.all(variance > 0.0):
        weights = np.ones_like(y)
        motion[: layout.n_parameters] = gain_matrix(layout.design, weights) @ y
        return motion, u, math.nan, False, "not applied: u is zero"
    sigma = np.sqrt(variance)
    gain = gain_matrix(layout.design, sigma)
    p = layout.n_parameters
    motion[:p] = gain @ y
    u[:p] = np.sqrt(np.clip(np.diag(gain @ np.diag(variance) @ gain.T), 0.0, None))
    ratio = float(np.max(np.abs(motion[:p]) / u[:p]))
    return motion, u, ratio, ratio > k, "applied"


def comparable(tonight: PositionerNight, earlier: PositionerNight) -> bool:
    """An earlier night of the same positioner, method, model and sensors (the same order)."""
    return (
        earlier.positioner == tonight.positioner
        and earlier.method == tonight.method
        and earlier.model == tonight.model
        and earlier.sensor_ids == tonight.sensor_ids
    )


def compare_positioner(
    tonight: PositionerNight, history: Sequence[PositionerNight], settings: NightlySettings
) -> tuple[PositionerDrift, PositionerDrift]:
    """Tonight's apparent motion against the previous night and the median of the last N.

    Parameters
    ----------
    tonight : PositionerNight
    history : sequence of PositionerNight
        Earlier nights, oldest first; those not :func:`comparable` are left out.
    settings : NightlySettings
        ``median_window`` (N) and ``drift_k`` (k).

    Returns
    -------
    (previous, median) : PositionerDrift
    """
    window = [h for h in history if comparable(tonight, h)][-settings.median_window :]
    k = settings.drift_k
    if not window:
        return PositionerDrift("previous", 0, k=k), PositionerDrift("median", 0, k=k)
    out = []
    references: tuple[tuple[Reference, list[PositionerNight]], ...] = (
        ("previous", window[-1:]),
        ("median", window),
    )
    for reference, basis in references:
        origin, direction, u_ref = reference_geometry(basis, median=reference == "median")
        try:
            motion, u, ratio, flagged, u_test = apparent_motion(
                tonight, origin, direction, u_ref, k
            )
        except LayoutError as error:
            out.append(PositionerDrift(reference, len(basis), k=k, u_test=f"not applied: {error}"))
            continue
        out.append(PositionerDrift(reference, len(basis), motion, u, k, ratio, flagged, u_test))
    return out[0], out[1]


#: Columns of positioner_drift.csv (docs/dataset.md), after positioner, method, reference.
MOTION_COLUMNS = COMPONENTS
