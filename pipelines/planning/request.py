"""A plan request (what `microdisp plan` read) and the whole plan of every sensor. Pure numpy.

PlanRequest holds the nominal sensors, the limits and the settings; make_plan designs the
calibration poses and validation poses of every sensor, the predicted precision of the plan and
of the paper's grid, and the predicted SD against the tilt cap (what a larger cap would buy).
"""

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from pipelines.planning.design import (
    PlanSettings,
    SensorNominal,
    SensorPlan,
    design_precision,
    plan_sensor,
    precision_at_cap,
)
from pipelines.planning.gcs import GcsSettings
from pipelines.planning.grid import paper_pose_grid
from pipelines.planning.information import PredictedPrecision
from pipelines.planning.limits import PlanLimits
from pipelines.planning.validation import ValidationPlan, plan_validation

#: Tilt caps of the "predicted SD against the tilt cap" curve [°].
CAP_CURVE_DEG = (0.3, 0.6, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0)
CAP_CURVE_POSES = 500  # the curve's designs use fewer poses and are scaled to n_poses


@dataclass(frozen=True)
class PlanRequest:
    """Everything a plan is made from.

    Attributes
    ----------
    dataset_id : str
        The request's [dataset] id.
    sensors : tuple of SensorNominal
    limits : PlanLimits
        The range in it is replaced per sensor by the sensor's own.
    settings : PlanSettings
    pivot_mm : array, shape (3,)
    repeats : int
        Calibration runs per sensor.
    nominal_source : str
        Where the nominal O/t came from ("sensors.csv" or a calibration.csv path).
    defaults_used : tuple of str
        Settings taken from defaults because the request did not give them.
    gcs : GcsSettings
        How plan.gcs drives the bench ([hexapod] pivot_axes, [gcs]).
    target_sd_um, target_t_deg : float or None
        Goals of one run ([plan]): the predicted SD across the beam [µm] and of t [°] a plan
        should reach; :func:`target_warnings` says when it does not.
    """

    dataset_id: str
    sensors: tuple[SensorNominal, ...]
    limits: PlanLimits
    settings: PlanSettings
    pivot_mm: NDArray[np.float64]
    repeats: int = 1
    nominal_source: str = "sensors.csv"
    defaults_used: tuple[str, ...] = ()
    gcs: GcsSettings = field(default_factory=GcsSettings)
    target_sd_um: float | None = None
    target_t_deg: float | None = None


@dataclass(frozen=True)
class CapCurve:
    """Predicted precision of one sensor's plan at each tilt cap (CAP_CURVE_DEG)."""

    caps_deg: tuple[float, ...]
    precision: tuple[PredictedPrecision, ...]


@dataclass(frozen=True)
class Plan:
    """The plan of every sensor of a request."""

    request: PlanRequest
    sensors: dict[str, SensorPlan]
    validation: dict[str, ValidationPlan]
    cap_curves: dict[str, CapCurve]


def sensor_limits(request: PlanRequest, nominal: SensorNominal) -> PlanLimits:
    """The request's limits with this sensor's reading range and, when the nominal states its
    own uncertainty, its error ball (SensorNominal.error_ball)."""
    limits = replace(request.limits, range_mm=nominal.range_mm)
    if nominal.error_ball is not None:
        origin_error_mm, direction_error_deg = nominal.error_ball
        limits = replace(
            limits, origin_error_mm=origin_error_mm, direction_error_deg=direction_error_deg
        )
    return limits


def make_plan(request: PlanRequest, *, cap_curve: bool = True) -> Plan:
    """Plan every sensor of the request (calibration, validation, cap curve)."""
    plans: dict[str, SensorPlan] = {}
    validation: dict[str, ValidationPlan] = {}
    curves: dict[str, CapCurve] = {}
    for nominal in request.sensors:
        limits = sensor_limits(request, nominal)
        plans[nominal.sensor_id] = plan_sensor(nominal, request.settings, limits, request.pivot_mm)
        if request.settings.n_validation_poses > 0:
            validation[nominal.sensor_id] = plan_validation(
                nominal,
                limits,
                request.pivot_mm,
                n_poses=request.settings.n_validation_poses,
                readings_per_pose=request.settings.validation_readings_per_pose,
                noise=request.settings.noise,
            )
        if cap_curve:
            curves[nominal.sensor_id] = _cap_curve(request, nominal, limits)
    return Plan(request, plans, validation, curves)


#: The design (planning/design.py) puts weight on the window's extremes, replicated; there the
#: paper's weighted fit throws away information in its dead band (an independent twin study: its
#: RMS 0.75–0.87 × the unweighted fit's precision). The method to use on a planned design.
RECOMMENDED_METHOD = "robust"


def target_warnings(plan: Plan) -> dict[str, list[str]]:
    """Per sensor, the goals ([plan] target_sd_um, target_t_deg) its prediction misses, after
    the note of an error ball capped at the request's (SensorNominal.ball_note).

    The prediction checked is the worse of the plan at the nominal and at the edge of the
    error ball (``worst_precision``): the goal must hold for any sensor the plan is robust to.
    """
    request = plan.request
    notes = {n.sensor_id: n.ball_note for n in request.sensors if n.ball_note}
    out: dict[str, list[str]] = {}
    for sid, sp in plan.sensors.items():
        misses: list[str] = [notes[sid]] if sid in notes else []
        across = max(sp.precision.sd_across_um, sp.worst_precision.sd_across_um)
        t_deg = max(sp.precision.sd_direction_deg, sp.worst_precision.sd_direction_deg)
        if request.target_sd_um is not None and across > request.target_sd_um:
            misses.append(
                f"sensor {sid}: predicted SD across the beam {across:.2f} µm misses the target "
                f"{request.target_sd_um} µm ([plan] target_sd_um): more poses, a larger tilt "
                "cap, or a second stage planned with --nominal"
            )
        if request.target_t_deg is not None and t_deg > request.target_t_deg:
            misses.append(
                f"sensor {sid}: predicted SD of t {t_deg:.3f}° misses the target "
                f"{request.target_t_deg}° ([plan] target_t_deg)"
            )
        out[sid] = misses
    return out


def _cap_curve(request: PlanRequest, nominal: SensorNominal, limits: PlanLimits) -> CapCurve:
    """Plans at each cap with CAP_CURVE_POSES poses, their SD scaled to the plan's pose count."""
    # A coarser candidate set than the plan's: the curve shows the trend, not the design.
    small = replace(
        request.settings,
        n_poses=min(CAP_CURVE_POSES, request.settings.n_poses),
        tilt_grid_points=5,
        reading_levels=3,
    )
    scale = np.sqrt(small.n_poses / request.settings.n_poses)
    caps = tuple(c for c in CAP_CURVE_DEG if c <= min(limits.tilt_limits_deg[:2]))
    points = []
    for cap in caps:
        p = precision_at_cap(nominal, small, limits, request.pivot_mm, cap)
        points.append(
            PredictedPrecision(
                sd_origin_um=p.sd_origin_um * scale,
                sd_direction_deg=p.sd_direction_deg * scale,
                sd_across_um=p.sd_across_um * scale,
                covariance=p.covariance * scale**2,
                n_samples=request.settings.n_poses,
            )
        )
    return CapCurve(caps, tuple(points))


def grid_precision(request: PlanRequest, nominal: SensorNominal) -> PredictedPrecision:
    """The paper's grid at the plan's sample count, for this sensor."""
    return design_precision(
        paper_pose_grid(),
        nominal,
        request.pivot_mm,
        request.settings.noise,
        n_samples=request.settings.n_poses,
    )
