"""Sections about the calibration fits: summary (2), reading distributions (3), residuals (4),
repeatability (6)."""

from __future__ import annotations

import math

import numpy as np
import polars as pl
from markupsafe import Markup

from pipelines.reporting.blocks import Block, Cell, Figure, Paragraph, Section, Table, num
from pipelines.reporting.capping import figure_sensors, shown_note
from pipelines.reporting.facts import WEIGHTED, Facts, epsilon_by_sensor
from pipelines.reporting.figures import (
    MAX_POINTS_PER_METHOD,
    reading_distribution_figure,
    residual_figure,
)
from pipelines.reporting.formatting import fmt, fmt_q, fmt_vector

FIRST_REPEAT_NOTE = (
    "Values of each sensor's first calibration repeat (the smallest repeat number in "
    "calibration.csv), not a mean over repeats; the spread over repeats is in the "
    "repeatability section."
)


def make_figure(figure_obj: object, name: str, caption: str) -> Figure:
    """Wrap a matplotlib figure as a figure block, to be drawn later (``Figure.drawing``).

    :func:`pipelines.reporting.render.draw_sections` draws it: both variants, SVG for the HTML
    and PDF for the report PDF (:func:`pipelines.reporting.drawing.draw_figure`).
    """
    from matplotlib.figure import Figure as MplFigure

    if not isinstance(figure_obj, MplFigure):
        raise TypeError(f"expected a matplotlib Figure, got {type(figure_obj).__name__}")
    width_in, height_in = (float(v) for v in figure_obj.get_size_inches())
    return Figure(
        svg=Markup(""),
        caption=caption,
        name=name,
        size_bytes=0,
        width_in=width_in,
        height_in=height_in,
        drawing=figure_obj,
    )


def _value(rows: pl.DataFrame, column: str) -> float | None:
    if rows.height == 0 or column not in rows.columns:
        return None
    value = rows[column][0]
    return None if value is None else float(value)


def _status_table(facts: Facts) -> Table:
    rows = facts.first_repeat
    groups = []
    for info in facts.sensors:
        own = rows.filter(pl.col("sensor_id") == info.sensor_id) if rows is not None else None
        cells: list[Cell] = [Cell(info.sensor_id, header=True), Cell(info.positioner or "—")]
        status_cls = {"ok": "pass", "ok-with-warnings": "warn"}.get(info.status, "fail")
        cells.append(
            Cell(
                info.status if info.status == "ok" else f"{info.status} (see Problems)", status_cls
            )
        )
        if own is None or own.height == 0:
            cells += [num("—")] * (4 + len(facts.methods))
        else:
            first = own.filter(pl.col("frame") == own["frame"][0])
            weighted = first.filter(pl.col("method") == WEIGHTED)
            any_row = weighted if weighted.height else first
            cells.append(num(fmt(_value(any_row, "repeat"), "count")))
            cells.append(num(fmt(_value(any_row, "n_samples"), "count")))
            cells.append(num(fmt(_value(any_row, "n_filtered"), "count")))
            cells.append(num(fmt(_value(weighted, "epsilon_um"), "um")))
            for method in facts.methods:
                cells.append(
                    num(
                        fmt(
                            _value(first.filter(pl.col("method") == method), "residual_rms_um"),
                            "um",
                        )
                    )
                )
        groups.append((tuple(cells),))
    columns = (
        "Sensor",
        "Positioner",
        "Status",
        "Repeat",
        "Samples used",
        "Samples filtered",
        "ε weighted (µm)",
        *[f"Residual RMS {m} (µm)" for m in facts.methods],
    )
    caption = (
        "Status and fit statistics per sensor. Samples used: n_samples (after the range "
        "filter); filtered: n_filtered (outside the sensor's measurable window). "
        + FIRST_REPEAT_NOTE
    )
    return Table(caption, columns, tuple(groups), "table-status")


def _angle_deg(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    cosine = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, cosine))))


