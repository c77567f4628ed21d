"""Section "Uncertainty": values with U (k = 2), the budget per sensor, what is not modelled.

Drawn from calibration.csv / repeatability.csv (u columns), details/uncertainty_budget.csv and
run.json ``uncertainty`` (docs/uncertainty.md).
"""

from __future__ import annotations

import math

import polars as pl

from pipelines.reporting.blocks import (
    Block,
    Cell,
    Items,
    Paragraph,
    Section,
    Subheading,
    Table,
    num,
)
from pipelines.reporting.capping import print_capped_blocks
from pipelines.reporting.facts import WEIGHTED, Facts
from pipelines.reporting.formatting import fmt, fmt_vector

K = 2.0
SOURCE_NAMES = {
    "type_a": "Type A (fit residuals)",
    "hexapod": "Hexapod pose repeatability",
    "plane": "CMM plane (pose 0)",
    "linearity": "Sensor linearity",
    "form": "Plane form",
    "registration": "Registration (datum holes)",
    "combined": "Combined",
}


def _expanded(row: dict[str, object], column: str) -> float:
    value = row.get(column)
    return K * float(value) if isinstance(value, int | float) else math.nan


def uncertainty_section(facts: Facts) -> Section:
    """Values with U (k = 2) per sensor and method, and each sensor's budget."""
    title = "Uncertainty"
    run = facts.run
    info = run.get("uncertainty") or {}
    blocks: list[Block] = []
    k = float(info.get("k", K)) if isinstance(info, dict) else K
    inputs = info.get("inputs") if isinstance(info, dict) else None
    declared = (
        ", ".join(f"{key} = {value:g}" for key, value in sorted(inputs.items()))
        if isinstance(inputs, dict) and inputs
        else "none"
    )
    blocks.append(
        Paragraph(
            f"Expanded uncertainties U = k u with k = {k:g} (about 95 % for a normal "
            "distribution); the results files carry u (k = 1). Type B inputs declared in "
            f"dataset.toml [uncertainty]: {declared}."
        )
    )
    defaulted = info.get("defaulted_inputs") if isinstance(info, dict) else None
    if isinstance(defaulted, dict) and any(defaulted.values()):
        sid, first = next((sid, entry) for sid, entry in sorted(defaulted.items()) if entry)
        items = "; ".join(
            f"{name} = {float(entry['value']):.3g} "
            f"({str(entry['source']).removeprefix('default: ')})"
            for name, entry in dict(first).items()
        )
        blocks.append(
            Paragraph(
                "Taken from their instrument class because dataset.toml does not declare them "
                f"(docs/uncertainty.md; values of {sid}, every sensor's in calibration.csv "
                f"defaulted_inputs): {items}."
            )
        )
    values = _values_table(facts)
    if values is not None:
        blocks.append(values)
    budget = facts.tables.uncertainty_budget
    if budget is not None and budget.height > 0:
        frame = facts.frame if facts.frame in set(budget["frame"].to_list()) else "cpcs"
        mean = budget.filter(
            (pl.col("repeat") == -1) & (pl.col("method") == WEIGHTED) & (pl.col("frame") == frame)
        )
        per_sensor: dict[str, tuple[Block, ...]] = {}
        combined_um: dict[str, float] = {}
        for sensor_id in facts.ok_sensors:
            own = mean.filter(pl.col("sensor_id") == sensor_id)
            if own.height == 0:
                continue
            per_sensor[sensor_id] = (
                Subheading(f"Budget of {sensor_id}"),
                _budget_table(sensor_id, own, frame),
            )
            total = own.filter(pl.col("source") == "combined")
            if total.height:
                u_um = total.select("u_o_x_um", "u_o_y_um", "u_o_z_um").row(0)
                combined_um[sensor_id] = math.hypot(  # a 0 µm u stays 0, an absent one is NaN
                    *(math.nan if u is None else float(u) for u in u_um)
                )
        blocks += print_capped_blocks(
            per_sensor, combined_um, "combined U(O)", "details/uncertainty_budget.csv"
        )
    not_modelled = info.get("not_modelled") if isinstance(info, dict) else None
    if isinstance(not_modelled, list) and not_modelled:
        blocks.append(Paragraph("Not modelled (not in any U above):"))
        blocks.append(Items(tuple(str(item) for item in not_modelled)))
    if len(blocks) == 1:
        return Section("uncertainty", title, tuple(blocks), empty_reason=None)
    return Section("uncertainty", title, tuple(blocks))


def _values_table(facts: Facts) -> Table | None:
    rep = facts.tables.repeatability
    if rep is None or rep.height == 0 or "u_o_x_um" not in rep.columns:
        return None
    verdicts = facts.run.get("verdicts") or {}
    groups = []
    for row in rep.sort("sensor_id", "method").iter_rows(named=True):
        entry = verdicts.get(row["sensor_id"], {}).get(row["method"], {})
        verdict = str(entry.get("verdict", "—")) if isinstance(entry, dict) else "—"
        cls = {"pass": "pass", "fail": "fail"}.get(verdict, "")
        groups.append(
            (
                (
                    Cell(str(row["sensor_id"]), header=True),
                    Cell(str(row["method"])),
                    num(fmt_vector([row["o_x_mm"], row["o_y_mm"], row["o_z_mm"]], "mm")),
                    num(
                        fmt_vector(
                            [_expanded(row, f"u_o_{a}_um") for a in "xyz"],
                            "um",
                        )
                    ),
                    num(fmt_vector([row["t_x"], row["t_y"], row["t_z"]], "unit")),
                    num(fmt(_expanded(row, "u_t_deg"), "deg")),
                    Cell(verdict, cls),
                ),
            )
        )
    caption = (
        "Mean of the repeats (repeatability.csv, CPCS) with its expanded uncertainty U (k = 2): "
        "random contributions average over the repeats, common-mode ones (plane, linearity, "
        "form) do not. Verdict: ISO 14253-1 decision of the accuracy error against the "
        "tolerance (accuracy.csv)."
    )
    columns = (
        "Sensor",
        "Method",
        "O [x y z] (mm)",
        "U(O) [x y z] (µm)",
        "t [x y z]",
        "U(t) (°)",
        "Verdict",
    )
    return Table(caption, columns, tuple(groups), "table-uncertainty-values")


def _budget_table(sensor_id: str, rows: pl.DataFrame, frame: str) -> Table:
    groups = []
    for row in rows.iter_rows(named=True):
        source = str(row["source"])
        name = SOURCE_NAMES.get(source, source)
        if row.get("in_type_a"):
            name += " (held by Type A, not added)"
        groups.append(
            (
                (
                    Cell(name, header=True),
                    *(num(fmt(_expanded(row, f"u_o_{a}_um"), "um")) for a in "xyz"),
                    num(fmt(_expanded(row, "u_t_deg"), "deg")),
                ),
            )
        )
    caption = (
        f"Uncertainty budget of {sensor_id} (weighted, mean of the repeats, {frame.upper()}): "
        "each source's expanded contribution U (k = 2) to each component of O and to t "
        "(details/uncertainty_budget.csv); Combined is their root sum of squares."
    )
    columns = ("Source", "U(O_x) (µm)", "U(O_y) (µm)", "U(O_z) (µm)", "U(t) (°)")
    return Table(caption, columns, tuple(groups), f"table-budget-{sensor_id}")
