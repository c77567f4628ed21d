"""Sections about monitoring: offsets through the assembly stages (8) and nightly drift."""

from __future__ import annotations

import polars as pl

from pipelines.reporting.blocks import Block, Cell, Paragraph, Section, Table, num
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
    baseline = facts.settings.get("baseline_stage")
    settled = facts.settings.get("settled_fraction")
    blocks: list[Block] = [
        Paragraph(
            "Offset δ − δ_ref of each sensor, δ_ref being the median reading of the baseline "
            "stage ("
            + (
                f"“{baseline}”, set in the run's settings"
                if baseline
                else "the first stage in time"
            )
            + "); D = (δ − δ_ref) t^W in WCS components (docs/method.md §6)."
        )
    ]
    if series is not None and series.height > 0:
        figure, plotted, available = monitoring_figure(
            series, facts.tables.stages, facts.ok_sensors
        )
        if figure is not None:
            decimated = (
                f" Decimated for plotting to {plotted} of {available} samples (min–max envelope "
                f"per bucket, at most {MAX_POINTS_PER_SERIES} points per sensor: every extreme "
                "kept)."
                if plotted < available
                else f" All {available} samples shown."
            )
            blocks.append(
                make_figure(
                    figure,
                    "fig-monitoring",
                    (
                        "Offset per positioner over the elapsed time "
                        "(details/monitoring_series.parquet); "
                        "stages shaded alternately grey and white, names on the top panel "
                        "(details/stages.csv)." + decimated
                    ),
                )
            )
    if monitoring is None or monitoring.height == 0:
        blocks.append(Paragraph("monitoring.csv has no rows: no stage summary.", "empty"))
        return Section("monitoring", title, tuple(blocks))
    groups = []
    rank = {sensor: index for index, sensor in enumerate(facts.ok_sensors)}
    weighted, robust = _method_rows(monitoring, WEIGHTED), _method_rows(monitoring, ROBUST)
    robust_d = {
        (r["sensor_id"], r["stage"]): [r["dx_um"], r["dy_um"], r["dz_um"]]
        for r in robust.iter_rows(named=True)
    }
    for stage in _stage_order(facts, weighted):
        group = []
        rows = weighted.filter(pl.col("stage") == stage)
        for row in sorted(
            rows.iter_rows(named=True), key=lambda r: rank.get(r["sensor_id"], 10**6)
        ):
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
            group.append(tuple(cells))
        groups.append(tuple(group))
    settled_text = (
        f"the final {fmt(100 * float(settled), 'count')} % of the stage"
        if settled is not None
        else "the final settled part of the stage"
    )
    blocks.append(
        Table(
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
    )
    return Section("monitoring", title, tuple(blocks))


def drift_section(facts: Facts) -> Section | None:
    """History and drift (nightly runs only): flagged shifts first, a trend plot per sensor.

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
    ordered = drift.sort(["flagged", "shift_o_um"], descending=[True, True])
    groups = []
    for row in ordered.iter_rows(named=True):
        flagged = bool(row["flagged"])
        groups.append(
            (
                (
                    Cell(row["sensor_id"], header=True),
                    Cell(row["method"]),
                    Cell(row["frame"]),
                    Cell(row["reference"]),
                    num(fmt(row["n_history"], "count")),
                    num(fmt(row["shift_o_um"], "um")),
                    num(
                        fmt_vector(
                            [row["shift_o_x_um"], row["shift_o_y_um"], row["shift_o_z_um"]], "um"
                        )
                    ),
                    num(fmt(row["threshold_o_um"], "um")),
                    num(fmt(row["shift_t_deg"], "deg")),
                    num(fmt(row["threshold_t_deg"], "deg")),
                    Cell("FLAGGED" if flagged else "no", "fail" if flagged else "pass"),
                ),
            )
        )
    n_flagged = int(drift["flagged"].sum())
    blocks: list[Block] = [
        Paragraph(
            f"{n_flagged} of {drift.height} sensor/method/frame combinations shifted beyond "
            "their threshold against the nightly history (flagged first).",
            "fail" if n_flagged else "note",
        ),
        Table(
            "Shift of O and t against the reference of the history (drift.csv).",
            (
                "Sensor",
                "Method",
                "Frame",
                "Reference",
                "History runs",
                "|ΔO| (µm)",
                "ΔO [x y z] (µm)",
                "Threshold O (µm)",
                "Δt (°)",
                "Threshold t (°)",
                "Flagged",
            ),
            tuple(groups),
            "table-drift",
        ),
    ]
    figure = drift_figure(history, facts.ok_sensors, WEIGHTED, facts.frame)
    if figure is not None:
        blocks.append(
            make_figure(
                figure,
                "fig-drift",
                (
                    f"Trend of O over the history (details/history.csv), weighted method, "
                    f"{facts.frame.upper()}: each axis minus its median over the runs, in µm."
                ),
            )
        )
    else:
        blocks.append(
            Paragraph(
                f"details/history.csv has no weighted {facts.frame.upper()} rows: no trend plot.",
                "empty",
            )
        )
    return Section("drift", title, tuple(blocks))