def parameter_table(
    facts: Facts, frame: str, name: str, caption: str, methods: tuple[str, ...] | None = None
) -> Table | None:
    """O and t per sensor and method in one frame (first repeat), with |ΔO| and ∠Δt."""
    rows = facts.first_repeat
    if rows is None or rows.filter(pl.col("frame") == frame).height == 0:
        return None
    methods = methods or facts.methods
    groups = []
    for sensor in facts.ok_sensors:
        own = rows.filter((pl.col("sensor_id") == sensor) & (pl.col("frame") == frame))
        group: list[tuple[Cell, ...]] = []
        values: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {}
        for method in methods:
            row = own.filter(pl.col("method") == method)
            if row.height == 0:
                continue
            origin = tuple(float(row[c][0]) for c in ("o_x_mm", "o_y_mm", "o_z_mm"))
            direction = tuple(float(row[c][0]) for c in ("t_x", "t_y", "t_z"))
            values[method] = (origin, direction)
            group.append(
                (
                    Cell(sensor, header=True),
                    Cell(method),
                    *[num(fmt(v, "mm")) for v in origin],
                    *[num(fmt(v, "unit")) for v in direction],
                )
            )
        if not group:
            continue
        if len(values) >= 2 and WEIGHTED in values:
            other = next(m for m in values if m != WEIGHTED)
            d_o_um = float(np.linalg.norm(np.subtract(values[WEIGHTED][0], values[other][0])))
            d_o_um *= 1000.0
            d_t_deg = _angle_deg(values[WEIGHTED][1], values[other][1])
            difference = (
                f"{WEIGHTED} − {other}: |ΔO| = {fmt_q(d_o_um, 'um')}, "
                f"∠(t) = {fmt_q(d_t_deg, 'deg')}"
            )
            group.append(
                (
                    Cell(sensor, header=True),
                    Cell(difference, "diff"),
                )
            )
        groups.append(tuple(group))
    columns = ("Sensor", "Method", "O_x (mm)", "O_y (mm)", "O_z (mm)", "t_x", "t_y", "t_z")
    return Table(caption, columns, tuple(groups), name)


def summary_section(facts: Facts) -> Section:
    """Section 2: per-sensor status, samples and O/t in CPCS and WCS, methods side by side."""
    if not facts.sensors:
        return Section(
            "summary",
            "Per-sensor summary",
            empty_reason="run.json lists no sensors and calibration.csv is absent.",
        )
    blocks: list[Block] = [_status_table(facts)]
    for frame, label in (("cpcs", "CPCS (hexapod frame)"), ("wcs", "WCS (world frame)")):
        table = parameter_table(
            facts,
            frame,
            f"table-params-{frame}",
            f"Probe base point O and beam direction t in {label}, weighted and unweighted on "
            f"adjacent rows, with their difference. {FIRST_REPEAT_NOTE}",
        )
        if table is not None:
            blocks.append(table)
        elif frame == "wcs":
            blocks.append(
                Paragraph(
                    "No WCS parameters: calibration.csv has no rows with frame = wcs (no "
                    "laser-tracker "
                    "datum holes in the dataset), so results stay in CPCS.",
                    "empty",
                )
            )
    return Section("summary", "Per-sensor summary", tuple(blocks))


def distribution_section(facts: Facts) -> Section:
    """Section 3: reading distributions with the K bins and weights λ (Fig. 7)."""
    title = "Reading distributions and histogram weights"
    bins = facts.tables.bins
    if bins is None or bins.height == 0:
        reason = "details/bins.csv is absent" if bins is None else "details/bins.csv has no rows"
        return Section("distributions", title, empty_reason=f"{reason}: no histogram to show.")
    k_bins = bins.group_by("sensor_id", "repeat").len()["len"].to_list()
    shown = figure_sensors(facts, facts.ok_sensors)
    figure = reading_distribution_figure(bins, shown)
    if figure is None:
        return Section(
            "distributions",
            title,
            empty_reason="details/bins.csv has no rows for the calibrated sensors.",
        )
    weights = bins.filter(pl.col("weight") > 0)["weight"].to_list()
    low = min(weights) if weights else None
    k_text = str(max(k_bins)) if min(k_bins) == max(k_bins) else f"{min(k_bins)}–{max(k_bins)}"
    caption = (
        f"Readings δ of each sensor in K = {k_text} equal-width bins over [min δ, max δ] "
        "(Eq. 18; details/bins.csv). Bars: sample counts c_k of the first repeat; whiskers: "
        "min–max count over repeats. Right axis: the weight λ = c_k / max(c) the bin gives its "
        f"samples (smallest non-zero λ in the folder: {fmt(low, 'ratio')})."
        + shown_note(shown, facts.ok_sensors)
    )
    return Section("distributions", title, (make_figure(figure, "fig-distributions", caption),))


def residual_section(facts: Facts) -> Section:
    """Section 4: residuals against reading, weighted vs unweighted."""
    title = "Residuals against reading"
    samples = facts.tables.samples
    if samples is None or samples.height == 0:
        reason = (
            "details/samples.parquet is absent"
            if samples is None
            else "details/samples.parquet has no rows"
        )
        return Section("residuals", title, empty_reason=f"{reason}: no residuals to plot.")
    shown = figure_sensors(facts, facts.ok_sensors)
    figure, plotted, available = residual_figure(samples, shown, epsilon_by_sensor(facts))
    if figure is None:
        return Section(
            "residuals",
            title,
            empty_reason="details/samples.parquet has no rows for calibrated sensors.",
        )
    subsampled = (
        f" Subsampled for plotting: {plotted} of {available} points shown (at most "
        f"{MAX_POINTS_PER_METHOD} per sensor and method, uniform random, seeded)."
        if plotted < available
        else f" All {available} points shown."
    )
    caption = (
        "Signed point-to-plane residual f_i (Eq. 15, µm) against the reading δ, first repeat, "
        "weighted (filled circles, solid) vs unweighted (open triangles); dotted lines at ±ε of "
        "the weighted fit (Eq. 19 dead band for λ = 1)."
        + subsampled
        + shown_note(shown, facts.ok_sensors)
    )
    return Section("residuals", title, (make_figure(figure, "fig-residuals", caption),))


