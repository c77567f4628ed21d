"""Section "Method robust": the fitted characteristic with its band (beside the vendor table),
the plane's form map, the outliers on the residual plot, and the methods' differences in words.

Drawn from details/characteristic_curve.csv, details/plane_form.csv, details/outliers.csv,
details/samples.parquet, details/linearity.csv and calibration.csv (docs/robust.md).
"""

from __future__ import annotations

import numpy as np
import polars as pl

from pipelines.reporting.blocks import Block, Cell, Paragraph, Section, Table, num
from pipelines.reporting.capping import figure_sensors, shown_note
from pipelines.reporting.drawing import _style
from pipelines.reporting.facts import Facts
from pipelines.reporting.figures import Margins, _grid
from pipelines.reporting.formatting import fmt
from pipelines.reporting.sections_fit import make_figure

ROBUST = "robust"
MAX_POINTS = 3000


def robust_section(facts: Facts) -> Section:
    """The robust method's extra results, or why there are none."""
    title = "Method robust: characteristic, plane form, outliers"
    tables = facts.tables
    calibration = tables.calibration
    if calibration is None or ROBUST not in set(calibration["method"].to_list()):
        return Section("robust", title, empty_reason="calibration.csv has no robust rows.")
    sensors = [s for s in facts.ok_sensors if s in set(calibration["sensor_id"].to_list())]
    blocks: list[Block] = [Paragraph(_differences(facts, calibration, sensors))]
    blocks.append(_outlier_table(calibration, sensors))
    shown = figure_sensors(facts, sensors)
    capped = shown_note(shown, sensors)
    curve = tables.characteristic_curve
    if curve is not None and curve.height:
        figure = _characteristic_figure(curve, tables.linearity, shown)
        if figure is not None:
            blocks.append(
                make_figure(
                    figure,
                    "fig-characteristic",
                    "Fitted reading error e(δ) = δ − δ_true of each sensor (first repeat, "
                    "µm) with its ±1 standard-uncertainty band (details/characteristic_curve.csv)"
                    "; crosses: the vendor's linearity table where one is given." + capped,
                )
            )
    else:
        blocks.append(
            Paragraph(
                "No characteristic was fitted (order 0 for every sensor: the poses could not "
                "identify one, see run.json robust.characteristic_refused).",
                "note",
            )
        )
    form = tables.plane_form
    if form is not None and form.height:
        figure = _form_figure(form, shown)
        if figure is not None:
            blocks.append(
                make_figure(
                    figure,
                    "fig-plane-form",
                    "Form h of each station's calibration plane fitted to the CMM's points "
                    "(details/plane_form.csv, µm, in the plane's own frame u, v [mm]); "
                    "robust evaluates it where the beam meets the plane." + capped,
                )
            )
    else:
        blocks.append(Paragraph("No plane points were given: robust used the flat plane.", "note"))
    samples = tables.samples
    if samples is not None and samples.height:
        figure = _outlier_figure(samples, tables.outliers, shown)
        if figure is not None:
            blocks.append(
                make_figure(
                    figure,
                    "fig-robust-residuals",
                    "Residuals of method robust against the reading (first repeat, µm); red "
                    "crosses: samples flagged as outliers (details/outliers.csv), which get "
                    "zero weight." + capped,
                )
            )
    return Section("robust", title, tuple(blocks))


def _first(frame: pl.DataFrame) -> pl.DataFrame:
    first = frame.group_by("sensor_id").agg(pl.col("repeat").min())
    return frame.join(first, on=["sensor_id", "repeat"])


def _differences(facts: Facts, calibration: pl.DataFrame, sensors: list[str]) -> str:
    """Where robust and unweighted disagree by more than their predicted spread, in words."""
    cpcs = calibration.filter(pl.col("frame") == "cpcs")
    means = cpcs.group_by("sensor_id", "method").agg(
        pl.col("o_x_mm", "o_y_mm", "o_z_mm", "t_x", "t_y", "t_z").mean()
    )
    lines = []
    for sid in sensors:
        rows = {
            r["method"]: r for r in means.filter(pl.col("sensor_id") == sid).iter_rows(named=True)
        }
        if ROBUST not in rows or "unweighted" not in rows:
            continue
        a, b = rows[ROBUST], rows["unweighted"]
        do = 1e3 * float(
            np.linalg.norm(
                [a["o_x_mm"] - b["o_x_mm"], a["o_y_mm"] - b["o_y_mm"], a["o_z_mm"] - b["o_z_mm"]]
            )
        )
        dot = float(
            np.clip(a["t_x"] * b["t_x"] + a["t_y"] * b["t_y"] + a["t_z"] * b["t_z"], -1.0, 1.0)
        )
        dt = float(np.degrees(np.arccos(dot)))
        lines.append(f"{sid}: O differs by {do:.1f} µm, t by {dt:.3f}°")
    outliers = int(calibration.filter(pl.col("method") == ROBUST)["n_outliers"].sum() or 0)
    text = (
        "Method robust fits the sensor characteristic with O and t, uses the plane's measured "
        "form and down-weights outlying samples (docs/robust.md); the paper's methods assume a "
        "linear probe and a flat plane. Robust against unweighted (means over repeats, CPCS): "
        + ("; ".join(lines) if lines else "no sensor has both")
        + f". Robust flagged {outliers} sample(s) as outliers in all."
    )
    return text


