"""Settings of a nightly run: readiness rule, history window, drift thresholds.

Every number here is a setting with a unit in its name; docs/operations.md justifies the defaults.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

Readiness = Literal["settle", "marker"]

READY_MARKER = "READY"
"""Name of the marker file the acquisition side writes last when ``readiness="marker"``."""

#: Datasets :func:`pipelines.nightly.runner.run_nightly` processes at once unless told
#: (``microdisp nightly`` and the nightly flow default to :data:`CLI_MAX_DATASETS`); 1 is the
#: sequential run.
DEFAULT_MAX_DATASETS = 1
CLI_MAX_DATASETS = 2


@dataclass(frozen=True)
class NightlySettings:
    """Settings of one nightly run.

    Parameters
    ----------
    readiness
        ``"settle"`` (default): a dataset folder is ready when its manifest parses, its required
        files exist and no file changed (size, mtime) across ``settle_seconds``. ``"marker"``: it
        is ready when a ``READY`` file exists in it (written last by the acquisition side) and its
        manifest parses; no waiting.
    settle_seconds
        Settle interval of the settle rule [s]. One wait covers every candidate folder.
    force
        Reprocess every ready dataset, even one already recorded for the same content hash.
    retry_failed
        Reprocess datasets whose previous run failed (exit code 1 or an exception) with the same
        content hash. Without it a failed delivery is reported, not retried, until it changes.
    median_window
        N: the drift reference "median" is the component-wise median over the last N earlier
        runs of the sensor (one per dataset id).
    history_rows
        How many earlier runs ``details/history.csv`` lists per sensor, method and frame.
    drift_methods
        Calibration methods whose parameters are compared: every method of a run (the
        paper's weighted and unweighted, and robust), the same as ``pipelines.run.record.METHODS``
        (spelt out here so that importing the settings does not import the pipeline; a test
        keeps the two equal).
    drift_k
        k in ``threshold = max(floor, k × pooled repeatability SD)`` [-].
    floor_o_um
        Floor of the O-shift threshold [µm].
    floor_t_deg
        Floor of the t-shift threshold [deg].
    """

    readiness: Readiness = "settle"
    settle_seconds: float = 30.0
    force: bool = False
    retry_failed: bool = False
    median_window: int = 5
    history_rows: int = 30
    drift_methods: tuple[str, ...] = ("weighted", "unweighted", "robust")
    drift_k: float = 3.0
    floor_o_um: float = 10.0
    floor_t_deg: float = 0.07

    def __post_init__(self) -> None:
        if self.readiness not in ("settle", "marker"):
            raise ValueError(f"readiness must be 'settle' or 'marker', got {self.readiness!r}")
        if not self.settle_seconds >= 0.0:
            raise ValueError(f"settle_seconds must be >= 0 s, got {self.settle_seconds!r}")
        if self.median_window < 1:
            raise ValueError(f"median_window must be >= 1, got {self.median_window!r}")
        if self.history_rows < 1:
            raise ValueError(f"history_rows must be >= 1, got {self.history_rows!r}")
        if not self.drift_k > 0.0:
            raise ValueError(f"drift_k must be > 0, got {self.drift_k!r}")
        if not (self.floor_o_um >= 0.0 and self.floor_t_deg >= 0.0):
            raise ValueError(
                f"threshold floors must be >= 0, got floor_o_um={self.floor_o_um!r}, "
                f"floor_t_deg={self.floor_t_deg!r}"
            )

    def as_dict(self) -> dict[str, Any]:
        """Return the settings as a JSON-ready dict (tuples become lists)."""
        return {
            key: list(value) if isinstance(value, tuple) else value
            for key, value in dataclasses.asdict(self).items()
        }
