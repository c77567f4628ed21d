"""The title block (1) and the problems section (10): what run.json says about the run."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl

from pipelines.reporting.blocks import Block, Cell, Items, Paragraph, Section, Table, num
from pipelines.reporting.facts import Facts, as_dict, epsilon_by_sensor
from pipelines.reporting.formatting import fmt, fmt_q, fmt_vector
from pipelines.run.conformity import redecide_verdicts


@dataclass(frozen=True)
class Verdict:
    """The at-a-glance verdict of the title block."""

    calibrated: int
    total: int
    failed: tuple[str, ...]
    worst_text: str
    passes: bool | None  # None: no accuracy figure (or undecided)
    undecided: bool = False  # ISO 14253-1: |e| within U of the tolerance


@dataclass(frozen=True)
class TitleBlock:
    """Identity of the run, its settings and the verdict."""

    dataset_id: str
    description: str
    rows: tuple[tuple[str, str, bool], ...]  # key, value, value is one long token (a path)
    settings: tuple[tuple[str, str], ...]
    verdict: Verdict
    #: Page 1's per-sensor table (recommended method, verdict, U(P), validation, blind spot).
    sensors_table: Table | None = None
    #: One line on what the verdict cannot see.
    blind_line: str = ""


def _epsilon_setting(facts: Facts) -> str:
    epsilon_mm = facts.settings.get("epsilon_mm")
    per_sensor = epsilon_by_sensor(facts)
    values = ", ".join(
        f"{s} {fmt_q(per_sensor[s], 'um')}" for s in facts.ok_sensors if s in per_sensor
    )
    if epsilon_mm is None:
        head = "default: RMS of the unweighted residuals of each run (docs/method.md §4)"
    else:
        head = f"set: {fmt_q(float(epsilon_mm), 'mm')} = {fmt_q(1000.0 * float(epsilon_mm), 'um')}"
    return f"{head}; used (first repeat): {values}" if values else head


#: The temporary name a results folder has while a run writes it (iotools.atomic_results_dir).
_TEMPORARY = re.compile(r"^\.(?P<id>.+)\.tmp-[^/]*$")


def results_folder_text(root: Path, run: Mapping[str, Any]) -> str:
    """The folder this report is in, as the reader has it.

    A run renders inside its temporary folder ``<out>/.<id>.tmp-…``, which is renamed to the
    results folder run.json names (relative to ``--out``) right after; ``microdisp report`` on a
    moved folder renders where the folder is now, not where it was first written.
    """
    folder = root.resolve()
    temporary = _TEMPORARY.match(folder.name)
    if temporary:
        recorded = run.get("results_dir")
        name = Path(str(recorded)).name if recorded else temporary.group("id")
        folder = folder.parent / name
    return f"{folder.name}/ (the folder this report is in: {folder})"


def title_block(facts: Facts) -> TitleBlock:
    """Section 1: dataset, run time, software, content hash, settings and verdict."""
    run = facts.run
    dataset = as_dict(run.get("dataset"))
    software = as_dict(run.get("software"))
    settings = facts.settings
    soft = " ".join(str(software[k]) for k in ("name", "version") if software.get(k))
    libs = ", ".join(  # every library run.json recorded, in its order
        f"{k} {v}" for k, v in software.items() if k not in ("name", "version") and v
    )
    rows = (
        ("Dataset", facts.dataset_id, True),
        ("Run", f"{run.get('started_at', '—')} → {run.get('finished_at', '—')} (UTC)", False),
        ("Software", f"{soft or 'unknown'}" + (f" ({libs})" if libs else ""), False),
        ("Input content hash", str(dataset.get("content_hash") or "— (run.json absent)"), True),
        ("Results frame", facts.frame.upper(), False),
        ("Results folder", results_folder_text(facts.tables.root, run), True),
    )
    pivot = settings.get("pivot_mm")
    settings_rows = (
        ("Histogram bins K (Eq. 18)", fmt(settings.get("bins"), "count")),
        ("Dead band ε (Eq. 19)", _epsilon_setting(facts)),
        (
            "Hexapod pivot c (CPCS)",
            f"{fmt_vector(list(pivot), 'mm')} mm"
            if isinstance(pivot, list)
            else "— (not recorded)",
        ),
        ("Tolerance", f"±{fmt_q(facts.tolerance_um, 'um')} ({facts.tolerance_source})"),
        (
            "Tracker MPE",
            f"{fmt_q(facts.tracker_mpe_um[0], 'um')} + "
            f"{fmt(facts.tracker_mpe_um[1], 'um')} µm/m over "
            f"{fmt_q(facts.working_range_m, 'm')}",
        ),
        ("Monitoring baseline stage", str(settings.get("baseline_stage") or "first stage in time")),
        ("Settled fraction of a stage", fmt(settings.get("settled_fraction"), "ratio")),
        ("Hold-out folds", fmt(settings.get("holdout_folds"), "count")),
    )
    worst = facts.worst
    if worst is None:
        worst_text = "no accuracy figure (accuracy.csv has no weighted rows)"
        passes = None
    else:
        passes = worst.error_um <= facts.tolerance_um
        worst_text = (
            f"worst accuracy error (weighted): {fmt_q(worst.error_um, 'um')} at "
            f"{worst.sensor_id}, against ±{fmt_q(facts.tolerance_um, 'um')}"
        )
    undecided = False
    decisions = iso_decisions(facts.run, facts.tolerance_um)
    if decisions:
        # The banner follows the worst sensor's recommended method (the monitored-point verdict).
        worst_sid, (decision, entry) = min(
            decisions.items(),
            key=lambda kv: (
                {"fail": 0, "undecided": 1}.get(kv[1][0], 2),
                -float(kv[1][1].get("error_um", 0.0)),
            ),
        )
        passes = None if decision == "undecided" else decision == "pass"
        undecided = decision == "undecided"
        worst_text = (
            f"worst sensor {worst_sid} ({entry.get('method', '')}, ISO 14253-1 on the monitored "
            f"point): {entry.get('reason', '')}; {worst_text}"
        )
    verdict = Verdict(
        calibrated=len(facts.ok_sensors),
        total=len(facts.sensors),
        failed=tuple(s.sensor_id for s in facts.failed_sensors),
        worst_text=worst_text,
        passes=passes,
        undecided=undecided,
    )

    return TitleBlock(
        facts.dataset_id,
        str(dataset.get("description") or ""),
        rows,
        settings_rows,
        verdict,
        sensors_table(facts, decisions),
        BLIND_LINE if decisions else "",
    )


#: What the verdict cannot see (page 1).
BLIND_LINE = (
    "What the verdict cannot see: the validation planes test the error along the beam; lateral "
    "errors of O and tilts of t below the blind spot, and errors the budget does not model, "
    "reach the monitored point only through U(P)."
)


def sensors_table(facts: Facts, decisions: dict[str, tuple[str, dict[str, Any]]]) -> Table | None:
    """Page 1: one row per sensor with its recommended method's verdict and figures."""
    if not decisions:
        return None
    sensors = as_dict(facts.run.get("sensors"))
    rows = []
    for sid in sorted(decisions):
        decision, entry = decisions[sid]
        info = as_dict(sensors.get(sid))
        warnings = [str(w) for w in info.get("warnings") or ()]
        point = entry.get("expanded_point_um")
        blind_o, blind_t = entry.get("blind_spot_o_um"), entry.get("blind_spot_t_deg")
        rows.append(
            (
                (
                    Cell(sid, header=True),
                    Cell(str(info.get("positioner") or "—")),
                    Cell(str(entry.get("method", "—"))),
                    Cell(decision, {"pass": "pass", "fail": "fail"}.get(decision, "")),
                    num("—" if point is None else f"{float(point):.0f}"),
                    num(
                        f"{float(entry.get('error_um', math.nan)):.1f} ± "
                        f"{float(entry.get('expanded_uncertainty_um', math.nan)):.1f} / "
                        f"±{facts.tolerance_um:g}"
                    ),
                    num(
                        "—"
                        if blind_o is None or blind_t is None
                        else f"{float(blind_o):.0f} µm, {float(blind_t):.1f}°"
                    ),
                    Cell("; ".join(warnings) if warnings else "none"),
                ),
            )
        )
    return Table(
        caption=(
            "Per sensor, its recommended method's verdict on the monitored point P = O + δ_w t "
            "(WCS): U(P) (k = 2, worst axis), the validation error ± U against the tolerance, and "
            "the validation test's blind spot (the smallest lateral O error and tilt of t it "
            "detects)."
        ),
        columns=(
            "Sensor",
            "Positioner",
            "Recommended method",
            "Status",
            "U(P) (µm)",
            "Validation |e| ± U / T (µm)",
            "Blind spot",
            "Warnings",
        ),
        groups=tuple(rows),
        name="table-verdicts",
    )