def _outlier_table(calibration: pl.DataFrame, sensors: list[str]) -> Table:
    rows = calibration.filter((pl.col("method") == ROBUST) & (pl.col("frame") == "cpcs"))
    groups = []
    for sid in sensors:
        own = rows.filter(pl.col("sensor_id") == sid).sort("repeat")
        groups.append(
            tuple(
                (
                    Cell(sid, header=True),
                    num(str(r["repeat"])),
                    num(str(r["n_samples"])),
                    num(str(r["n_outliers"])),
                    num(fmt(r["residual_rms_um"], "um")),
                )
                for r in own.iter_rows(named=True)
            )
        )
    return Table(
        caption="Method robust per repeat: samples fitted, outliers flagged, residual RMS of the "
        "other samples (calibration.csv).",
        columns=("Sensor", "Repeat", "Samples", "Outliers", "Residual RMS (µm)"),
        groups=tuple(g for g in groups if g),
        name="tab-robust",
    )


#: Plane form maps: each panel's colour bar and its label right of it.
COLORBAR_MARGINS = Margins(right_in=0.45, wspace_in=0.95)


def _characteristic_figure(
    curve: pl.DataFrame, linearity: pl.DataFrame | None, sensors: list[str]
) -> object | None:
    curve = _first(curve)
    shown = [s for s in sensors if curve.filter(pl.col("sensor_id") == s).height]
    if not shown:
        return None
    with _style():
        figure, axes = _grid(len(shown), 3, 1.8)
        for ax, sid in zip(axes, shown, strict=True):
            own = curve.filter(pl.col("sensor_id") == sid).sort("delta_mm")
            x = own["delta_mm"].to_numpy()
            y = own["error_um"].to_numpy()
            u = own["u_error_um"].to_numpy()
            ax.fill_between(x, y - u, y + u, color="0.8", linewidth=0)
            ax.plot(x, y, color="black", linewidth=1.0)
            if linearity is not None:
                vendor = linearity.filter(pl.col("sensor_id") == sid)
                if vendor.height:
                    ax.plot(vendor["delta_mm"], vendor["error_um"], "x", color="tab:red")
            ax.set_title(sid)
            ax.set_xlabel("δ (mm)")
            ax.set_ylabel("e (µm)")
    return figure


def _form_figure(form: pl.DataFrame, sensors: list[str]) -> object | None:
    shown = [s for s in sensors if form.filter(pl.col("sensor_id") == s).height]
    if not shown:
        return None
    with _style():
        figure, axes = _grid(len(shown), 3, 2.0, COLORBAR_MARGINS)
        for ax, sid in zip(axes, shown, strict=True):
            own = form.filter(pl.col("sensor_id") == sid)
            u = np.unique(own["u_mm"].to_numpy())
            v = np.unique(own["v_mm"].to_numpy())
            h = own.sort("u_mm", "v_mm")["height_um"].to_numpy().reshape(u.size, v.size)
            mesh = ax.pcolormesh(u, v, h.T, shading="auto", cmap="RdBu_r", rasterized=True)
            figure.colorbar(mesh, ax=ax, label="h (µm)")
            ax.set_title(sid)
            ax.set_xlabel("u (mm)")
            ax.set_ylabel("v (mm)")
    return figure


def _outlier_figure(
    samples: pl.DataFrame, outliers: pl.DataFrame | None, sensors: list[str]
) -> object | None:
    robust = _first(samples.filter(pl.col("method") == ROBUST))
    shown = [s for s in sensors if robust.filter(pl.col("sensor_id") == s).height]
    if not shown:
        return None
    with _style():
        figure, axes = _grid(len(shown), 3, 1.8)
        for ax, sid in zip(axes, shown, strict=True):
            own = robust.filter(pl.col("sensor_id") == sid)
            if own.height > MAX_POINTS:
                own = own.sample(MAX_POINTS, seed=0)
            ax.plot(
                own["delta_mm"], own["residual_um"], ".", color="0.4", markersize=2, rasterized=True
            )
            if outliers is not None:
                repeat = int(own["repeat"][0])
                flagged = outliers.filter(
                    (pl.col("method") == ROBUST)
                    & (pl.col("sensor_id") == sid)
                    & (pl.col("repeat") == repeat)
                )
                if flagged.height:
                    ax.plot(flagged["delta_mm"], flagged["residual_um"], "x", color="tab:red")
            ax.set_title(sid)
            ax.set_xlabel("δ (mm)")
            ax.set_ylabel("f (µm)")
    return figure
