"""The "Pose design" section (planned calibration poses, docs/planning.md): what the dataset's
poses could deliver (Cramér–Rao bound) beside what the repeats delivered and what the paper's grid
would give at the same number of samples, and the smallest O and t errors each validation set could
detect.

Reads details/pose_design.csv and details/validation_sensitivity.csv (pipelines.run.pose_design) and
repeatability.csv.
"""

from __future__ import annotations

import polars as pl

from pipelines.reporting.blocks import Block, Cell, Paragraph, Section, Table, num
from pipelines.reporting.capping import print_capped
from pipelines.reporting.facts import WEIGHTED, Facts
from pipelines.reporting.formatting import fmt, fmt_vector

TITLE = "Pose design"


def _observed(facts: Facts) -> dict[str, tuple[list[float], float, int]]:
    table = facts.tables.repeatability
    if table is None:
        return {}
    rows = table.filter((pl.col("method") == WEIGHTED) & (pl.col("n_repeats") >= 2))
    if "frame" in rows.columns:
        rows = rows.filter(pl.col("frame") == "cpcs") if "cpcs" in rows["frame"] else rows
    return {
        str(r["sensor_id"]): (
            [r["sd_o_x_um"], r["sd_o_y_um"], r["sd_o_z_um"]],
            float(r["sd_t_deg"]),
            int(r["n_repeats"]),
        )
        for r in rows.iter_rows(named=True)
    }


def pose_design_section(facts: Facts) -> Section:
    """Predicted SD of this design and of the paper's grid, the observed SD, validation MDE."""
    design = facts.tables.pose_design
    if design is None or design.height == 0:
        return Section(
            "pose-design",
            TITLE,
            empty_reason="details/pose_design.csv is absent or empty (no sensor was calibrated).",
        )
    observed = _observed(facts)
    groups = []
    for sensor in facts.ok_sensors:
        group = []
        for row in design.filter(pl.col("sensor_id") == sensor).iter_rows(named=True):
            group.append(
                (
                    Cell(sensor, header=True),
                    Cell(f"{row['design']} (predicted)"),
                    num(fmt(row["n_samples"], "count")),
                    num(fmt(row["max_tilt_deg"], "deg")),
                    num(fmt_vector([row["reading_min_mm"], row["reading_max_mm"]], "mm")),
                    num(fmt_vector([row["sd_o_x_um"], row["sd_o_y_um"], row["sd_o_z_um"]], "um")),
                    num(fmt(row["sd_o_across_um"], "um")),
                    num(fmt(row["sd_t_deg"], "deg")),
                )
            )
        if sensor in observed and group:
            sd_o, sd_t, repeats = observed[sensor]
            group.append(
                (
                    Cell(sensor, header=True),
                    Cell(f"dataset (observed over {repeats} repeats)"),
                    num("—"),
                    num("—"),
                    num("—"),
                    num(fmt_vector(sd_o, "um")),
                    num("—"),
                    num(fmt(sd_t, "deg")),
                )
            )
        if group:
            groups.append(tuple(group))
    columns = (
        "Sensor",
        "Design",
        "Samples",
        "Max tilt (°)",
        "Readings [min max] (mm)",
        "SD O [x y z] (µm)",
        "SD O across beam (µm)",
        "SD t (°)",
    )
    caption = (
        "Predicted SD of one calibration run (Cramér–Rao bound of the 5-DOF point-to-plane "
        "model at the weighted O and t) for this dataset's first run and for the paper's grid "
        "(±0.6° in 0.3° steps, ±1 mm) at the same number of samples and the same noise (the "
        "unweighted fit's residual RMS, details/pose_design.csv), beside the SD observed over "
        "repeats (repeatability.csv, weighted, CPCS). microdisp plan designs poses that lower it."
    )
    across_um = {  # the worst predicted SD across the beam of each sensor's designs
        str(sensor): float(value)
        for sensor, value in design.group_by("sensor_id")
        .agg(pl.col("sd_o_across_um").max())
        .iter_rows()
        if value is not None
    }
    table = Table(caption, columns, tuple(groups), "table-pose-design")
    blocks: list[Block] = [*print_capped(table, across_um, "predicted SD across the beam")]
    blocks.extend(_validation_blocks(facts))
    return Section("pose-design", TITLE, tuple(blocks))


def _validation_blocks(facts: Facts) -> list[Block]:
    table = facts.tables.validation_sensitivity
    if table is None or table.height == 0:
        return [
            Paragraph(
                "No validation set (validation/planes.csv and readings.csv): no detectable "
                "error to state.",
                "note",
            )
        ]
    rows = tuple(
        (
            (
                Cell(str(r["sensor_id"]), header=True),
                num(f"{r['n_poses']} × {r['n_readings']}"),
                num(fmt(r["max_tilt_deg"], "deg")),
                num(fmt_vector([r["mde_o_x_um"], r["mde_o_y_um"], r["mde_o_z_um"]], "um")),
                num(fmt(r["mde_t_deg"], "deg")),
            ),
        )
        for r in table.iter_rows(named=True)
        if str(r["sensor_id"]) in facts.ok_sensors
    )
    columns = (
        "Sensor",
        "Poses × readings",
        "Max tilt (°)",
        "Smallest detectable O error [x y z] (µm)",
        "Smallest detectable t error (°)",
    )
    caption = (
        "What each validation set can see (details/validation_sensitivity.csv): the smallest "
        "error of O per axis and of t (in its least visible direction) that a least-squares test "
        "of the validation errors would detect at the 5 % level with 80 % power. The CMM-plane "
        "test sees an error across the beam only through the planes' tilt: errors of O and t "
        "below these values pass it unseen."
    )
    return [Table(caption, columns, rows, "table-validation-sensitivity")]