def repeatability_section(facts: Facts) -> Section:
    """Section 6: the paper's Table 2 (mean and spread of O and t over repeats)."""
    title = "Repeatability"
    table = facts.tables.repeatability
    if table is None:
        return Section("repeatability", title, empty_reason="repeatability.csv is absent.")
    repeated = table.filter(pl.col("n_repeats") >= 2)
    if repeated.height == 0:
        return Section(
            "repeatability",
            title,
            empty_reason=(
                "No sensor was calibrated more than once (no repeats in calibration.csv): a spread "
                "over repeats cannot be computed."
            ),
        )
    predicted = predicted_spread(facts)
    groups = []
    for sensor in facts.ok_sensors:
        group = []
        for row in repeated.filter(pl.col("sensor_id") == sensor).iter_rows(named=True):
            sd_o_um, sd_t_deg = predicted.get((sensor, row["method"]), (None, None))
            group.append(
                (
                    Cell(sensor, header=True),
                    Cell(row["method"]),
                    num(fmt(row["n_repeats"], "count")),
                    num(fmt_vector([row["o_x_mm"], row["o_y_mm"], row["o_z_mm"]], "mm")),
                    num(fmt_vector([row["sd_o_x_um"], row["sd_o_y_um"], row["sd_o_z_um"]], "um")),
                    num(fmt_vector(sd_o_um, "um") if sd_o_um else "—"),
                    num(fmt_vector([row["t_x"], row["t_y"], row["t_z"]], "unit")),
                    num(fmt(row["sd_t_deg"], "deg")),
                    num(fmt(sd_t_deg, "deg")),
                )
            )
        if group:
            groups.append(tuple(group))
    columns = (
        "Sensor",
        "Method",
        "Repeats",
        "Mean O [x y z] (mm)",
        "SD O [x y z] (µm)",
        "Predicted SD O (µm)",
        "Mean t [x y z]",
        "SD t (°)",
        "Predicted SD t (°)",
    )
    frame = (
        str(repeated["frame"][0]).upper()
        if "frame" in repeated.columns
        else repeatability_frame(facts, repeated)
    )
    caption = (
        f"Mean and standard deviation over repeated calibration runs (repeatability.csv; frame: "
        f"{frame}): SD of O per axis (ddof = 1), angular SD of t about its mean direction. "
        "Predicted SD: what one run's own Type A covariance expects (σ²(JᵀJ)⁻¹ unweighted, "
        "the M-estimator sandwich weighted; details/uncertainty.csv, "
        "RMS over the repeats); an observed SD well above it points at errors that change from "
        "run to run but are not random within a run. Sensors with a single run are omitted."
    )
    return Section(
        "repeatability",
        title,
        (Table(caption, columns, tuple(groups), "table-repeatability", dense=True),),
    )


def predicted_spread(
    facts: Facts,
) -> dict[tuple[str, str], tuple[list[float], float]]:
    """Per (sensor, method): the fits' predicted SD of O [µm] and of t [°], RMS over repeats."""
    table = facts.tables.uncertainty
    if table is None or table.height == 0:
        return {}
    columns = ("sd_o_x_um", "sd_o_y_um", "sd_o_z_um", "sd_t_deg")
    rms = table.group_by("sensor_id", "method").agg(
        (pl.col(c).pow(2).mean().sqrt()).alias(c) for c in columns
    )
    return {
        (row["sensor_id"], row["method"]): ([row[c] for c in columns[:3]], row["sd_t_deg"])
        for row in rms.iter_rows(named=True)
    }


def repeatability_frame(facts: Facts, repeatability: pl.DataFrame) -> str:
    """Which frame repeatability.csv is in: the frame whose mean O over repeats it matches.

    repeatability.csv has no frame column; rather than assume, compare its mean O with the mean
    over repeats of calibration.csv in each frame (a look-up, not a recomputation of results).
    """
    calibration = facts.tables.calibration
    if calibration is None or repeatability.height == 0:
        return "not determinable"
    row = repeatability.row(0, named=True)
    best, best_gap_mm = "not determinable", 1e-3  # must agree to 1 µm
    for frame in calibration["frame"].unique().to_list():
        own = calibration.filter(
            (pl.col("frame") == frame)
            & (pl.col("sensor_id") == row["sensor_id"])
            & (pl.col("method") == row["method"])
        )
        if own.height == 0:
            continue
        gap_mm = max(
            abs(float(own[c].mean()) - row[c])  # type: ignore[arg-type]
            for c in ("o_x_mm", "o_y_mm", "o_z_mm")
        )
        if gap_mm < best_gap_mm:
            best, best_gap_mm = frame.upper(), gap_mm
    return best
