"""plan.html: a short page for the operator with a plan's predicted precision (plan.json).

The page shows, per sensor, the predicted SD of O per axis and of t for the plan, for the paper's
grid at the same number of samples and noise, and for the worst nominal within the error ball;
the smallest O and t errors the validation poses detect; and a figure of the predicted SD against
the tilt cap, so an operator sees what a larger cap would buy.
"""

from __future__ import annotations

import html
from typing import Any

from matplotlib.figure import Figure

from pipelines.reporting.drawing import _style, to_svg
from pipelines.reporting.figures import FIGURE_WIDTH_IN
from pipelines.reporting.style import SERIES_COLORS

_CSS = """
body { font-family: "DejaVu Sans", sans-serif; margin: 2em; max-width: 60em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
caption { text-align: left; font-weight: bold; padding-bottom: 0.3em; }
code { background: #f3f3f3; padding: 0 0.2em; }
.warning { border-left: 4px solid #c60; background: #fff4e5; padding: 0.3em 1em; }
"""


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None:
        return "–"
    return f"{float(value):.{digits}f}"


def cap_figure(document: dict[str, Any]) -> Figure | None:
    """Predicted SD of O across the beam and of t against the tilt cap, one line per sensor."""
    sensors = {
        sid: s["tilt_cap_curve"] for sid, s in document["sensors"].items() if "tilt_cap_curve" in s
    }
    if not sensors:
        return None
    with _style():
        figure = Figure(figsize=(FIGURE_WIDTH_IN, 2.8), layout="constrained")
        across, angle = figure.subplots(1, 2)
        for k, (sid, curve) in enumerate(sensors.items()):
            color = SERIES_COLORS[k % len(SERIES_COLORS)]
            across.plot(
                curve["max_tilt_deg"], curve["sd_o_across_um"], marker="o", color=color, label=sid
            )
            angle.plot(curve["max_tilt_deg"], curve["sd_t_deg"], marker="o", color=color, label=sid)
            grid = document["sensors"][sid]["paper_grid"]
            across.axhline(grid["sd_o_across_um"], color=color, linestyle=":", linewidth=0.8)
            angle.axhline(grid["sd_t_deg"], color=color, linestyle=":", linewidth=0.8)
        cap = document["settings"]["max_tilt_deg"]
        for axes in (across, angle):
            axes.axvline(cap, color="#888", linewidth=0.8)
            axes.set_xlabel("tilt cap max |α|, |β| [°]")
            axes.set_yscale("log")
        across.set_ylabel("predicted SD of O across the beam [µm]")
        angle.set_ylabel("predicted SD of t [°]")
        across.legend(fontsize="small")
    return figure


