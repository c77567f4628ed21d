"""Calibration of a proximity sensor's O and t from hexapod poses of a plane (Eqs. 13–22).

Pure numpy: no files, no polars, no prefect.
"""

from pipelines.calibration.calibrate import MIN_SAMPLES, calibrate
from pipelines.calibration.constraint import ConstraintSystem, tangent_basis
from pipelines.calibration.observability import check_observability
from pipelines.calibration.poses import pose_planes
from pipelines.calibration.result import CalibrationResult, Method
from pipelines.calibration.solver import SolverSettings
from pipelines.calibration.start import linear_start
from pipelines.calibration.weights import HistogramWeights, histogram_weights

__all__ = [
    "MIN_SAMPLES",
    "CalibrationResult",
    "ConstraintSystem",
    "HistogramWeights",
    "Method",
    "SolverSettings",
    "calibrate",
    "check_observability",
    "histogram_weights",
    "linear_start",
    "pose_planes",
    "tangent_basis",
]
