"""Reading streams → 3-D microdisplacements and per-stage summaries (method.md §6).

numpy only: never imports polars or prefect, never touches files.
"""

from pipelines.monitoring.stages import (
    MonitoringResult,
    Stage,
    StageSummary,
    displacements_um,
    summarise_monitoring,
    summarise_statistics,
)

__all__ = [
    "MonitoringResult",
    "Stage",
    "StageSummary",
    "displacements_um",
    "summarise_monitoring",
    "summarise_statistics",
]