def _quarantine_table(facts: Facts) -> Table | None:
    entries = [as_dict(e) for e in facts.run.get("quarantine") or ()]
    if not entries:
        return None
    groups = []
    for entry in entries:
        file = str(entry.get("file") or "")
        rows = facts.tables.quarantine.get(file)
        lines = "—"
        if rows is not None and "line" in rows.columns and rows.height:
            numbers = [str(v) for v in rows["line"].to_list()[:12]]
            lines = ", ".join(numbers) + (" …" if rows.height > 12 else "")
        groups.append(
            (
                (
                    Cell(str(entry.get("table", "")), header=True),
                    Cell(str(entry.get("rule", ""))),
                    num(fmt(entry.get("rows"), "count")),
                    Cell(lines),
                    Cell(file or "—"),
                ),
            )
        )
    return Table(
        "Rows excluded before processing, per input table and rule (run.json quarantine; "
        "line numbers are 1-based, header = 1).",
        ("Input table", "Rule", "Rows", "Lines", "File in results folder"),
        tuple(groups),
        "table-quarantine",
    )


def problems_section(facts: Facts, notes: list[str]) -> Section:
    """Section 10: failed sensors, quarantined rows, warnings (run.json and the report's own)."""
    blocks: list[Block] = []
    failed = facts.failed_sensors
    if failed:
        blocks.append(
            Table(
                "Failed sensors and why; their results are absent from every table (run.json keeps "
                "the CPCS calibration of a sensor whose only failure was its registration).",
                ("Sensor", "Positioner", "Status", "Reason"),
                tuple(
                    (
                        (
                            Cell(s.sensor_id, header=True),
                            Cell(s.positioner or "—"),
                            Cell(s.status, "fail"),
                            Cell(s.message or "no message recorded"),
                        ),
                    )
                    for s in failed
                ),
                "table-failed",
            )
        )
    quarantine = _quarantine_table(facts)
    if quarantine is not None:
        blocks.append(quarantine)
    warnings = [str(w) for w in facts.run.get("warnings") or ()]
    warnings += [f"{s.sensor_id}: {w}" for s in facts.sensors for w in s.warnings]
    if warnings:
        blocks.append(Paragraph("Warnings recorded by the run (run.json):"))
        blocks.append(Items(tuple(warnings)))
    if notes:
        blocks.append(Paragraph("Notes from the report itself:"))
        blocks.append(Items(tuple(notes)))
    if not blocks:
        return Section(
            "problems",
            "Problems",
            empty_reason=(
                "None: every sensor calibrated, no input rows were quarantined and the run "
                "recorded "
                "no warnings."
            ),
        )
    return Section("problems", "Problems", tuple(blocks))


