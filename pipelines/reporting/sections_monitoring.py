"""Sections about monitoring: offsets through the assembly stages (8) and nightly drift."""

from __future__ import annotations

from typing import Any

import polars as pl

from pipelines.reporting.blocks import Block, Cell, Paragraph, Section, Table, num
from pipelines.reporting.capping import monitoring_note, monitoring_sensors
from pipelines.reporting.facts import WEIGHTED, Facts
from pipelines.reporting.figures import MAX_POINTS_PER_SERIES, drift_figure, monitoring_figure
from pipelines.reporting.formatting import fmt, fmt_range, fmt_vector
from pipelines.reporting.sections_fit import make_figure

ROBUST = "robust"


def _stage_order(facts: Facts, monitoring: pl.DataFrame) -> list[str]:
    stages = facts.tables.stages
    order = stages.sort("start_s")["stage"].to_list() if stages is not None else []
    return order + [
        s for s in monitoring["stage"].unique(maintain_order=True).to_list() if s not in order
    ]


def _method_rows(monitoring: pl.DataFrame, method: str) -> pl.DataFrame:
    """monitoring.csv's rows of one method; a folder without the ``method`` column (written
    before monitoring had a row per method) holds the weighted method's rows only."""
    if "method" not in monitoring.columns:
        return monitoring if method == WEIGHTED else monitoring.clear()
    return monitoring.filter(pl.col("method") == method)


def monitoring_section(facts: Facts) -> Section:
    """Section 8: offset time series (Fig. 12) and the stage table d (Dur.) / D (Aft.) (Table 4)."""
    title = "Monitoring through the assembly stages"
    monitoring = facts.tables.monitoring
    series = facts.tables.monitoring_series
    if (monitoring is None or monitoring.height == 0) and (series is None or series.height == 0):
        return Section(
            "monitoring",
            title,
            empty_reason=(
                "No monitoring data: monitoring.csv has no rows and "
                "details/monitoring_series.parquet "
                "is absent or empty (the dataset has no monitoring/ folder)."
            ),
        )
    blocks: list[Block] = [_offset_paragraph(facts)]
    if series is not None and series.height > 0:
        figure = _monitoring_figure_block(facts, series)
        if figure is not None:
            blocks.append(figure)
    if monitoring is None or monitoring.height == 0:
        blocks.append(Paragraph("monitoring.csv has no rows: no stage summary.", "empty"))
    else:
        blocks.append(_stage_table(facts, monitoring))
    return Section("monitoring", title, tuple(blocks))


def _offset_paragraph(facts: Facts) -> Paragraph:
    """What the offset is: δ − δ_ref against the baseline stage, and D in WCS."""
    baseline = facts.settings.get("baseline_stage")
    return Paragraph(
        "Offset δ − δ_ref of each sensor, δ_ref being the median reading of the baseline "
        "stage ("
        + (f"“{baseline}”, set in the run's settings" if baseline else "the first stage in time")
        + "); D = (δ − δ_ref) t^W in WCS components (docs/method.md §6)."
    )


def _monitoring_figure_block(facts: Facts, series: pl.DataFrame) -> Block | None:
    """The offset figure (at most the capped sensors) with its caption, None when empty."""
    peak_um = dict(series.group_by("sensor_id").agg(pl.col("offset_um").abs().max()).iter_rows())
    in_series = [s for s in facts.ok_sensors if s in peak_um]
    shown = monitoring_sensors(facts, in_series, peak_um)
    figure, plotted, available = monitoring_figure(
        series.filter(pl.col("sensor_id").is_in(shown)), facts.tables.stages, shown
    )
    if figure is None:
        return None
    decimated = (
        f" Decimated for plotting to {plotted} of {available} samples (min–max envelope "
        f"per bucket, at most {MAX_POINTS_PER_SERIES} points per sensor: every extreme "
        "kept)."
        if plotted < available
        else f" All {available} samples shown."
    )
    return make_figure(
        figure,
        "fig-monitoring",
        (
            "Offset per positioner over the elapsed time "
            "(details/monitoring_series.parquet); "
            "stages shaded alternately grey and white, names on the top panel "
            "(details/stages.csv)." + decimated + monitoring_note(shown, in_series)
        ),
    )


