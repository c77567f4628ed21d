"""Write a simulated dataset as a folder in the dataset.md layout, and its truth beside it.

CSV tables go through polars' writer, whose float formatting is the shortest representation
that round-trips (full float64 precision). dataset.toml is written by hand (tomllib only reads).
The truth goes to ``<folder>.truth.json`` in the folder's parent, never inside the dataset.
The same SimulatedDataset always gives byte-identical files.
"""

import json
import math
from pathlib import Path
from typing import Any

from pipelines.simulation.twin import SimulatedDataset

#: Every file the twin may write inside a dataset folder; `overwrite=True` removes only these.
LAYOUT_FILES: tuple[str, ...] = (
    "dataset.toml",
    "sensors.csv",
    "calibration/poses.csv",
    "calibration/poses.parquet",
    "calibration/plane.csv",
    "calibration/plane_points.csv",
    "calibration/datum_holes.csv",
    "tracker/datum_holes.csv",
    "validation/planes.csv",
    "validation/readings.csv",
    "monitoring/distances.csv",
    "monitoring/stages.csv",
    "monitoring/temperatures.csv",
    "positioners.csv",
)


def truth_path(folder: Path) -> Path:
    """Where the truth of the dataset in ``folder`` lives: ``<parent>/<name>.truth.json``."""
    resolved = Path(folder).resolve()
    return resolved.parent / f"{resolved.name}.truth.json"


def write_dataset(sim: SimulatedDataset, folder: Path, *, overwrite: bool = False) -> Path:
    """Write ``sim`` into ``folder`` (dataset.md layout) and its truth beside the folder.

    Parameters
    ----------
    sim : SimulatedDataset
        Output of :func:`pipelines.simulation.twin.simulate`.
    folder : Path
        Dataset folder; created if absent.
    overwrite : bool
        Allow a non-empty folder: the twin's own layout files in it are removed first (nothing
        else is touched). Without it a non-empty folder raises FileExistsError.

    Returns
    -------
    Path
        The dataset folder.
    """
    folder = Path(folder)
    if folder.exists() and any(folder.iterdir()):
        if not overwrite:
            raise FileExistsError(
                f"dataset folder {folder} is not empty; pass overwrite=True to replace it"
            )
        for name in LAYOUT_FILES:
            (folder / name).unlink(missing_ok=True)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "dataset.toml").write_text(toml_text(sim.manifest), encoding="utf-8")
    for relpath, table in sim.tables.items():
        if relpath not in LAYOUT_FILES:
            raise ValueError(f"table {relpath!r} is not part of the dataset layout")
        path = folder / relpath
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".parquet":
            table.write_parquet(path, statistics=False)
        else:
            table.write_csv(path)
    truth_path(folder).write_text(
        json.dumps(sim.truth, indent=2, allow_nan=False, ensure_ascii=False) + "\n",
        encoding="utf-8",
    )
    return folder


def toml_text(manifest: dict[str, dict[str, Any]]) -> str:
    """Serialise a two-level manifest (tables of scalars and flat lists) as TOML."""
    lines: list[str] = []
    for table, entries in manifest.items():
        if lines:
            lines.append("")
        lines.append(f"[{table}]")
        lines.extend(f"{key} = {_toml_value(value)}" for key, value in entries.items())
    return "\n".join(lines) + "\n"


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"TOML manifest values must be finite, got {value!r}")
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # a valid TOML basic string
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} {value!r} to dataset.toml")