def report_notes(facts: Facts) -> list[str]:
    """Facts about the folder the reader should know: absent files, mismatched ids."""
    notes = []
    if not facts.run:
        notes.append("run.json is absent: run identity, settings and statuses are unknown.")
    tables = facts.tables
    for name, frame in (
        ("calibration.csv", tables.calibration),
        ("accuracy.csv", tables.accuracy),
        ("repeatability.csv", tables.repeatability),
        ("monitoring.csv", tables.monitoring),
    ):
        if frame is None:
            notes.append(f"{name} is absent from the results folder.")
    if tables.calibration is not None:
        ok = set(facts.ok_sensors)
        stray = sorted(
            set(
                tables.calibration.filter(~pl.col("sensor_id").is_in(list(ok)))[
                    "sensor_id"
                ].to_list()
            )
        )
        if stray:
            notes.append(
                "calibration.csv has rows for sensors not marked ok in run.json: "
                + ", ".join(stray)
                + "."
            )
    return notes


def iso_decisions(
    run: dict[str, Any], tolerance_um: float
) -> dict[str, tuple[str, dict[str, Any]]]:
    """Per sensor its recommended method's (decision, verdict entry) from run.json, re-decided
    against ``tolerance_um`` (pipelines.run.conformity.redecide_verdicts: the monitored-point
    verdict with guard bands); without a recommendation, the weighted method's. The entry gains
    ``method``."""
    verdicts = redecide_verdicts(
        {
            sid: entry
            for sid, entry in as_dict(run.get("verdicts")).items()
            if isinstance(entry, dict)
        },
        tolerance_um,
    )
    sensors = as_dict(run.get("sensors"))
    out: dict[str, tuple[str, dict[str, Any]]] = {}
    for sid, entry in verdicts.items():
        method = str(as_dict(sensors.get(sid)).get("recommended") or "weighted")
        chosen = entry.get(method)
        if not isinstance(chosen, dict):
            continue
        error = float(chosen.get("error_um", math.nan))
        expanded = float(chosen.get("expanded_uncertainty_um", math.nan))
        if not (math.isfinite(error) and math.isfinite(expanded)):
            continue
        out[sid] = (str(chosen["verdict"]), dict(chosen, method=method))
    return out
