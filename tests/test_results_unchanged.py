"""A refactoring changes no result: the demo's and the valid dataset's results files have the
fingerprints recorded in tests/data/results_fingerprints.json (tests/results_fingerprint.py:
tables with their schema's dtypes, floats to 10 significant digits; run.json without clock,
paths and versions). A change meant to change results regenerates the reference and says so in
its commit: ``.venv/bin/python tests/results_fingerprint.py --update``."""

from __future__ import annotations

import json
from pathlib import Path

import polars as pl

from tests.results_fingerprint import REFERENCE, canonical_table, rounded, run_all


def test_results_files_are_as_recorded(tmp_path: Path) -> None:
    expected = json.loads(REFERENCE.read_text(encoding="utf-8"))
    found = run_all(tmp_path)
    assert sorted(found) == sorted(expected)
    for dataset_id, files in expected.items():
        assert sorted(found[dataset_id]) == sorted(files), dataset_id
        changed = [name for name, digest in files.items() if found[dataset_id][name] != digest]
        assert changed == [], f"{dataset_id}: these results files changed: {changed}"


def test_the_fingerprint_sees_a_change_at_the_tenth_digit_not_the_fifteenth() -> None:
    base = pl.DataFrame({"o_x_mm": [1.234567890123]})
    assert canonical_table(base) == canonical_table(base.with_columns(pl.col("o_x_mm") + 1e-14))
    assert canonical_table(base) != canonical_table(base.with_columns(pl.col("o_x_mm") + 1e-8))
    assert rounded({"a": [0.1 + 0.2]}) == {"a": [0.3]}
