"""Figures drawn in worker processes give the same sections as drawn in this process."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipelines.iotools import read_results
from pipelines.reporting.blocks import Figure
from pipelines.reporting.facts import gather_facts
from pipelines.reporting.render import PARALLEL_MIN_SENSORS, build_sections, figure_workers


@pytest.mark.slow
def test_parallel_figures_give_the_same_sections(full_results: Path) -> None:
    facts = gather_facts(read_results(full_results, require_run_json=False), None)
    here = build_sections(facts, workers=1)
    pooled = build_sections(facts, workers=2)
    assert [s.title for s in pooled] == [s.title for s in here]
    figures_here = [b for s in here for b in s.blocks if isinstance(b, Figure)]
    figures_pooled = [b for s in pooled for b in s.blocks if isinstance(b, Figure)]
    assert [f.name for f in figures_pooled] == [f.name for f in figures_here]
    assert len(figures_here) == 4
    for a, b in zip(figures_here, figures_pooled, strict=True):
        assert a.caption == b.caption
        assert a.svg.count("<text") == b.svg.count("<text")
        assert (a.print_svg or "").count("<image") == (b.print_svg or "").count("<image")


def test_small_reports_draw_their_figures_in_this_process(full_results: Path) -> None:
    facts = gather_facts(read_results(full_results, require_run_json=False), None)
    assert len(facts.sensors) < PARALLEL_MIN_SENSORS
    assert figure_workers(facts) == 1
