"""One formatting rule for every number; the error budget of the paper's Section 5.3."""

from __future__ import annotations

import math
from typing import Any

import pytest

from pipelines.reporting.budget import error_budget, tracker_error_um
from pipelines.reporting.formatting import fmt, fmt_q, fmt_range, fmt_vector

ATOL_UM = 1e-9


@pytest.mark.parametrize(
    ("value", "kind", "text"),
    [
        (-9.8, "um", "-9.80"),
        (14.124999, "um", "14.12"),
        (43.3, "um", "43.30"),
        (-0.004, "um", "0.00"),  # no "-0.00"
        (-1680.8454, "mm", "-1680.845"),
        (0.30712345, "unit", "0.30712"),
        (0.03734, "deg", "0.0373"),
        (20, "count", "20"),
        (math.nan, "um", "—"),
        (None, "mm", "—"),
    ],
)
def test_fmt(value: float | None, kind: str, text: str) -> None:
    assert fmt(value, kind) == text  # type: ignore[arg-type]


def test_fmt_with_units() -> None:
    assert fmt_q(14.12, "um") == "14.12 µm"
    assert fmt_q(0.0373, "deg") == "0.0373°"
    assert fmt_q(math.nan, "um") == "—"
    assert fmt_vector([-0.1, 2.3, -1.0], "um") == "[-0.10 2.30 -1.00]"
    assert fmt_range(-57.7, 56.2, "um") == "-57.70 … 56.20"


def test_paper_budget_passes_linear_and_rss() -> None:
    """The paper: ±15 µm + ±57 µm = ±72 µm against ±76 µm."""
    budget = error_budget(15.0, tolerance_um=76.0, tracker_mpe_um=(15.0, 6.0), working_range_m=7.0)
    assert budget.tracker_um == pytest.approx(57.0, abs=ATOL_UM)
    assert budget.linear_um == pytest.approx(72.0, abs=ATOL_UM)
    assert budget.rss_um == pytest.approx(math.hypot(15.0, 57.0), abs=ATOL_UM)
    assert budget.linear_passes and budget.rss_passes


def test_budget_where_only_rss_passes() -> None:
    budget = error_budget(25.0, tolerance_um=76.0)
    assert budget.linear_um == pytest.approx(82.0, abs=ATOL_UM)
    assert not budget.linear_passes
    assert budget.rss_passes


def test_budget_without_tracker_is_the_monitoring_error() -> None:
    budget = error_budget(13.9, include_tracker=False)
    assert budget.tracker_um is None
    assert budget.linear_um == budget.rss_um == pytest.approx(13.9, abs=ATOL_UM)


def test_tracker_error_grows_with_range() -> None:
    assert tracker_error_um((15.0, 6.0), 0.0) == pytest.approx(15.0)
    assert tracker_error_um((15.0, 6.0), 10.0) == pytest.approx(75.0)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"monitoring_um": -1.0}, "monitoring_um must be finite and >= 0, got -1.0"),
        ({"monitoring_um": 1.0, "tolerance_um": 0.0}, "tolerance_um must be finite and > 0"),
        ({"monitoring_um": 1.0, "working_range_m": math.inf}, "working_range_m must be finite"),
    ],
)
def test_budget_rejects_bad_input(kwargs: dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        error_budget(**kwargs)
