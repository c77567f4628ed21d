"""The only code that reads dataset files and reads or writes result files.

- :func:`read_dataset` — a dataset folder (dataset.md) → :class:`Dataset`; structural faults raise
  :class:`~pipelines.errors.InputError`, bad rows go to :attr:`Dataset.quarantine`.
- :func:`dataset_content_hash` — the same content hash, without parsing any table.
- Results: :func:`write_table`, :func:`write_json`, :func:`write_quarantine`,
  :func:`atomic_results_dir`; reading back: :func:`read_results` (one folder),
  :func:`read_table` (one typed results table), :func:`read_run_json`.
"""

from pipelines.iotools.dataset import Dataset, SensorSpec, read_dataset, read_layout
from pipelines.iotools.files import dataset_content_hash, resolve_input_files
from pipelines.iotools.manifest import Manifest, parse_manifest
from pipelines.iotools.planes import PlaneSource
from pipelines.iotools.results import (
    ResultsFolder,
    atomic_results_dir,
    read_results,
    read_run_json,
    read_table,
    write_json,
    write_quarantine,
    write_table,
)
from pipelines.iotools.tables import QuarantinedRows

__all__ = [
    "Dataset",
    "Manifest",
    "PlaneSource",
    "QuarantinedRows",
    "ResultsFolder",
    "SensorSpec",
    "atomic_results_dir",
    "dataset_content_hash",
    "parse_manifest",
    "read_dataset",
    "read_layout",
    "read_results",
    "read_run_json",
    "read_table",
    "resolve_input_files",
    "write_json",
    "write_quarantine",
    "write_table",
]
