"""Planned calibration poses (docs/planning.md): Fisher information of the 5-DOF
point-to-plane model, D-optimal designs by exchange within every limit, rotations about the nominal
beam spot, a spread share for linearity, short hexapod moves, and validation poses that see lateral
errors.

Pure numpy: no files, no polars, no prefect (pipelines.iotools.plans reads requests and writes
plans; the CLI command is pipelines.cli.plan).
"""

from pipelines.planning.design import (
    PlanSettings,
    SensorNominal,
    SensorPlan,
    check_plan_limits,
    design_precision,
    plan_sensor,
)
from pipelines.planning.information import (
    NoiseModel,
    PredictedPrecision,
    fisher_information,
    predicted_precision,
)
from pipelines.planning.kinematics import (
    expected_readings_mm,
    reading_bounds_mm,
    translation_about_point_mm,
)
from pipelines.planning.limits import PlanError, PlanLimits

__all__ = [
    "NoiseModel",
    "PlanError",
    "PlanLimits",
    "PlanSettings",
    "PredictedPrecision",
    "SensorNominal",
    "SensorPlan",
    "check_plan_limits",
    "design_precision",
    "expected_readings_mm",
    "fisher_information",
    "plan_sensor",
    "predicted_precision",
    "reading_bounds_mm",
    "translation_about_point_mm",
]
