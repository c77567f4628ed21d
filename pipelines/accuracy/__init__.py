"""Projection errors, box statistics, hold-out accuracy and repeatability (method.md §7).

numpy only: never imports polars or prefect, never touches files.
"""

from pipelines.accuracy.boxstats import BoxStats, box_stats
from pipelines.accuracy.holdout import holdout_errors_um, robust_holdout_errors_um
from pipelines.accuracy.projection import projection_errors_um
from pipelines.accuracy.repeatability import Repeatability, repeatability

__all__ = [
    "BoxStats",
    "Repeatability",
    "box_stats",
    "holdout_errors_um",
    "projection_errors_um",
    "repeatability",
    "robust_holdout_errors_um",
]
