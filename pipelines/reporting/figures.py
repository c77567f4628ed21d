"""Report figures: matplotlib (no pyplot, no global backend) → inline vector SVG and PDF.

Each ``*_figure`` function takes tables of the results folder and returns a
:class:`matplotlib.figure.Figure` (so tests can inspect its artists) or ``None`` when there is
nothing to draw. Artists that stand for a method carry ``gid = "method:<name>"``.
:func:`to_svg` serialises a figure to an ``<svg>`` element ready to inline (report.html);
:func:`to_pdf` to a one-page PDF with its dense artists as raster images (report.pdf);
:func:`draw_figure` does both. Panels sit at fixed margins (:class:`Margins`): no layout engine.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np
import polars as pl
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from numpy.typing import ArrayLike, NDArray

from pipelines.reporting.drawing import _style, count_to_weight, weight_to_count
from pipelines.reporting.style import (
    SERIES_COLORS,
    SERIES_LINESTYLES,
    method_style,
    mpl_text,
)
from pipelines.settings import COVERAGE_K  # the bands are U = k u, like every U

FIGURE_WIDTH_IN = 7.0
MAX_POINTS_PER_METHOD = 120  # residual scatter: per sensor and method
MAX_POINTS_PER_SERIES = 1200  # monitoring: min-max envelope points per sensor
#: Panels (positioners) of the monitoring figure at most, whatever the sensors given: the report
#: chooses at most capping.MAX_FIGURE_SENSORS sensors; this bounds the figure for any caller.
MAX_MONITORING_PANELS = 8


@dataclass(frozen=True)
class Margins:
    """Fixed space around and between a figure's panels [in], sized for its labels.

    Report figures have no layout engine: constrained layout measured every text by drawing
    the figure twice more, about 40 % of a figure's cost. Each figure says instead how much room
    its labels take (at the report's 7–8 pt type); ``tests/reporting/test_figure_layout.py``
    draws every figure and checks that no text leaves the canvas or overlaps another panel's.

    Attributes
    ----------
    left_in, right_in : float
        Left of the first column (y tick labels and label), right of the last (a right axis).
    top_in, bottom_in : float
        Above the first row (titles, stage names), below the last (x tick labels and label).
    wspace_in, hspace_in : float
        Between columns (the next panel's y labels), between rows (x labels, then titles).
    """

    left_in: float = 0.55
    right_in: float = 0.1
    top_in: float = 0.25
    bottom_in: float = 0.4
    wspace_in: float = 0.55
    hspace_in: float = 0.55


#: Panels with a title, x and y labels (residuals, the robust section's panels).
PANEL_MARGINS = Margins()
#: Distributions: a right axis (weight λ, its label) on every panel.
RIGHT_AXIS_MARGINS = Margins(right_in=0.45, wspace_in=0.95)
#: Monitoring: two-line y labels, no titles or x labels between rows (stage names on top).
SERIES_MARGINS = Margins(left_in=0.72, top_in=0.22, hspace_in=0.22, wspace_in=0.75)
#: A single panel (accuracy box plots): legend inside, nothing above.
SINGLE_MARGINS = Margins(top_in=0.08)
#: History: four small panels per sensor row, shared x (tick labels on the last row only).
DRIFT_MARGINS = Margins(top_in=0.22, wspace_in=0.45, hspace_in=0.1)


def fix_layout(figure: Figure, nrows: int, ncols: int, margins: Margins) -> None:
    """Place a figure's ``nrows`` × ``ncols`` subplot grid by ``margins`` (inches → fractions)."""
    width_in, height_in = (float(v) for v in figure.get_size_inches())
    inner_w = width_in - margins.left_in - margins.right_in - margins.wspace_in * (ncols - 1)
    inner_h = height_in - margins.top_in - margins.bottom_in - margins.hspace_in * (nrows - 1)
    figure.subplots_adjust(
        left=margins.left_in / width_in,
        right=1.0 - margins.right_in / width_in,
        top=1.0 - margins.top_in / height_in,
        bottom=margins.bottom_in / height_in,
        wspace=margins.wspace_in / (inner_w / ncols),  # fractions of the mean panel size
        hspace=margins.hspace_in / (inner_h / nrows) if nrows > 1 else 0.0,
    )


def _grid(
    n_panels: int, ncols: int, row_height_in: float, margins: Margins = PANEL_MARGINS
) -> tuple[Figure, list[Axes]]:
    ncols = max(1, min(ncols, n_panels))
    nrows = math.ceil(n_panels / ncols)
    figure = Figure(figsize=(FIGURE_WIDTH_IN, 0.4 + row_height_in * nrows))
    fix_layout(figure, nrows, ncols, margins)
    axes = figure.subplots(nrows, ncols, squeeze=False).ravel().tolist()
    for extra in axes[n_panels:]:
        extra.set_visible(False)
    return figure, axes[:n_panels]


def tag_method(artist: Artist, method: str, key: str) -> None:
    """Mark an artist as drawing ``method``: gid ``method:<name>:<key>``.

    The gid becomes an SVG id, so ``key`` must be unique within the figure.
    """
    artist.set_gid(f"method:{method}:{key}")


def method_of(artist: Artist) -> str | None:
    """The method an artist was tagged with by :func:`tag_method`, or None."""
    gid = artist.get_gid()
    if not gid or not gid.startswith("method:"):
        return None
    return gid.split(":")[1]


def reading_distribution_figure(bins: pl.DataFrame, sensors: list[str]) -> Figure | None:
    """The paper's Fig. 7: counts per reading bin, one panel per sensor, λ on the right axis.

    Bars are the first repeat's counts; with repeats, whiskers span min–max over repeats.

    Parameters
    ----------
    bins : polars.DataFrame
        details/bins.csv: sensor_id, repeat, bin, lo_mm, hi_mm, count, weight.
    sensors : list of str
        Sensors to draw, in report order.

    Returns
    -------
    Figure or None
        None when no sensor has bins.
    """
    present = [s for s in sensors if bins.filter(pl.col("sensor_id") == s).height > 0]
    if not present:
        return None
    with _style():
        figure, axes = _grid(len(present), 2, 1.55, RIGHT_AXIS_MARGINS)
        for ax, sensor in zip(axes, present, strict=True):
            rows = bins.filter(pl.col("sensor_id") == sensor).sort("repeat", "bin")
            first = rows.filter(pl.col("repeat") == rows["repeat"].min())
            lo_mm = first["lo_mm"].to_numpy()
            hi_mm = first["hi_mm"].to_numpy()
            counts = first["count"].to_numpy().astype(float)
            ax.bar(
                lo_mm,
                counts,
                width=hi_mm - lo_mm,
                align="edge",
                color="#bdbdbd",
                edgecolor="#333333",
                linewidth=0.4,
                label="counts, first repeat",
            )
            spread = (
                rows.group_by("bin")
                .agg(pl.col("count").min().alias("lo"), pl.col("count").max().alias("hi"))
                .sort("bin")
            )
            if rows["repeat"].n_unique() > 1:
                centres = (lo_mm + hi_mm) / 2.0
                lows = spread["lo"].to_numpy().astype(float)
                highs = spread["hi"].to_numpy().astype(float)
                ax.errorbar(
                    centres,
                    (lows + highs) / 2,
                    yerr=(highs - lows) / 2,
                    fmt="none",
                    ecolor="#000000",
                    elinewidth=0.6,
                    capsize=0,
                    label="min–max over repeats",
                )
            peak = max(float(counts.max()), 1.0)
            forward, inverse = _count_weight_scale(peak)
            right = ax.secondary_yaxis("right", functions=(forward, inverse))
            right.set_ylabel("weight λ = c/max c", fontsize=6.5)
            ax.set_title(mpl_text(sensor))
            ax.set_xlabel("reading δ (mm)")
            ax.set_ylabel("samples per bin")
        axes[0].legend(loc="upper left", frameon=True)
    return figure


def _count_weight_scale(peak: float) -> tuple[Callable[[ArrayLike], ArrayLike], ...]:
    """Forward/inverse maps count ↔ weight λ = c / max(c) (Eq. 18) for the secondary axis.

    Partials of module functions, not closures: the figure must pickle, to be drawn in a worker
    process (:func:`draw_figure`).
    """
    return partial(count_to_weight, peak=peak), partial(weight_to_count, peak=peak)


def _subsample(frame: pl.DataFrame, limit: int, seed: int) -> pl.DataFrame:
    if frame.height <= limit:
        return frame
    rng = np.random.default_rng(seed)
    keep = np.sort(rng.choice(frame.height, size=limit, replace=False))
    return frame[keep]


def residual_figure(
    samples: pl.DataFrame, sensors: list[str], epsilon_um: dict[str, float]
) -> tuple[Figure | None, int, int]:
    """Residual against reading, weighted vs unweighted, first repeat, one panel per sensor.

    Parameters
    ----------
    samples : polars.DataFrame
        details/samples.parquet: sensor_id, repeat, method, delta_mm, weight, residual_um.
    sensors : list of str
        Sensors to draw, in report order.
    epsilon_um : dict
        ε of the weighted fit per sensor [µm], drawn as ±ε reference lines.

    Returns
    -------
    (Figure or None, int, int)
        The figure, the number of points plotted and the number of points available.
    """
    present = [s for s in sensors if samples.filter(pl.col("sensor_id") == s).height > 0]
    if not present:
        return None, 0, 0
    methods = samples["method"].unique(maintain_order=True).to_list()
    plotted = available = 0
    with _style():
        figure, axes = _grid(len(present), 2, 1.6)
        for index, (ax, sensor) in enumerate(zip(axes, present, strict=True)):
            rows = samples.filter(pl.col("sensor_id") == sensor)
            rows = rows.filter(pl.col("repeat") == rows["repeat"].min())
            for method in methods:
                points = rows.filter(pl.col("method") == method)
                available += points.height
                points = _subsample(points, MAX_POINTS_PER_METHOD, seed=index)
                plotted += points.height
                style = method_style(method, methods)
                (line,) = ax.plot(
                    points["delta_mm"].to_numpy(),
                    points["residual_um"].to_numpy(),
                    linestyle="none",
                    marker=style.marker,
                    markersize=2.2,
                    markeredgewidth=0.4,
                    color=style.color,
                    markerfacecolor="none" if method != "weighted" else style.color,
                    label=mpl_text(method),
                )
                tag_method(line, method, f"points-{index}")
            eps = epsilon_um.get(sensor)
            if eps is not None and math.isfinite(eps) and eps > 0:
                for sign in (1.0, -1.0):
                    ax.axhline(
                        sign * eps,
                        color="#000000",
                        linestyle=":",
                        linewidth=0.7,
                        label="±ε (weighted)" if sign > 0 else None,
                    )
            ax.set_title(mpl_text(sensor))
            ax.set_xlabel("reading δ (mm)")
            ax.set_ylabel("residual f (µm)")
        axes[0].legend(loc="upper left", frameon=True, markerscale=2.0)
    return figure, plotted, available


def accuracy_figure(accuracy: pl.DataFrame, sensors: list[str]) -> Figure | None:
    """The paper's Fig. 9: box plots of the accuracy errors per sensor and method.

    Boxes are drawn from accuracy.csv itself (Q1, median, Q3; whiskers at min and max), so the
    figure and the table show the same numbers.

    Parameters
    ----------
    accuracy : polars.DataFrame
        accuracy.csv: sensor_id, method, n, min_um, q1_um, median_um, q3_um, max_um, rms_um.
    sensors : list of str
        Sensors to draw, in report order.

    Returns
    -------
    Figure or None
        None when accuracy.csv has no rows.
    """
    present = [s for s in sensors if accuracy.filter(pl.col("sensor_id") == s).height > 0]
    if not present:
        return None
    methods = accuracy["method"].unique(maintain_order=True).to_list()
    width = 0.8 / len(methods)
    with _style():
        figure = Figure(figsize=(FIGURE_WIDTH_IN, 3.0))
        fix_layout(figure, 1, 1, SINGLE_MARGINS)
        ax = figure.subplots()
        for m_index, method in enumerate(methods):
            style = method_style(method, methods)
            stats, positions = [], []
            for s_index, sensor in enumerate(present):
                row = accuracy.filter(
                    (pl.col("sensor_id") == sensor) & (pl.col("method") == method)
                )
                if row.height == 0:
                    continue
                stats.append(
                    {
                        "med": row["median_um"][0],
                        "q1": row["q1_um"][0],
                        "q3": row["q3_um"][0],
                        "whislo": row["min_um"][0],
                        "whishi": row["max_um"][0],
                        "fliers": [],
                        "label": "",
                    }
                )
                positions.append(s_index + (m_index - (len(methods) - 1) / 2) * width)
            drawn = ax.bxp(
                stats,
                positions=positions,
                widths=width * 0.85,
                patch_artist=True,
                showfliers=False,
                manage_ticks=False,
                boxprops={
                    "facecolor": style.facecolor,
                    "edgecolor": style.color,
                    "hatch": style.hatch,
                    "linewidth": 0.8,
                },
                medianprops={"color": "#000000", "linestyle": style.linestyle, "linewidth": 1.1},
                whiskerprops={"color": style.color, "linestyle": style.linestyle},
                capprops={"color": style.color},
            )
            for kind in ("boxes", "medians", "whiskers"):
                for k, artist in enumerate(drawn[kind]):
                    tag_method(artist, method, f"{kind}-{k}")
            drawn["boxes"][0].set_label(mpl_text(method))
        ax.axhline(0.0, color="#000000", linewidth=0.5)
        ax.set_xticks(range(len(present)), [mpl_text(s) for s in present])
        ax.set_xlim(-0.6, len(present) - 0.4)
        ax.set_ylabel("projection error e (µm)")
        ax.set_xlabel("sensor (box: Q1–median–Q3, whiskers: min and max)")
        ax.legend(loc="upper right", frameon=True)
    return figure


def _envelope(time_s: np.ndarray, value: np.ndarray, limit: int) -> tuple[np.ndarray, np.ndarray]:
    """Decimate a series to about ``limit`` points keeping each bucket's min and max."""
    if time_s.size <= limit:
        return time_s, value
    buckets = np.array_split(np.arange(time_s.size), limit // 2)
    keep: list[int] = []
    for bucket in buckets:
        low, high = bucket[np.argmin(value[bucket])], bucket[np.argmax(value[bucket])]
        keep.extend(sorted({int(low), int(high)}))
    index = np.array(keep)
    return time_s[index], value[index]


def time_unit(span_s: float) -> tuple[str, float]:
    """The time unit for an axis spanning ``span_s`` seconds: (symbol, seconds per unit)."""
    if span_s > 3 * 3600.0:
        return "h", 3600.0
    if span_s > 180.0:
        return "min", 60.0
    return "s", 1.0


def monitoring_figure(
    series: pl.DataFrame, stages: pl.DataFrame | None, sensors: list[str]
) -> tuple[Figure | None, int, int]:
    """The paper's Fig. 12: offset δ − δ_ref per positioner over time, stages shaded.

    Parameters
    ----------
    series : polars.DataFrame
        details/monitoring_series.parquet: sensor_id, positioner, time_s, offset_um, ….
    stages : polars.DataFrame or None
        details/stages.csv: stage, start_s, end_s.
    sensors : list of str
        Sensors in report order; panels follow the first appearance of each positioner, at
        most MAX_MONITORING_PANELS of them (the sensors of later positioners are not drawn).

    Returns
    -------
    (Figure or None, int, int)
        The figure, the points plotted and the points available.
    """
    by_sensor = {
        str(key[0]): rows
        for key, rows in series.partition_by("sensor_id", as_dict=True, maintain_order=True).items()
    }  # one pass over the series, not a filter per sensor and panel
    ordered = [s for s in sensors if s in by_sensor and by_sensor[s].height > 0]
    if not ordered:
        return None, 0, 0
    positioner_of = {s: str(by_sensor[s]["positioner"][0]) for s in ordered}
    positioners = list(dict.fromkeys(positioner_of[s] for s in ordered))[:MAX_MONITORING_PANELS]
    ordered = [s for s in ordered if positioner_of[s] in positioners]
    times_s = series["time_s"].to_numpy()
    origin_s = float(times_s.min())
    if stages is not None and stages.height > 0:
        origin_s = min(origin_s, float(stages["start_s"].to_numpy().min()))
    unit, scale = time_unit(float(times_s.max()) - origin_s)
    plotted = available = 0
    with _style():
        n_cols = 1 if len(positioners) <= 6 else 2
        figure, axes = _grid(len(positioners), n_cols, 1.05, SERIES_MARGINS)
        for ax, positioner in zip(axes, positioners, strict=True):
            if stages is not None:
                _shade_stages(ax, stages, origin_s, scale, label=ax is axes[0])
            members = [s for s in ordered if positioner_of[s] == positioner]
            for index, sensor in enumerate(members):
                rows = by_sensor[sensor].sort("time_s")
                time_s, offset_um = _envelope(
                    rows["time_s"].to_numpy(), rows["offset_um"].to_numpy(), MAX_POINTS_PER_SERIES
                )
                available += rows.height
                plotted += time_s.size
                ax.plot(
                    (time_s - origin_s) / scale,
                    offset_um,
                    color=SERIES_COLORS[index % len(SERIES_COLORS)],
                    linestyle=SERIES_LINESTYLES[index % len(SERIES_LINESTYLES)],
                    linewidth=0.6,
                    label=mpl_text(sensor),
                )
            ax.set_ylabel(f"{mpl_text(positioner)}\noffset (µm)", fontsize=6.5)
            ax.legend(loc="lower left", frameon=True, fontsize=6.0, handlelength=2.5)
        axes[-1].set_xlabel(f"elapsed time ({unit})")
    return figure, plotted, available


def _shade_stages(
    ax: Axes, stages: pl.DataFrame, origin_s: float, scale: float, label: bool
) -> None:
    """Alternate grey and white bands per stage, boundaries as thin lines, names on panel one.

    A hatched band would cost a large SVG pattern; grey/white alternation plus boundary lines and
    names stays legible in greyscale.
    """
    for index, row in enumerate(stages.iter_rows(named=True)):
        start = (row["start_s"] - origin_s) / scale
        end = (row["end_s"] - origin_s) / scale
        shaded = index % 2 == 0
        ax.axvspan(
            start, end, facecolor="#e3e3e3" if shaded else "#ffffff", linewidth=0.0, zorder=0
        )
        ax.axvline(start, color="#777777", linewidth=0.4, zorder=0.5)
        if label:
            ax.text(
                (start + end) / 2,
                1.02,
                mpl_text(str(row["stage"])),
                ha="center",
                va="bottom",
                fontsize=6.5,
                transform=ax.get_xaxis_transform(),
                clip_on=False,
            )


#: Sensors the history figure draws at most (flagged first): four small panels per sensor, so
#: the figure's cost is bounded whatever the number of sensors (drift.csv lists them all).
MAX_DRIFT_SENSORS = 8


def _angles_deg(
    directions: NDArray[np.float64], reference: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Angle of each row of ``directions`` from ``reference`` [deg] (atan2: small-angle safe)."""
    unit = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    ref = reference / np.linalg.norm(reference)
    cross = np.linalg.norm(np.cross(unit, ref), axis=1)
    return np.asarray(np.degrees(np.arctan2(cross, unit @ ref)), dtype=np.float64)


def drift_figure(
    history: pl.DataFrame, sensors: list[str], methods: list[str] | tuple[str, ...], frame: str
) -> tuple[Figure | None, list[str]]:
    """O (per axis) and t per sensor over the nightly history, each night with its U (k = 2) band.

    One row of four small panels per sensor: O_x, O_y, O_z minus the method's median over the
    runs [µm], and the angle of t from the method's median direction [deg]; one line per method
    (the report's main method first), a band of ±2u around each night's value (details/history.csv
    u columns; no band where u is absent), so a trend shows before it crosses a threshold.

    Parameters
    ----------
    history : polars.DataFrame
        details/history.csv: run_id, finished_at, sensor_id, method, frame, o_x_mm, …, t_z and,
        when recorded, u_o_x_um, u_o_y_um, u_o_z_um, u_t_deg.
    sensors : list of str
        Sensors in drawing order (the caller puts flagged ones first); at most
        :data:`MAX_DRIFT_SENSORS` are drawn.
    methods : sequence of str
        Methods to draw, in legend order.
    frame : str
        Which frame's rows to draw (the report's).

    Returns
    -------
    (Figure or None, list of str)
        The figure (None when the history has no matching rows) and the sensors drawn.
    """
    rows = history.filter((pl.col("frame") == frame) & pl.col("method").is_in(list(methods)))
    present = [s for s in sensors if rows.filter(pl.col("sensor_id") == s).height > 0]
    present = present[:MAX_DRIFT_SENSORS]
    if not present:
        return None, []
    has_u = {"u_o_x_um", "u_o_y_um", "u_o_z_um", "u_t_deg"} <= set(rows.columns)
    titles = ("O_x − median (µm)", "O_y − median (µm)", "O_z − median (µm)", "t from median (°)")
    with _style():
        figure = Figure(figsize=(FIGURE_WIDTH_IN, 0.5 + 1.05 * len(present)))
        fix_layout(figure, len(present), 4, DRIFT_MARGINS)
        grid = figure.subplots(len(present), 4, squeeze=False, sharex=True)
        for row_axes, sensor in zip(grid, present, strict=True):
            own = rows.filter(pl.col("sensor_id") == sensor)
            for method in methods:
                mine = own.filter(pl.col("method") == method).sort("finished_at")
                if mine.height == 0:
                    continue
                style = method_style(method, list(methods))
                runs = np.arange(mine.height)
                o_mm = mine.select("o_x_mm", "o_y_mm", "o_z_mm").to_numpy().astype(np.float64)
                t = mine.select("t_x", "t_y", "t_z").to_numpy().astype(np.float64)
                median_t = np.median(t / np.linalg.norm(t, axis=1, keepdims=True), axis=0)
                values = [
                    *((o_mm[:, i] - np.median(o_mm[:, i])) * 1000.0 for i in range(3)),
                    _angles_deg(t, median_t),
                ]
                u = (
                    mine.select("u_o_x_um", "u_o_y_um", "u_o_z_um", "u_t_deg")
                    .to_numpy()
                    .astype(np.float64)
                    if has_u
                    else np.full((mine.height, 4), np.nan)
                )
                for column, (ax, value) in enumerate(zip(row_axes, values, strict=True)):
                    half = COVERAGE_K * u[:, column]
                    low = value - half
                    if column == 3:
                        low = np.maximum(low, 0.0)  # an angle is never negative
                    if np.any(np.isfinite(half)):
                        band = ax.fill_between(
                            runs, low, value + half, color=style.color, alpha=0.18, linewidth=0
                        )
                        tag_method(band, method, f"band-{sensor}-{column}")
                    (line,) = ax.plot(  # a marker on tonight's value only: few SVG nodes
                        runs,
                        value,
                        color=style.color,
                        marker=style.marker,
                        markevery=[runs.size - 1],
                        linestyle=style.linestyle,
                        markersize=2.5,
                        linewidth=0.8,
                        label=mpl_text(method),
                    )
                    tag_method(line, method, f"line-{sensor}-{column}")
            row_axes[0].set_ylabel(mpl_text(sensor), fontsize=7.0)
            for ax in row_axes:
                ax.tick_params(labelsize=6.0)
                ax.yaxis.set_major_locator(MaxNLocator(3))
                ax.xaxis.set_major_locator(MaxNLocator(4, integer=True))
        for ax, title in zip(grid[0], titles, strict=True):
            ax.set_title(title, fontsize=7.0)
        for ax in grid[-1]:
            ax.set_xlabel("run (oldest first)", fontsize=6.5)
        grid[0][0].legend(loc="upper left", frameon=True, fontsize=6.0)
    return figure, present
