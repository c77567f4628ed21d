"""Sections that check the calibration: accuracy (5), registration (7), error budget (9)."""

from __future__ import annotations

import math

import polars as pl

from pipelines.reporting.blocks import Block, Cell, Paragraph, Section, Subheading, Table, num
from pipelines.reporting.budget import error_budget
from pipelines.reporting.capping import print_capped
from pipelines.reporting.facts import WEIGHTED, Facts
from pipelines.reporting.figures import accuracy_figure
from pipelines.reporting.formatting import fmt, fmt_q
from pipelines.reporting.sections_fit import FIRST_REPEAT_NOTE, make_figure, parameter_table

SOURCE_TEXT = {
    "validation": "CMM validation planes",
    "holdout": "hold-out calibration samples (k-fold)",
}


def accuracy_sources(facts: Facts) -> dict[str, str]:
    """Where each sensor's accuracy errors come from: details source column, else run.json."""
    sources: dict[str, str] = {}
    errors = facts.tables.accuracy_errors
    if errors is not None and "source" in errors.columns:
        for sensor, group in errors.group_by("sensor_id", maintain_order=True):
            values = sorted(set(group["source"].drop_nulls().to_list()))
            if values:
                sources[str(sensor[0])] = "+".join(values)
    for info in facts.sensors:
        if info.sensor_id not in sources and info.accuracy_source:
            sources[info.sensor_id] = info.accuracy_source
    return sources


def accuracy_section(facts: Facts) -> Section:
    """Section 5: box plots and numbers of the projection errors (Fig. 9)."""
    title = "Accuracy"
    accuracy = facts.tables.accuracy
    if accuracy is None:
        return Section("accuracy", title, empty_reason="accuracy.csv is absent.")
    if accuracy.height == 0:
        return Section(
            "accuracy",
            title,
            empty_reason=(
                "accuracy.csv has no rows: the dataset has no validation planes (validation/) and "
                "no "
                "hold-out errors were written, so no accuracy figure can be stated."
            ),
        )
    sources = accuracy_sources(facts)
    order = [s for s in facts.ok_sensors if s in set(accuracy["sensor_id"].to_list())]
    order += [
        s for s in accuracy["sensor_id"].unique(maintain_order=True).to_list() if s not in order
    ]
    used = sorted({sources.get(s, "unknown") for s in order})
    source_text = "; ".join(
        f"{SOURCE_TEXT.get(src, src)}: "
        + ", ".join(s for s in order if sources.get(s, "unknown") == src)
        for src in used
    )
    blocks: list[Block] = [
        Paragraph(
            "Projection error e = n · (O + δ t) + d of each test reading onto its independently "
            "known plane (docs/method.md §7), in µm. Sources — " + source_text + "."
        )
    ]
    figure = accuracy_figure(accuracy, order)
    if figure is not None:
        blocks.append(
            make_figure(
                figure,
                "fig-accuracy",
                (
                    "Accuracy per sensor, weighted (hatched /, solid median) vs unweighted "
                    "(hatched \\, "
                    "dashed median); box Q1–median–Q3 and whiskers at min and max, drawn from "
                    "accuracy.csv."
                ),
            )
        )
    groups = []
    for sensor in order:
        group = []
        for row in accuracy.filter(pl.col("sensor_id") == sensor).iter_rows(named=True):
            group.append(
                (
                    Cell(sensor, header=True),
                    Cell(SOURCE_TEXT.get(sources.get(sensor, ""), sources.get(sensor, "unknown"))),
                    Cell(row["method"]),
                    num(fmt(row["n"], "count")),
                    *[
                        num(fmt(row[c], "um"))
                        for c in ("min_um", "q1_um", "median_um", "q3_um", "max_um", "rms_um")
                    ],
                )
            )
        groups.append(tuple(group))
    columns = (
        "Sensor",
        "Source",
        "Method",
        "n",
        "Min (µm)",
        "Q1 (µm)",
        "Median (µm)",
        "Q3 (µm)",
        "Max (µm)",
        "RMS (µm)",
    )
    blocks.append(
        Table(
            "Accuracy statistics (accuracy.csv, quantiles by linear interpolation).",
            columns,
            tuple(groups),
            "table-accuracy",
        )
    )
    return Section("accuracy", title, tuple(blocks))


