"""Figures: methods stay distinct in greyscale; SVG is deterministic and self-contained."""

from __future__ import annotations

import io
from collections import defaultdict
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import FixedLocator
from pypdf import PdfReader

from pipelines.iotools import ResultsFolder, read_results
from pipelines.reporting.drawing import dense_artists, draw_figure, to_pdf, to_svg
from pipelines.reporting.figures import (
    accuracy_figure,
    method_of,
    monitoring_figure,
    reading_distribution_figure,
    residual_figure,
)
from pipelines.reporting.style import METHOD_STYLES, method_style, mpl_text

SENSORS = ["SP1", "AP1", "AP2", "HP1", "HP2", "SP2"]
MIN_LUMINANCE_GAP = 0.2  # on 0..1: weighted vs unweighted colours must differ in grey


def _luminance(color: str) -> float:
    red, green, blue = to_rgb(color)
    return 0.299 * red + 0.587 * green + 0.114 * blue


def _signatures(figure: Figure) -> dict[str, set[tuple[str, ...]]]:
    """Per method: the (kind, marker, linestyle, hatch) of each tagged artist."""
    found: dict[str, set[tuple[str, ...]]] = defaultdict(set)
    for artist in figure.findobj():
        method = method_of(artist)
        if method is None:
            continue
        if isinstance(artist, Line2D):
            found[method].add(("line", str(artist.get_marker()), str(artist.get_linestyle())))
        elif isinstance(artist, Patch):
            found[method].add(("patch", "", str(artist.get_hatch())))
    return found


def _table(frame: pl.DataFrame | None) -> pl.DataFrame:
    assert frame is not None, "the full fixture writes every table"
    return frame


@pytest.fixture(scope="module")
def tables(full_results: Path) -> ResultsFolder:
    return read_results(full_results, require_run_json=False)


def test_method_colours_differ_in_greyscale() -> None:
    weighted, unweighted = METHOD_STYLES["weighted"], METHOD_STYLES["unweighted"]
    assert abs(_luminance(weighted.color) - _luminance(unweighted.color)) > MIN_LUMINANCE_GAP
    assert weighted.marker != unweighted.marker
    assert weighted.linestyle != unweighted.linestyle
    assert weighted.hatch != unweighted.hatch


def test_extra_methods_get_distinct_styles() -> None:
    methods = ("weighted", "unweighted", "robust", "huber")
    styles = [method_style(m, methods) for m in methods]
    assert len({s.marker for s in styles}) == len(methods)
    assert len({s.hatch for s in styles}) == len(methods)


@pytest.mark.parametrize("build", ["residuals", "accuracy"])
def test_every_method_figure_separates_methods_without_colour(
    tables: ResultsFolder, build: str
) -> None:
    if build == "residuals":
        figure, _, _ = residual_figure(_table(_table(tables.samples)), SENSORS, {})
    else:
        figure = accuracy_figure(_table(_table(tables.accuracy)), SENSORS)
    assert figure is not None
    signatures = _signatures(figure)
    assert set(signatures) == {"weighted", "unweighted"}
    assert signatures["weighted"].isdisjoint(signatures["unweighted"])
    if build == "accuracy":  # boxes hatched differently, medians dashed differently
        hatches = {m: {s[2] for s in sigs if s[0] == "patch"} for m, sigs in signatures.items()}
        assert hatches["weighted"].isdisjoint(hatches["unweighted"])


def test_residual_subsampling_is_bounded_and_reported(tables: ResultsFolder) -> None:
    figure, plotted, available = residual_figure(
        _table(_table(tables.samples)), SENSORS, {"SP1": 3.0}
    )
    assert figure is not None
    assert available == 6 * 2 * 441
    assert plotted == 6 * 2 * 120


def test_monitoring_sensors_on_one_positioner_differ_in_line_style(tables: ResultsFolder) -> None:
    series = _table(tables.monitoring_series).with_columns(
        pl.when(pl.col("sensor_id") == "AP2")
        .then(pl.lit("AP 1"))
        .otherwise(pl.col("positioner"))
        .alias("positioner")
    )
    figure, plotted, available = monitoring_figure(series, tables.stages, SENSORS)
    assert figure is not None
    assert plotted < available
    panel = next(ax for ax in figure.axes if "AP 1" in ax.get_ylabel())
    styles = {
        line.get_label(): line.get_linestyle()
        for line in panel.get_lines()
        if line.get_label() in ("AP1", "AP2")
    }
    assert len(styles) == 2 and len(set(styles.values())) == 2
    assert len(figure.axes) == 5  # AP1 and AP2 share a panel


def test_monitoring_envelope_keeps_extremes(tables: ResultsFolder) -> None:
    figure, _, _ = monitoring_figure(
        _table(_table(tables.monitoring_series)), tables.stages, ["SP1"]
    )
    assert figure is not None
    line = next(line for line in figure.axes[0].get_lines() if line.get_label() == "SP1")
    offsets = _table(tables.monitoring_series).filter(pl.col("sensor_id") == "SP1")["offset_um"]
    drawn_um = np.asarray(line.get_ydata(), dtype=float)
    assert drawn_um.max() == pytest.approx(offsets.to_numpy().max())
    assert drawn_um.min() == pytest.approx(offsets.to_numpy().min())