def _stage_table(facts: Facts, monitoring: pl.DataFrame) -> Table:
    """The paper's Table 4: per stage and sensor d (Dur.) and D (Aft.), robust's D beside."""
    rank = {sensor: index for index, sensor in enumerate(facts.ok_sensors)}
    weighted, robust = _method_rows(monitoring, WEIGHTED), _method_rows(monitoring, ROBUST)
    robust_d = {
        (r["sensor_id"], r["stage"]): [r["dx_um"], r["dy_um"], r["dz_um"]]
        for r in robust.iter_rows(named=True)
    }
    groups = []
    for stage in _stage_order(facts, weighted):
        rows = weighted.filter(pl.col("stage") == stage).iter_rows(named=True)
        ordered = sorted(rows, key=lambda r: rank.get(r["sensor_id"], 10**6))
        groups.append(tuple(_stage_row(stage, row, robust_d) for row in ordered))
    settled = facts.settings.get("settled_fraction")
    settled_text = (
        f"the final {fmt(100 * float(settled), 'count')} % of the stage"
        if settled is not None
        else "the final settled part of the stage"
    )
    return Table(
        "Online monitoring results per stage (the paper's Table 4; monitoring.csv): d (Dur.) = "
        "min … max of the offset during the stage; D (Aft.) = 3-D displacement after the stage "
        f"from the median offset over {settled_text}, with the weighted method's t"
        + (
            "; D (Aft.) robust: the same offsets with method robust's t (monitoring.csv "
            "has a row per method)."
            if robust_d
            else "."
        ),
        (
            "Stage",
            "Sensor",
            "Positioner",
            "d (Dur.) min … max (µm)",
            "D (Aft.) [x y z] (µm)",
            *(("D (Aft.) robust [x y z] (µm)",) if robust_d else ()),
        ),
        tuple(groups),
        "table-monitoring",
    )


def _stage_row(
    stage: str, row: dict[str, Any], robust_d: dict[tuple[str, str], list[float]]
) -> tuple[Cell, ...]:
    """One sensor's cells of the stage table."""
    cells = [
        Cell(stage, header=True),
        Cell(row["sensor_id"]),
        Cell(row["positioner"] or "—"),
        num(fmt_range(row["d_min_um"], row["d_max_um"], "um")),
        num(fmt_vector([row["dx_um"], row["dy_um"], row["dz_um"]], "um")),
    ]
    if robust_d:
        found = robust_d.get((row["sensor_id"], stage))
        cells.append(num(fmt_vector(found, "um")) if found else Cell("—"))
    return tuple(cells)


_FLAG_TEXT = {
    "repeatability": "FLAGGED (repeatability)",
    "uncertainty": "FLAGGED (u)",
    "repeatability+uncertainty": "FLAGGED (both)",
}


def _with_u_columns(drift: pl.DataFrame) -> pl.DataFrame:
    """drift.csv with the u test's columns (NaN / "not applied" in a file written before)."""
    missing: list[pl.Expr] = [
        pl.lit(float("nan")).alias(c)
        for c in ("u_shift_o_x_um", "u_shift_o_y_um", "u_shift_o_z_um", "u_shift_t_deg", "k")
        if c not in drift.columns
    ]
    if "flagged_u" not in drift.columns:
        missing.append(pl.lit(False).alias("flagged_u"))
    if "flag_reason" not in drift.columns:
        missing.append(
            pl.when(pl.col("flagged"))
            .then(pl.lit("repeatability"))
            .otherwise(pl.lit(""))
            .alias("flag_reason")
        )
    if "u_test" not in drift.columns:
        missing.append(pl.lit("not applied: drift.csv has no u columns").alias("u_test"))
    return drift.with_columns(missing) if missing else drift


def _limit_vector(row: dict[str, object]) -> str:
    k = row["k"]
    values = [row["u_shift_o_x_um"], row["u_shift_o_y_um"], row["u_shift_o_z_um"]]
    if row["u_test"] != "applied" or not isinstance(k, float):
        return "—"
    return fmt_vector([k * float(v) for v in values if isinstance(v, float)], "um")


#: Column headings of the drift table (one row per :func:`_drift_cells`).
_DRIFT_HEADINGS = (
    "Sensor",
    "Method",
    "Frame",
    "Reference",
    "History runs",
    "ΔO [x y z] (µm)",
    "|ΔO| / threshold (µm)",
    "k·u limit O [x y z] (µm)",
    "Δt / threshold (°)",
    "k·u limit t (°)",
    "Flagged",
)