def registration_section(facts: Facts) -> Section:
    """Section 7: per-hole residuals, station RMS and the WCS results (Table 3)."""
    title = "Registration to the world frame"
    holes = facts.tables.registration
    has_wcs = facts.first_repeat is not None and "wcs" in set(facts.first_repeat["frame"])
    if (holes is None or holes.height == 0) and not has_wcs:
        return Section(
            "registration",
            title,
            empty_reason=(
                f"Results stay in CPCS (run.json frame = {facts.frame}): the dataset has no laser-"
                "tracker datum holes (tracker/datum_holes.csv), so there is no registration."
            ),
        )
    blocks: list[Block] = []
    if holes is None or holes.height == 0:
        blocks.append(
            Paragraph(
                "details/registration.csv is absent or empty: per-hole residuals cannot be shown.",
                "empty",
            )
        )
    else:
        groups = []
        station_rms_um: dict[str, float] = {}
        for sensor in [s for s in facts.ok_sensors if s in set(holes["sensor_id"].to_list())]:
            own = holes.filter(pl.col("sensor_id") == sensor)
            group: list[tuple[Cell, ...]] = [
                (
                    Cell(sensor, header=True),
                    Cell(row["hole_id"]),
                    *[num(fmt(row[c], "um")) for c in ("dx_um", "dy_um", "dz_um", "residual_um")],
                )
                for row in own.iter_rows(named=True)
            ]
            norms = own["residual_um"].to_numpy()
            rms_um = math.sqrt(float((norms**2).mean()))
            station_rms_um[sensor] = rms_um
            group.append(
                (
                    Cell(sensor, header=True),
                    Cell(f"RMS over {own.height} holes", "diff"),
                    num(""),
                    num(""),
                    num(""),
                    num(fmt(rms_um, "um"), "total"),
                )
            )
            groups.append(tuple(group))
        blocks.append(Subheading("Datum-hole residuals per station"))
        table = Table(
            "Residual of each datum hole after the rigid fit CPCS → WCS (measured WCS − "
            "transformed CPCS, details/registration.csv), and the station RMS of the residual "
            "norms.",
            ("Sensor", "Hole", "dx (µm)", "dy (µm)", "dz (µm)", "|r| (µm)"),
            tuple(groups),
            "table-registration",
        )
        blocks += print_capped(table, station_rms_um, "station RMS")
    wcs = parameter_table(
        facts,
        "wcs",
        "table-wcs",
        "In situ calibration results in the WCS, weighted method (the paper's Table 3). "
        + FIRST_REPEAT_NOTE,
        methods=(WEIGHTED,),
    )
    blocks.append(Subheading("Calibrated parameters in the WCS"))
    blocks.append(
        wcs
        if wcs is not None
        else Paragraph("calibration.csv has no WCS rows for the weighted method.", "empty")
    )
    return Section("registration", title, tuple(blocks))


def budget_section(facts: Facts) -> Section:
    """Section 9: monitoring error + tracker WCS error against the tolerance."""
    title = "Error budget"
    worst = facts.worst
    if worst is None:
        return Section(
            "budget",
            title,
            empty_reason=(
                "No accuracy figure of the weighted method (accuracy.csv has no weighted rows), so "
                "the 3-D monitoring error — the first term of the budget — is unknown."
            ),
        )
    in_wcs = facts.frame == "wcs"
    budget = error_budget(
        worst.error_um,
        tolerance_um=facts.tolerance_um,
        tracker_mpe_um=facts.tracker_mpe_um,
        working_range_m=facts.working_range_m,
        include_tracker=in_wcs,
    )
    tol = f"±{fmt_q(budget.tolerance_um, 'um')}"

    def verdict(passes: bool) -> Cell:
        return Cell("PASS" if passes else "FAIL", "pass" if passes else "fail")

    rows: list[tuple[Cell, ...]] = [
        (
            Cell("3-D monitoring error", header=True),
            Cell(
                f"worst |e| of the weighted method ({worst.sensor_id}: "
                f"{fmt_q(worst.signed_um, 'um')}"
                ", accuracy.csv)"
            ),
            num(fmt(budget.monitoring_um, "um")),
            Cell(""),
        )
    ]
    if budget.tracker_um is not None:
        rows.append(
            (
                Cell("Laser-tracker WCS error", header=True),
                Cell(
                    f"MPE {fmt_q(budget.mpe_constant_um, 'um')} + {fmt(budget.mpe_per_m_um, 'um')} "
                    f"µm/m × {fmt_q(budget.working_range_m, 'm')} working range"
                ),
                num(fmt(budget.tracker_um, "um")),
                Cell(""),
            )
        )
    rows.append(
        (
            Cell("Linear sum", header=True),
            Cell(f"the paper's convention, against {tol}"),
            num(fmt(budget.linear_um, "um"), "total"),
            verdict(budget.linear_passes),
        )
    )
    rows.append(
        (
            Cell("Root-sum-square", header=True),
            Cell(f"independent terms, against {tol}"),
            num(fmt(budget.rss_um, "um"), "total"),
            verdict(budget.rss_passes),
        )
    )
    blocks: list[Block] = [
        Table(
            f"Error budget of absolute positions in the WCS against the tolerance {tol} "
            f"({facts.tolerance_source}). The paper: ±15 µm + ±57 µm = ±72 µm against ±76 µm.",
            ("Term", "How it is obtained", "Value (µm)", "Verdict"),
            tuple((row,) for row in rows),
            "table-budget",
        )
    ]
    if not in_wcs:
        blocks.insert(
            0,
            Paragraph(
                "Results stay in CPCS: no laser-tracker term applies, the budget is the monitoring "
                "error alone.",
                "note",
            ),
        )
    return Section("budget", title, tuple(blocks))
