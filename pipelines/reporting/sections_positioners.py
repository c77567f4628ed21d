"""Section: each positioner's motion through the stages with its U bands (the paper's Fig. 12
style, docs/method.md §9), from positioners.csv; absent when the run has no positioners."""

from __future__ import annotations

import numpy as np
import polars as pl

from pipelines.reporting.blocks import Block, Cell, Paragraph, Section, Table, num
from pipelines.reporting.drawing import _style
from pipelines.reporting.facts import WEIGHTED, Facts
from pipelines.reporting.figures import SERIES_MARGINS, _grid
from pipelines.reporting.formatting import fmt_vector
from pipelines.reporting.sections_fit import make_figure
from pipelines.reporting.style import SERIES_COLORS, mpl_text

#: positioners.csv ``method`` of the solve with each sensor's recommended method.
RECOMMENDED = "recommended"
#: Positioners drawn and tabulated at most (the rest are in positioners.csv): bounds the size.
MAX_POSITIONERS = 12
TRANSLATION = ("dx_um", "dy_um", "dz_um")
ROTATION = ("rx_urad", "ry_urad", "rz_urad")
K = 2.0


def _figure(rows: pl.DataFrame, names: list[str], stages: list[str]) -> object:
    """One row of panels per positioner: translation (µm) left, rotation (µrad) right; each
    component's value per stage with its band ± U (k = 2)."""
    with _style():
        figure, axes = _grid(2 * len(names), 2, 1.35, SERIES_MARGINS)
        x = np.arange(len(stages))
        for index, name in enumerate(names):
            own = rows.filter(pl.col("positioner") == name)
            order = {s: k for k, s in enumerate(stages)}
            own = own.sort(pl.col("stage").replace_strict(order, default=len(order)))
            for ax, components, unit in (
                (axes[2 * index], TRANSLATION, "µm"),
                (axes[2 * index + 1], ROTATION, "µrad"),
            ):
                for c, component in enumerate(components):
                    value = own[component].to_numpy().astype(float)
                    band = K * own[f"u_{component}"].to_numpy().astype(float)
                    if not np.any(np.isfinite(value)):
                        continue
                    color = SERIES_COLORS[c % len(SERIES_COLORS)]
                    ax.plot(
                        x,
                        value,
                        color=color,
                        linewidth=0.8,
                        marker="o",
                        markersize=2,
                        label=component.split("_")[0],
                    )
                    ax.fill_between(
                        x, value - band, value + band, color=color, alpha=0.2, linewidth=0.0
                    )
                ax.set_ylabel(f"{mpl_text(name)}\n({unit})", fontsize=6.5)
                ax.set_xticks(x, [mpl_text(s) for s in stages], fontsize=5.5, rotation=20)
                if ax.has_data():
                    ax.legend(loc="upper left", fontsize=5.5, frameon=True)
                else:
                    ax.set_yticks([])
                    ax.text(
                        0.5,
                        0.5,
                        "translation model: no rotation",
                        ha="center",
                        va="center",
                        fontsize=6.0,
                        transform=ax.transAxes,
                    )
    return figure


def positioners_section(facts: Facts) -> Section | None:
    """Each positioner's translation (and rotation) through the stages: the ``recommended`` solve
    (each sensor with its recommended method), else the weighted method's."""
    table = facts.tables.positioners
    if table is None:
        return None
    title = "Positioners: their motion through the stages"
    shown_method = RECOMMENDED if RECOMMENDED in table["method"].to_list() else WEIGHTED
    rows = table.filter(pl.col("method") == shown_method)
    label = "each sensor with its recommended method" if shown_method == RECOMMENDED else "weighted"
    if rows.height == 0:
        return Section(
            "positioners",
            title,
            empty_reason="positioners.csv has no rows: every layout was refused (run.json "
            "positioners says why).",
        )
    names = rows["positioner"].unique(maintain_order=True).to_list()
    shown = names[:MAX_POSITIONERS]
    stages = rows["stage"].unique(maintain_order=True).to_list()
    blocks: list[Block] = [
        Paragraph(
            "The motion of each positioner's reference point from the sensors watching it "
            "(docs/method.md §9): translation with 3–5 sensors, rigid motion with 6 or more, "
            f"from the temperature-corrected stage offsets, {label}; bands ± U (k = 2)."
            + (
                f" The first {MAX_POSITIONERS} of {len(names)} positioners are shown; the others "
                "are in positioners.csv."
                if len(names) > MAX_POSITIONERS
                else ""
            )
        ),
        make_figure(
            _figure(rows.filter(pl.col("positioner").is_in(shown)), shown, stages),
            "fig-positioners",
            f"Motion of each positioner after each stage (positioners.csv, {label}): "
            "translation of the reference point (left, µm) and rotation about it (right, µrad), "
            "each with its band ± U (k = 2).",
        ),
    ]
    groups = []
    for name in shown:
        group = []
        for row in rows.filter(pl.col("positioner") == name).iter_rows(named=True):
            u = [K * float(row[f"u_{c}"]) for c in TRANSLATION]
            rotation = [row[c] for c in ROTATION]
            group.append(
                (
                    Cell(name, header=True),
                    Cell(row["stage"]),
                    Cell(row["model"]),
                    num(fmt_vector([float(row[c]) for c in TRANSLATION], "um")),
                    num(fmt_vector(u, "um")),
                    num(
                        fmt_vector([float(v) for v in rotation], "um")
                        if all(v is not None for v in rotation)
                        else "—"
                    ),
                    Cell(row["verdict"]),
                )
            )
        groups.append(tuple(group))
    blocks.append(
        Table(
            f"Positioners per stage (positioners.csv, {label}): translation u of the reference "
            "point and its U (k = 2), rotation θ about it, and the ISO 14253-1 verdict of |u| "
            "against the tolerance (pass only when |u| + U fits inside it; run.json positioners "
            "gives each verdict's reason).",
            (
                "Positioner",
                "Stage",
                "Model",
                "u [x y z] (µm)",
                "U [x y z] (µm)",
                "θ [x y z] (µrad)",
                "Verdict",
            ),
            tuple(groups),
            "table-positioners",
        )
    )
    return Section("positioners", title, tuple(blocks))
