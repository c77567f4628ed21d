"""Positioners: their translation or rigid motion from the several sensors watching each one,
temperature-compensated, with its uncertainty (method.md §9). Pure numpy, no I/O."""

from pipelines.positioners.budget import (
    SOURCES,
    MotionEstimate,
    SensorInputs,
    estimate,
    predicted_u,
)
from pipelines.positioners.model import (
    COMPONENTS,
    MAX_CONDITION,
    MAX_GDOP,
    Layout,
    LayoutError,
    Model,
    SensorGeometry,
    Solution,
    check_layout,
    design_matrix,
    disagreeing_sensor,
    model_for,
    solve,
)
from pipelines.positioners.temperature import (
    DEFAULT_TEMPERATURE_U_K,
    ThermalSensor,
    series_temperature_rise_k,
    stage_temperature_rise_k,
    thermal_offset_um,
)

__all__ = [
    "COMPONENTS",
    "DEFAULT_TEMPERATURE_U_K",
    "MAX_CONDITION",
    "MAX_GDOP",
    "SOURCES",
    "Layout",
    "LayoutError",
    "Model",
    "MotionEstimate",
    "SensorGeometry",
    "SensorInputs",
    "Solution",
    "ThermalSensor",
    "check_layout",
    "design_matrix",
    "disagreeing_sensor",
    "estimate",
    "model_for",
    "predicted_u",
    "series_temperature_rise_k",
    "solve",
    "stage_temperature_rise_k",
    "thermal_offset_um",
]