def drift_section(facts: Facts) -> Section | None:
    """History and drift (nightly runs only): flagged shifts first, a trend plot per sensor.

    The table shows every flagged row of drift.csv and the unflagged rows of the report's frame
    against the ``median`` reference (the others are counted); each row has both tests: the
    repeatability threshold of |ΔO| and Δt, and the limits k·u of the uncertainty test per axis.

    Returns
    -------
    Section or None
        None (section omitted) unless both drift.csv and details/history.csv exist.
    """
    drift, history = facts.tables.drift, facts.tables.history
    if drift is None or history is None:
        return None
    title = "History and drift"
    if drift.height == 0:
        return Section(
            "drift", title, empty_reason="drift.csv has no rows: no history to compare with yet."
        )
    drift = _with_u_columns(drift)
    ordered = _shown_drift_rows(drift, facts)
    blocks: list[Block] = [
        _drift_summary(drift),
        _drift_table(drift, ordered, facts.frame),
        *_positioner_drift_table(facts.tables.positioner_drift),
        _drift_trend(drift, history, facts),
    ]
    return Section("drift", title, tuple(blocks))


def _positioner_drift_table(table: pl.DataFrame | None) -> list[Block]:
    """positioner_drift.csv's flagged rows and its rows against the median, flagged first:
    each positioner's apparent motion from tonight's recalibration (docs/operations.md)."""
    if table is None or table.filter(pl.col("n_history") > 0).height == 0:
        return []
    shown = table.filter(pl.col("flagged") | (pl.col("reference") == "median")).sort(
        pl.col("flagged").not_(), "positioner", "method", maintain_order=True
    )
    translation = ("dx_um", "dy_um", "dz_um")
    rows = []
    for row in shown.iter_rows(named=True):
        applied = row["u_test"] == "applied"
        limit = [row["k"] * float(row[f"u_{c}"]) for c in translation] if applied else []
        rows.append(
            (
                Cell(row["positioner"], header=True),
                Cell(row["method"]),
                Cell(row["reference"]),
                num(fmt(row["n_history"], "count")),
                num(fmt_vector([float(row[c]) for c in translation], "um")),
                num(fmt_vector(limit, "um") if applied else "—"),
                num(fmt(row["ratio_u"], "ratio") if applied else "—"),
                Cell(
                    "FLAGGED (u)" if row["flagged"] else "no", "fail" if row["flagged"] else "pass"
                ),
            )
        )
    caption = (
        "Positioners (positioner_drift.csv): the apparent motion of each positioner's "
        "reference point that tonight's recalibration of its sensors causes at their working "
        "readings, against the reference, with the limit k·u per axis; flagged rows and the "
        f"rows against the median ({table.height - shown.height} more in the file; rotations "
        "there too; docs/operations.md)."
    )
    headings = (
        "Positioner",
        "Method",
        "Reference",
        "History runs",
        "Apparent u [x y z] (µm)",
        "k·u limit [x y z] (µm)",
        "max |x| / u",
        "Flagged",
    )
    return [Table(caption, headings, tuple((r,) for r in rows), "table-positioner-drift")]


def _shown_drift_rows(drift: pl.DataFrame, facts: Facts) -> list[dict[str, Any]]:
    """The rows of the table: every flagged row, and the report frame's rows against the median;
    flagged first, then by falling |ΔO| (NaN last), then in the report's method order."""
    method_rank = {m: i for i, m in enumerate(facts.methods)}
    shown = drift.filter(
        pl.col("flagged") | ((pl.col("frame") == facts.frame) & (pl.col("reference") == "median"))
    )
    return sorted(
        shown.iter_rows(named=True),
        key=lambda r: (
            not r["flagged"],
            -(r["shift_o_um"] if r["shift_o_um"] == r["shift_o_um"] else -1.0),
            method_rank.get(r["method"], 99),
        ),
    )


