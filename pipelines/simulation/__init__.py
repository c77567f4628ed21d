"""The digital twin: hexapod, calibration plane, sensors, tracker, CMM → dataset folders.

``simulate(SCENARIOS[name], seed)`` generates a dataset in memory; ``write_dataset(sim, folder)``
writes it in the dataset.md layout and its truth to ``<folder>.truth.json`` beside the folder.
"""

from pipelines.simulation.scenarios import NO_ERRORS, SCENARIOS, ErrorBudget, Scenario
from pipelines.simulation.twin import (
    PlannedPoses,
    SimulatedDataset,
    StationTruths,
    simulate,
    station_truths,
)
from pipelines.simulation.writer import truth_path, write_dataset

__all__ = [
    "NO_ERRORS",
    "SCENARIOS",
    "ErrorBudget",
    "PlannedPoses",
    "Scenario",
    "SimulatedDataset",
    "StationTruths",
    "simulate",
    "station_truths",
    "truth_path",
    "write_dataset",
]