def render_plan_html(document: dict[str, Any]) -> str:
    """The plan.html text for a plan.json document."""
    settings = document["settings"]
    rows = []
    for sid, s in document["sensors"].items():
        for label, key in (
            ("plan", "plan"),
            ("paper grid", "paper_grid"),
            ("worst nominal", "worst_nominal"),
        ):
            p = s[key]
            rows.append(
                f"<tr><td>{html.escape(sid)} · {label}</td><td>{_fmt(p['sd_o_x_um'])}</td>"
                f"<td>{_fmt(p['sd_o_y_um'])}</td><td>{_fmt(p['sd_o_z_um'])}</td>"
                f"<td>{_fmt(p['sd_o_across_um'])}</td><td>{_fmt(p['sd_t_deg'], 3)}</td></tr>"
            )
    validation = []
    for sid, s in document["sensors"].items():
        v = s.get("validation")
        if v:
            validation.append(
                f"<tr><td>{html.escape(sid)}</td><td>{v['poses']} × {v['readings_per_pose']}</td>"
                f"<td>{_fmt(v['mde_o_x_um'], 1)}</td><td>{_fmt(v['mde_o_y_um'], 1)}</td>"
                f"<td>{_fmt(v['mde_o_z_um'], 1)}</td><td>{_fmt(v['mde_t_deg'], 3)}</td></tr>"
            )
    figure = cap_figure(document)
    svg = to_svg(figure, "plan-cap") if figure is not None else "<p>No tilt-cap curve.</p>"
    defaults = settings.get("defaults_used") or []
    defaults_html = (
        "<p>Defaults used (not in the request): " + html.escape("; ".join(defaults)) + "</p>"
        if defaults
        else ""
    )
    noise = settings["noise"]
    warnings = document.get("warnings") or []
    warnings_html = (
        '<div class="warning"><p>The prediction misses a stated goal, or its error ball is '
        "capped:</p><ul>" + "".join(f"<li>{html.escape(w)}</li>" for w in warnings) + "</ul></div>"
        if warnings
        else ""
    )
    method = html.escape(str(document.get("recommended_method", "robust")))
    macros = ", ".join(
        f"{html.escape(sid)} → <code>MAC START "
        + " … ".join(
            html.escape(name)
            for name in (s["gcs_macros"][0], s["gcs_macros"][-1])[: len(s["gcs_macros"])]
        )
        + "</code>"
        for sid, s in document["sensors"].items()
    )
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>microdisp plan · {html.escape(document["request"]["dataset_id"])}</title>
<style>{_CSS}</style></head><body>
<h1>Calibration plan · {html.escape(document["request"]["dataset_id"])}</h1>
<p>{settings["poses"]} poses per run, {settings["repeats"]} run(s) per sensor, tilt cap
±{_fmt(settings["max_tilt_deg"])}°, pivot {settings["pivot_mm"]} mm, seed {settings["seed"]}.
Readings stay inside each sensor's range minus {settings["margin_mm"]} mm for any sensor within
{settings["origin_error_mm"]} mm and {settings["direction_error_deg"]}° of the nominal
({html.escape(document["request"]["nominal_source"])}). Noise assumed: reading
{noise["reading_sigma_um"]} µm, hexapod {noise["translation_sigma_um"]} µm /
{noise["rotation_sigma_urad"]} µrad.</p>
{defaults_html}
{warnings_html}
<table><caption>Predicted SD of one calibration run (Cramér–Rao bound), paper grid at the same
number of samples</caption>
<tr><th>sensor · design</th><th>O x [µm]</th><th>O y [µm]</th><th>O z [µm]</th>
<th>O across beam [µm]</th><th>t [°]</th></tr>
{"".join(rows)}
</table>
<table><caption>Validation poses: smallest errors they detect (5 % level, 80 % power)</caption>
<tr><th>sensor</th><th>poses × readings</th><th>O x [µm]</th><th>O y [µm]</th><th>O z [µm]</th>
<th>t [°]</th></tr>
{"".join(validation)}
</table>
<h2>What a larger tilt cap would buy</h2>
<p>Predicted SD against the tilt cap (dotted: the paper's grid; vertical line: this plan's cap).</p>
{svg}
<h2>Running it</h2>
<p>First send <code>plan_check.gcs</code> line by line (<code>ERR?</code> 0, <code>SVO?</code>
and <code>FRF?</code> all 1, <code>SPI?</code> the pivot, <code>VMO?</code> 1 for every pose), or
let <code>microdisp acquire</code> run the plan. <code>plan.gcs</code> holds each sensor's PI GCS
2.0 macros, to be started in order, each to its end, once per repeat: {macros}.
PI's U, V, W are α, β, γ (rotations about the pivot, order U → V → W, R = Rx·Ry·Rz as Eq. 6),
X, Y, Z are l, m, n; <code>SPI R S T</code> sets the pivot to [hexapod] pivot_mm. Log the
readings against <code>poses.csv</code> (sensor_id, repeat, sample) as
<code>calibration/poses.csv</code> with <code>delta_mm</code>. Read the result of method
<code>{method}</code>: a planned design replicates the window's extremes, where the paper's
weighted fit discards information in its dead band, and on a non-linear probe only the robust
fit stays unbiased.</p>
</body></html>
"""