def test_svg_is_deterministic_and_ids_are_prefixed(tables: ResultsFolder) -> None:
    figure = accuracy_figure(_table(_table(tables.accuracy)), SENSORS)
    again = accuracy_figure(_table(_table(tables.accuracy)), SENSORS)
    assert figure is not None and again is not None
    first, second = to_svg(figure, "fig-a"), to_svg(again, "fig-a")
    assert first == second
    assert first.startswith("<svg ")
    assert 'id="figure_1"' not in first and 'id="fig-a-figure_1"' in first
    assert "<script" not in first


def test_distribution_figure_has_weight_axis(tables: ResultsFolder) -> None:
    figure = reading_distribution_figure(_table(_table(tables.bins)), SENSORS)
    assert figure is not None
    labels = [child.get_ylabel() for ax in figure.axes for child in ax.child_axes]
    assert labels.count("weight λ = c/max c") == len(SENSORS)


def test_dollar_signs_do_not_trigger_mathtext() -> None:
    assert mpl_text("cost $5 and $6") == r"cost \$5 and \$6"


def test_no_data_gives_no_figure(tables: ResultsFolder) -> None:
    empty = _table(tables.accuracy).clear()
    assert accuracy_figure(empty, SENSORS) is None
    assert residual_figure(_table(tables.samples).clear(), SENSORS, {})[0] is None


def test_pdf_variant_rasterises_dense_points_but_keeps_axes_and_text_vector(
    tables: ResultsFolder,
) -> None:
    figure, _, _ = residual_figure(_table(tables.samples), SENSORS, {"SP1": 3.0})
    assert figure is not None
    n_dense = len(dense_artists(figure))
    assert n_dense == 6 * 2  # one point set per sensor and method (120 points each)
    page = PdfReader(io.BytesIO(to_pdf(figure))).pages[0]
    # matplotlib draws consecutive rasterised artists as one image: one per panel
    assert len(page.images) == len({artist.axes for artist in dense_artists(figure)})
    text = page.extract_text()
    assert "reading δ (mm)" in text and "residual f (µm)" in text and "SP2" in text
    width_in, height_in = figure.get_size_inches()
    assert float(page.mediabox.width) == pytest.approx(72.0 * width_in)
    assert float(page.mediabox.height) == pytest.approx(72.0 * height_in)
    # the figure's artists are left as they were (the HTML variant stays vector)
    assert not any(artist.get_rasterized() for artist in dense_artists(figure))
    assert "<image" not in to_svg(figure, "fig-r")


def test_drawing_both_variants_draws_the_svgs_ticks_into_the_pdf(tables: ResultsFolder) -> None:
    """The PDF reuses the ticks the SVG computed (frozen) and is the page a fresh figure gives."""
    figure, _, _ = residual_figure(_table(tables.samples), SENSORS, {})
    again, _, _ = residual_figure(_table(tables.samples), SENSORS, {})
    assert figure is not None and again is not None
    svg, pdf = draw_figure(figure, "fig-r")
    assert svg == to_svg(again, "fig-r")
    assert figure.get_layout_engine() is None  # fixed margins: nothing to lay out twice
    assert all(isinstance(ax.yaxis.get_major_locator(), FixedLocator) for ax in figure.axes)
    assert pdf.startswith(b"%PDF") and to_pdf(again) == pdf == to_pdf(figure)


def test_monitoring_figure_stays_bounded_at_many_positioners() -> None:
    # 200 sensors on 100 positioners: a panel each would be 100 panels, 53 inches tall.
    from pipelines.reporting.figures import MAX_MONITORING_PANELS

    rng = np.random.default_rng(7)
    time_s = np.arange(0.0, 600.0, 2.0)
    sensors = [f"S{k}" for k in range(200)]
    series = pl.concat(
        pl.DataFrame(
            {
                "sensor_id": sensor,
                "positioner": f"P{k // 2}",
                "time_s": time_s,
                "offset_um": rng.normal(0.0, 5.0, time_s.size),
            }
        )
        for k, sensor in enumerate(sensors)
    )
    figure, plotted, available = monitoring_figure(series, None, sensors)
    assert figure is not None
    panels = [ax for ax in figure.axes if ax.get_visible()]
    assert len(panels) == MAX_MONITORING_PANELS
    assert figure.get_size_inches()[1] <= 0.4 + 1.05 * MAX_MONITORING_PANELS  # [in]
    assert available == 2 * MAX_MONITORING_PANELS * time_s.size  # the first 8 positioners' sensors
    assert plotted == available


def test_monitoring_section_draws_the_sensors_that_moved_most_and_says_so(
    full_results: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from pipelines.reporting import capping
    from pipelines.reporting.blocks import Figure as FigureBlock
    from pipelines.reporting.facts import gather_facts
    from pipelines.reporting.sections_monitoring import monitoring_section

    facts = gather_facts(read_results(full_results, require_run_json=False), None)
    series = facts.tables.monitoring_series
    assert series is not None
    peak = dict(series.group_by("sensor_id").agg(pl.col("offset_um").abs().max()).iter_rows())
    warned = {s for s in facts.ok_sensors if (i := facts.sensor(s)) and i.warnings}
    monkeypatch.setattr(capping, "MAX_FIGURE_SENSORS", 2)
    ranked = sorted(peak, key=lambda s: (s not in warned, -peak[s]))[:2]
    (figure,) = [b for b in monitoring_section(facts).blocks if isinstance(b, FigureBlock)]
    assert figure.drawing is not None
    drawn = {line.get_label() for ax in figure.drawing.axes for line in ax.get_lines()}
    assert drawn & set(peak) == set(ranked)
    assert f"2 of {len(peak)} sensors drawn (at most 2: those with warnings first" in figure.caption
