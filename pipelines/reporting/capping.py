"""How the report stays bounded at many sensors, and says so where it leaves something out.

- A per-sensor figure draws at most :data:`MAX_FIGURE_SENSORS` panels (report.html and
  report.pdf alike): measured at 48 sensors, drawing every panel cost 53 CPU-s and made figures
  taller than a page. The monitoring figure (a panel per positioner) draws at most
  MAX_FIGURE_SENSORS sensors too (:func:`monitoring_sensors`): at 200 sensors, a panel per
  positioner was 100 panels, 53 inches tall, and 12.7 GiB while drawn.
- A per-sensor *detail* table (uncertainty budgets, datum-hole residuals, pose design) prints at
  most :data:`MAX_PRINTED_SENSORS` sensors' rows in report.pdf; report.html and the results files
  keep every sensor. The tables of results (parameters, accuracy, repeatability, monitoring, U)
  list every sensor in both.

Which sensors: those that need a look first (warnings, then the largest value of what the figure
or table is about), shown in report order.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace

from pipelines.reporting.blocks import Block, Cell, Paragraph, Table
from pipelines.reporting.facts import Facts, epsilon_by_sensor

#: Panels of a per-sensor figure at most: four rows of two fit an A4 page with the caption.
MAX_FIGURE_SENSORS = 8
#: Sensors whose detail rows report.pdf prints at most (report.html prints all).
MAX_PRINTED_SENSORS = 8


def _largest(sensors: list[str], score: Mapping[str, float], limit: int) -> list[str]:
    """At most ``limit`` of ``sensors``, largest score first chosen (NaN/absent last), in the
    order of ``sensors``."""

    def key(sensor: str) -> float:
        value = score.get(sensor)
        return -value if value is not None and math.isfinite(value) else math.inf

    chosen = set(sorted(sensors, key=key)[:limit])
    return [s for s in sensors if s in chosen]


def figure_sensors(facts: Facts, sensors: list[str]) -> list[str]:
    """The sensors a per-sensor figure draws, in report order: at most MAX_FIGURE_SENSORS.

    When there are more, sensors with warnings come first, then the largest ε of the weighted
    fit (the worst fits).
    """
    epsilon_um = epsilon_by_sensor(facts)
    warned = {s for s in sensors if (info := facts.sensor(s)) is not None and info.warnings}
    score = {s: (math.inf if s in warned else epsilon_um.get(s, math.nan)) for s in sensors}
    return _largest(sensors, score, MAX_FIGURE_SENSORS)


def monitoring_sensors(facts: Facts, sensors: list[str], peak_um: Mapping[str, float]) -> list[str]:
    """The sensors the monitoring figure draws, in report order: at most MAX_FIGURE_SENSORS.

    When there are more, sensors with warnings come first, then (among those with and those
    without) the largest |offset| of the series (``peak_um``, µm): the sensors that moved most.
    """
    warned = {s for s in sensors if (info := facts.sensor(s)) is not None and info.warnings}

    def key(sensor: str) -> tuple[bool, float]:
        value = peak_um.get(sensor)
        return sensor not in warned, -value if value is not None and math.isfinite(value) else 0.0

    chosen = set(sorted(sensors, key=key)[:MAX_FIGURE_SENSORS])
    return [s for s in sensors if s in chosen]


def monitoring_note(shown: list[str], sensors: list[str]) -> str:
    """The monitoring caption's sentence saying which sensors it draws ('' when all)."""
    return shown_note(
        shown, sensors, then="the largest |offset|", listed="the table and monitoring.csv list"
    )


def shown_note(
    shown: list[str],
    sensors: list[str],
    *,
    then: str = "the largest ε of the weighted fit",
    listed: str = "the tables list",
) -> str:
    """The caption's sentence saying which sensors a capped figure draws ('' when all): those
    with warnings first, ``then`` the rest by their ranking; ``listed`` names where every
    sensor stands."""
    if len(shown) >= len(sensors):
        return ""
    return (
        f" {len(shown)} of {len(sensors)} sensors drawn (at most {MAX_FIGURE_SENSORS}: those "
        f"with warnings first, then {then}); {listed} every sensor."
    )


def _group_sensor(group: tuple[tuple[Cell, ...], ...]) -> str:
    return group[0][0].text


def print_capped(table: Table, score: Mapping[str, float], what: str) -> tuple[Table, ...]:
    """A per-sensor detail table as report.html shows it (every group) and as report.pdf prints
    it (the groups of the MAX_PRINTED_SENSORS sensors with the largest ``score``).

    A group's sensor is the text of its first cell. Returns ``(table,)`` when it has no more
    sensors than that; else the screen table and the print table, whose caption says what was
    left out and where it is.
    """
    sensors = [_group_sensor(g) for g in table.groups]
    kept = set(_largest(sensors, score, MAX_PRINTED_SENSORS))
    if len(kept) == len(sensors):
        return (table,)
    printed = tuple(g for g in table.groups if _group_sensor(g) in kept)
    caption = (
        f"{table.caption} Printed here: the {len(kept)} of {len(sensors)} sensors with the "
        f"largest {what}; report.html lists every sensor."
    )
    return (
        replace(table, media="screen"),
        replace(table, groups=printed, caption=caption, media="print"),
    )


def print_capped_blocks(
    per_sensor: Mapping[str, tuple[Block, ...]], score: Mapping[str, float], what: str, where: str
) -> list[Block]:
    """Per-sensor blocks (e.g. a heading and a budget table each) for both media: all of them in
    report.html, those of the MAX_PRINTED_SENSORS largest ``score`` in report.pdf, followed
    there by a note naming ``where`` the others are."""
    sensors = list(per_sensor)
    kept = set(_largest(sensors, score, MAX_PRINTED_SENSORS))
    blocks: list[Block] = []
    for sensor, own in per_sensor.items():
        blocks += own if sensor in kept else [replace(b, media="screen") for b in own]
    if len(kept) < len(sensors):
        blocks.append(
            Paragraph(
                f"Printed here: the {len(kept)} of {len(sensors)} sensors with the largest "
                f"{what}; the others are in report.html and {where}.",
                "note",
                media="print",
            )
        )
    return blocks