def _drift_cells(row: dict[str, Any]) -> tuple[Cell, ...]:
    """One row of drift.csv as the table's cells (:data:`_DRIFT_HEADINGS`)."""
    flagged = bool(row["flagged"])
    applied = row["u_test"] == "applied"
    return (
        Cell(row["sensor_id"], header=True),
        Cell(row["method"]),
        Cell(row["frame"]),
        Cell(row["reference"]),
        num(fmt(row["n_history"], "count")),
        num(fmt_vector([row["shift_o_x_um"], row["shift_o_y_um"], row["shift_o_z_um"]], "um")),
        num(f"{fmt(row['shift_o_um'], 'um')} / {fmt(row['threshold_o_um'], 'um')}"),
        num(_limit_vector(row)),
        num(f"{fmt(row['shift_t_deg'], 'deg')} / {fmt(row['threshold_t_deg'], 'deg')}"),
        num(fmt(row["k"] * row["u_shift_t_deg"], "deg") if applied else "—"),
        Cell(
            _FLAG_TEXT.get(str(row["flag_reason"]), "FLAGGED") if flagged else "no",
            "fail" if flagged else "pass",
        ),
    )


def _drift_summary(drift: pl.DataFrame) -> Paragraph:
    """How many combinations shifted beyond a limit (and how many by the u test)."""
    n_flagged = int(drift["flagged"].sum())
    n_by_u = int(drift["flagged_u"].sum())
    return Paragraph(
        f"{n_flagged} of {drift.height} sensor/method/frame/reference combinations shifted "
        f"beyond a limit against the nightly history ({n_by_u} by the uncertainty test; "
        "flagged first).",
        "fail" if n_flagged else "note",
    )


def _drift_table(drift: pl.DataFrame, ordered: list[dict[str, Any]], frame: str) -> Table:
    """The drift table: the shown rows with both tests, and its caption."""
    groups = tuple((_drift_cells(row),) for row in ordered)
    return Table(
        _drift_table_caption(drift, len(ordered), frame), _DRIFT_HEADINGS, groups, "table-drift"
    )


def _drift_table_caption(drift: pl.DataFrame, n_shown: int, frame: str) -> str:
    """The drift table's caption: what it shows, the two tests, where the u test did not apply."""
    not_applied = drift.filter((pl.col("u_test") != "applied") & (pl.col("n_history") > 0))
    reasons = sorted(set(not_applied["u_test"].to_list()))
    return (
        "Shift of O and t against the reference of the history (drift.csv): flagged rows, "
        f"and the {frame.upper()} rows against the median of the last runs "
        f"({drift.height - n_shown} more unflagged rows in drift.csv). Two tests: "
        "|ΔO| and Δt against the repeatability thresholds, and each axis of ΔO and Δt "
        "against k·√(u₁² + u₂²), the combined standard uncertainty of the two results "
        "(docs/operations.md)."
        + (
            f" The u test did not apply to {not_applied.height} rows: "
            + "; ".join(r.removeprefix("not applied: ") for r in reasons)
            + "."
            if not_applied.height
            else ""
        )
    )


def _drift_trend(drift: pl.DataFrame, history: pl.DataFrame, facts: Facts) -> Block:
    """The trend plot of O and t over the history (flagged sensors first), or why there is none."""
    flagged_first = [
        *drift.filter(pl.col("flagged"))["sensor_id"].unique(maintain_order=True).to_list(),
        *facts.ok_sensors,
    ]
    sensors = list(dict.fromkeys(flagged_first))
    in_history = history["method"].unique(maintain_order=True).to_list()
    methods = [
        *(m for m in facts.methods if m in in_history),  # the report's order, main method first
        *(m for m in in_history if m not in facts.methods),
    ]
    figure, drawn = drift_figure(history, sensors, methods, facts.frame)
    if figure is None:
        return Paragraph(
            f"details/history.csv has no {facts.frame.upper()} rows: no trend plot.", "empty"
        )
    skipped = [s for s in sensors if s not in drawn and s in set(history["sensor_id"])]
    return make_figure(
        figure, "fig-drift", _drift_figure_caption(facts.frame, methods, len(drawn), skipped)
    )


def _drift_figure_caption(frame: str, methods: list[str], n_drawn: int, skipped: list[str]) -> str:
    """The trend plot's caption: what is drawn, the bands, the sensors not drawn."""
    return (
        f"O and t over the history (details/history.csv), {frame.upper()}, "
        f"per method ({', '.join(methods)}): each axis of O minus the method's median "
        "over the runs (µm), and t's angle from the method's median direction (°); "
        "the bands are U = 2u around each night's value (no band for runs recorded "
        "without u)."
        + (
            f" Not drawn (at most {n_drawn} sensors, flagged first): " + ", ".join(skipped) + "."
            if skipped
            else ""
        )
    )
