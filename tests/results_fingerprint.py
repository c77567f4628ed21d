"""Fingerprints of a results folder, for the test that a refactoring changes no result.

Each results file becomes a SHA-256 of its content in a canonical form: tables read with their
results schema, every float rounded to :data:`SIGNIFICANT` significant digits (far below any
metrological meaning: 1e-10 of a millimetre is 0.1 pm), written as CSV; run.json without what
names the clock, the paths or the installed versions. A refactoring that changes no number
leaves every fingerprint as it was, on any machine whose libraries agree to that precision.

Regenerate the reference after a change that is meant to change results:

    .venv/bin/python tests/results_fingerprint.py --update
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
import tempfile
from pathlib import Path
from typing import Any

import polars as pl

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "tests" / "data" / "results_fingerprints.json"
#: The datasets fingerprinted: the README's demo and the broken corpus's valid dataset.
DATASETS = (ROOT / "data" / "demo", ROOT / "tests" / "data" / "broken" / "valid")
SIGNIFICANT = 10
#: run.json keys that name the wall clock, the paths or the installed software of one run.
RUN_SPECIFIC = ("started_at", "finished_at", "timings_s", "results_dir", "software")


def rounded(value: Any) -> Any:
    """Floats to SIGNIFICANT significant digits, recursively through lists and dicts."""
    if isinstance(value, float):
        if not math.isfinite(value) or value == 0.0:
            return value
        return float(f"{value:.{SIGNIFICANT - 1}e}")
    if isinstance(value, list):
        return [rounded(v) for v in value]
    if isinstance(value, dict):
        return {k: rounded(v) for k, v in value.items()}
    return value


def canonical_table(frame: pl.DataFrame) -> bytes:
    floats = [name for name, dtype in frame.schema.items() if dtype == pl.Float64]
    frame = frame.with_columns(
        pl.col(name).map_elements(rounded, return_dtype=pl.Float64) for name in floats
    )
    return frame.write_csv().encode()


def canonical_run_json(text: bytes) -> bytes:
    record: dict[str, Any] = json.loads(text)
    for key in RUN_SPECIFIC:
        record.pop(key, None)
    record["dataset"].pop("path", None)
    return json.dumps(rounded(record), sort_keys=True).encode()


def fingerprints(results_dir: Path) -> dict[str, str]:
    """Relative path → SHA-256 of the canonical content, for every file of a results folder."""
    from pipelines.iotools.results import read_table

    out: dict[str, str] = {}
    for path in sorted(results_dir.rglob("*")):
        if not path.is_file():
            continue
        relative = path.relative_to(results_dir).as_posix()
        if relative == "run.json":
            content = canonical_run_json(path.read_bytes())
        elif path.suffix in (".csv", ".parquet"):
            content = canonical_table(read_table(path, relative))
        else:
            content = path.read_bytes()
        out[relative] = hashlib.sha256(content).hexdigest()
    return out


def run_all(out_dir: Path) -> dict[str, dict[str, str]]:
    """Run every dataset of :data:`DATASETS` without the report; dataset id → fingerprints."""
    from pipelines.run import run_dataset

    found: dict[str, dict[str, str]] = {}
    for dataset in DATASETS:
        outcome = run_dataset(dataset, out_dir)
        assert outcome.results_dir is not None, outcome.message
        found[outcome.dataset_id] = fingerprints(outcome.results_dir)
    return found


if __name__ == "__main__":
    if sys.argv[1:] != ["--update"]:
        sys.exit("usage: results_fingerprint.py --update")
    sys.path[0] = str(ROOT)  # not tests/, whose schemas/ folder would shadow the package
    with tempfile.TemporaryDirectory() as tmp:
        REFERENCE.write_text(json.dumps(run_all(Path(tmp)), indent=1, sort_keys=True) + "\n")
    print(f"wrote {REFERENCE.relative_to(ROOT)}")
