"""At many sensors report.pdf prints the detail tables of the sensors that need a look and says
where the rest is; report.html keeps every sensor (pipelines/reporting/capping.py)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import polars as pl
import pytest

from pipelines.reporting import capping
from pipelines.reporting.render import build_documents


def _groups_of(html: str, table_id: str) -> list[str]:
    """The sensors of a table's row groups (first header cell of each <tbody>)."""
    match = re.search(rf'<table id="{table_id}".*?</table>', html, flags=re.S)
    assert match, f"{table_id} not in the document"
    return re.findall(r'<tbody class="group">\s*<tr><th scope="row">([^<]+)</th>', match.group(0))


def test_pdf_prints_the_worst_sensors_detail_rows_html_keeps_all(
    run_results: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(capping, "MAX_PRINTED_SENSORS", 1)
    html, pdf_source, _ = build_documents(run_results)
    holes = pl.read_csv(run_results / "details" / "registration.csv")
    rms_um = {
        str(sensor): math.sqrt(float((own["residual_um"] ** 2).mean()))
        for (sensor,), own in holes.group_by("sensor_id")
    }
    worst = max(rms_um, key=lambda s: rms_um[s])
    assert sorted(_groups_of(html, "table-registration")) == sorted(rms_um)  # both sensors
    assert _groups_of(pdf_source, "table-registration") == [worst]
    assert "Printed here: the 1 of 2 sensors with the largest station RMS" in pdf_source
    assert "Printed here" not in html

    budget = pl.read_csv(run_results / "details" / "uncertainty_budget.csv").filter(
        (pl.col("repeat") == -1)
        & (pl.col("method") == "weighted")
        & (pl.col("source") == "combined")
    )
    frame = "wcs" if "wcs" in budget["frame"].to_list() else "cpcs"
    combined = {
        str(r["sensor_id"]): math.hypot(r["u_o_x_um"], r["u_o_y_um"], r["u_o_z_um"])
        for r in budget.filter(pl.col("frame") == frame).iter_rows(named=True)
    }
    largest = max(combined, key=lambda s: combined[s])
    smallest = min(combined, key=lambda s: combined[s])
    assert f'id="table-budget-{largest}"' in pdf_source
    assert f'id="table-budget-{smallest}"' not in pdf_source
    assert f'id="table-budget-{smallest}"' in html and f'id="table-budget-{largest}"' in html
    assert (
        "Printed here: the 1 of 2 sensors with the largest combined U(O); the others are in "
        "report.html and details/uncertainty_budget.csv." in pdf_source
    )
    assert len(_groups_of(pdf_source, "table-pose-design")) == 1
    assert len(_groups_of(html, "table-pose-design")) == 2


def test_nothing_is_left_out_below_the_cap(run_results: Path) -> None:
    html, pdf_source, _ = build_documents(run_results)
    assert "Printed here" not in pdf_source
    for table in ("table-registration", "table-pose-design"):
        assert _groups_of(pdf_source, table) == _groups_of(html, table)
