"""run.json of a real run: every key is documented in docs/dataset.md, and it records the
version of every library that shaped the result."""

from __future__ import annotations

import json
import re
from importlib import metadata
from pathlib import Path
from typing import Any

import pytest

from pipelines.run import run_dataset
from pipelines.run.run_json import LIBRARIES

VALID = Path(__file__).parent / "data" / "broken" / "valid"
DOC = Path(__file__).resolve().parents[1] / "docs" / "dataset.md"


def documented_keys() -> dict[str, str]:
    """run.json key → the text of its row in docs/dataset.md's run.json table."""
    text = DOC.read_text(encoding="utf-8")
    section = text.split("### `run.json`", 1)[1].split("\n#", 1)[0]
    rows: dict[str, str] = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 2 and cells[0].startswith("`"):
            for key in re.findall(r"`([a-z_]+)`", cells[0]):
                rows[key] = cells[1]
    return rows


@pytest.fixture(scope="module")
def run_record(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("runjson")
    outcome = run_dataset(VALID, out)
    assert outcome.results_dir is not None
    record: dict[str, Any] = json.loads((outcome.results_dir / "run.json").read_text("utf-8"))
    return record


def test_every_run_json_key_is_documented(run_record: dict[str, Any]) -> None:
    rows = documented_keys()
    hint = "document it in docs/dataset.md, table under ### `run.json`"
    assert not set(run_record) - set(rows), (
        f"undocumented keys {set(run_record) - set(rows)}: {hint}"
    )
    assert not set(rows) - set(run_record), (
        f"documented keys not written: {set(rows) - set(run_record)}"
    )
    nested: list[tuple[str, dict[str, Any]]] = [
        ("dataset", run_record["dataset"]),
        ("software", run_record["software"]),
        ("settings", run_record["settings"]),
        ("timings_s", run_record["timings_s"]),
        ("monitoring", run_record["monitoring"]),
        *(("sensors", entry) for entry in run_record["sensors"].values()),
        *(("quarantine", entry) for entry in run_record["quarantine"]),
    ]
    missing = sorted(
        {f"{key}.{sub}" for key, value in nested for sub in value if f"`{sub}`" not in rows[key]}
    )
    assert not missing, f"sub-keys {missing} are not documented: {hint}"


def test_software_names_every_library_that_shaped_the_result(run_record: dict[str, Any]) -> None:
    software = run_record["software"]
    assert software["name"] == "microdisp"
    required = [key for key in LIBRARIES if key != "open3d"]  # open3d: optional extra
    assert [k for k in required if k not in software] == []
    for key in required:
        distribution = LIBRARIES[key]
        assert isinstance(distribution, str)
        assert software[key] == metadata.version(distribution)
    import numpy
    import polars
    import scipy

    assert (software["numpy"], software["scipy"], software["polars"]) == (
        numpy.__version__,
        scipy.__version__,
        polars.__version__,
    )


def test_results_dir_is_relative_to_out(run_record: dict[str, Any]) -> None:
    assert run_record["results_dir"] == run_record["dataset"]["id"]
