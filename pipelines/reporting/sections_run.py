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
    decisions = iso_decisions(facts.run.get("verdicts") or {}, facts.tolerance_um)
    if decisions:
        # ISO 14253-1 (pass: |e| + U ≤ T, fail: |e| − U > T): the banner follows the worst sensor.
        worst_sid, (decision, error_um, expanded_um) = min(
            decisions.items(),
            key=lambda kv: ({"fail": 0, "undecided": 1}.get(kv[1][0], 2), -kv[1][1]),
        )
        passes = None if decision == "undecided" else decision == "pass"
        undecided = decision == "undecided"
        worst_text = (
            f"worst accuracy error (weighted): {fmt_q(error_um, 'um')} ± "
            f"{fmt_q(expanded_um, 'um')} (U, k = 2) at {worst_sid}, against "
            f"±{fmt_q(facts.tolerance_um, 'um')} ({decision}, ISO 14253-1)"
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
        facts.dataset_id, str(dataset.get("description") or ""), rows, settings_rows, verdict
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
    verdicts: dict[str, Any], tolerance_um: float
) -> dict[str, tuple[str, float, float]]:
    """Per sensor the weighted method's (decision, |e|, U) from run.json verdicts, re-decided
    against ``tolerance_um`` (the report's tolerance may differ from the run's)."""
    out: dict[str, tuple[str, float, float]] = {}
    for sid, entry in verdicts.items():
        weighted = entry.get("weighted") if isinstance(entry, dict) else None
        if not isinstance(weighted, dict):
            continue
        error = float(weighted.get("error_um", math.nan))
        expanded = float(weighted.get("expanded_uncertainty_um", math.nan))
        if not (math.isfinite(error) and math.isfinite(expanded)):
            continue
        if error + expanded <= tolerance_um:
            decision = "pass"
        elif error - expanded > tolerance_um:
            decision = "fail"
        else:
            decision = "undecided"
        out[sid] = (decision, error, expanded)
    return out
