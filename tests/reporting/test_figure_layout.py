"""Report figures have fixed margins (no layout engine): every text stays on the canvas and off
the other panels, and a figure draws at most MAX_FIGURE_SENSORS sensors, saying so."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.text import Text
from matplotlib.transforms import Bbox

from pipelines.iotools import read_results
from pipelines.reporting import capping
from pipelines.reporting.blocks import Figure as FigureBlock
from pipelines.reporting.facts import epsilon_by_sensor, gather_facts
from pipelines.reporting.figures import drift_figure, monitoring_figure
from pipelines.reporting.render import build_sections, pending_figures

SLACK_PX = 0.5  # at 100 dpi: 0.005 in, rounding of text extents


def _texts(ax: Axes) -> list[Text]:
    """The texts an axes draws: titles, labels, the tick labels it shows, offsets, annotations."""
    texts: list[Text] = [ax.title, ax._left_title, ax._right_title, *ax.texts]  # type: ignore[attr-defined]
    for axis in ax._axis_map.values():  # type: ignore[attr-defined]
        texts += [axis.label, axis.get_offset_text()]
        for tick in axis._update_ticks():  # the ticks this draw shows
            texts += [tick.label1, tick.label2]
    return [t for t in texts if t.get_visible() and t.get_text().strip()]


def _panels(figure: Figure) -> list[tuple[Bbox, list[Bbox]]]:
    """Per visible panel (secondary axes with their parent): its plot area and text boxes."""
    renderer = FigureCanvasAgg(figure).get_renderer()
    figure.draw(renderer)
    panels = []
    for ax in figure.axes:
        if not ax.get_visible():
            continue
        boxes = [t.get_window_extent(renderer) for a in (ax, *ax.child_axes) for t in _texts(a)]
        panels.append((ax.bbox, boxes))
    return panels


def _layout_problems(name: str, figure: Figure) -> list[str]:
    canvas = figure.bbox.padded(SLACK_PX)
    panels = _panels(figure)
    problems = [
        f"{name}: panel {i} has a text outside the canvas at {box.bounds}"
        for i, (_, boxes) in enumerate(panels)
        for box in boxes
        if not (canvas.contains(box.x0, box.y0) and canvas.contains(box.x1, box.y1))
    ]
    for i, (_, boxes) in enumerate(panels):
        for j, (area, other_boxes) in enumerate(panels):
            if i == j:
                continue
            for box in boxes:
                inner = box.padded(-SLACK_PX)
                if inner.overlaps(area) or any(inner.overlaps(b) for b in other_boxes):
                    problems.append(f"{name}: a text of panel {i} overlaps panel {j}")
    return problems


def _report_figures(folder: Path) -> dict[str, Figure]:
    facts = gather_facts(read_results(folder, require_run_json=False), None)
    return {b.name: b.drawing for b in pending_figures(build_sections(facts))}  # type: ignore[misc]


def test_report_figures_keep_their_texts_on_the_canvas_and_apart(
    full_results: Path, run_results: Path
) -> None:
    figures = _report_figures(full_results) | _report_figures(run_results)
    assert {"fig-distributions", "fig-residuals", "fig-accuracy", "fig-monitoring"} <= set(figures)
    assert "fig-robust-residuals" in figures
    for name, figure in figures.items():
        assert figure.get_layout_engine() is None, name  # fixed margins, nothing to lay out
    assert [p for name, f in figures.items() for p in _layout_problems(name, f)] == []


def test_many_positioners_and_the_history_keep_their_texts_apart() -> None:
    rng = np.random.default_rng(5)
    time_s = np.arange(0.0, 600.0, 2.0)
    series = pl.concat(
        pl.DataFrame(
            {
                "sensor_id": f"S{k}",
                "positioner": f"Positioner {k}",
                "time_s": time_s,
                "offset_um": rng.normal(0.0, 20.0, time_s.size) * (k + 1),
            }
        )
        for k in range(9)  # more than six positioners: two columns
    )
    stages = pl.DataFrame({"stage": ["A", "B"], "start_s": [0.0, 300.0], "end_s": [290.0, 600.0]})
    monitoring, _, _ = monitoring_figure(series, stages, [f"S{k}" for k in range(9)])
    runs = range(6)
    history = pl.DataFrame(
        [
            {
                "run_id": f"r{run}",
                "finished_at": f"2026-11-2{run}T02:00:00Z",
                "sensor_id": sensor,
                "method": method,
                "frame": "wcs",
                "o_x_mm": -1680.0 + 0.002 * run,
                "o_y_mm": -748.0 - 0.001 * run,
                "o_z_mm": 123.8,
                "t_x": 0.001 * run,
                "t_y": 1.0,
                "t_z": 0.0,
                "u_o_x_um": 20.0,
                "u_o_y_um": 15.0,
                "u_o_z_um": 3.0,
                "u_t_deg": 0.5,
            }
            for run in runs
            for sensor in ("SP1", "AP1", "HP2")
            for method in ("weighted", "robust")
        ]
    )
    drift, _ = drift_figure(history, ["SP1", "AP1", "HP2"], ("weighted", "robust"), "wcs")
    assert monitoring is not None and drift is not None
    assert _layout_problems("monitoring", monitoring) + _layout_problems("drift", drift) == []


def test_a_figure_draws_at_most_the_cap_the_worst_fits_first(
    full_results: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    facts = gather_facts(read_results(full_results, require_run_json=False), None)
    epsilon_um = epsilon_by_sensor(facts)
    worst = sorted(facts.ok_sensors, key=lambda s: -epsilon_um[s])[:3]
    monkeypatch.setattr(capping, "MAX_FIGURE_SENSORS", 3)
    assert capping.figure_sensors(facts, facts.ok_sensors) == [
        s for s in facts.ok_sensors if s in worst
    ]  # the three largest ε, in report order
    sections = {s.name: s for s in build_sections(facts)}
    (block,) = sections["distributions"].blocks
    assert isinstance(block, FigureBlock) and isinstance(block.drawing, Figure)
    drawn = [ax.get_title() for ax in block.drawing.axes if ax.get_visible() and ax.get_title()]
    assert sorted(drawn) == sorted(worst)
    assert "3 of 6 sensors drawn (at most 3: those with warnings first" in block.caption
