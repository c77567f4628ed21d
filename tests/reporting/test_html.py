"""The HTML report: escaping, empty sections, order, overrides, figure sizes, drift."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import polars as pl
import pytest

from pipelines.errors import InputError
from pipelines.reporting import ReportPaths, build_html, render_report

SECTION_ORDER = (
    "summary",
    "distributions",
    "residuals",
    "accuracy",
    "repeatability",
    "pose-design",
    "registration",
    "monitoring",
    "budget",
    "uncertainty",
    "problems",
)
MAX_FIGURE_BYTES = 400_000


def _section(html: str, name: str) -> str:
    match = re.search(rf'<section id="{name}".*?</section>', html, re.S)
    assert match, f"section {name} missing"
    return match.group(0)


def test_sections_in_order(full_report: ReportPaths) -> None:
    html = full_report.html.read_text(encoding="utf-8")
    positions = [html.index(f'<section id="{name}"') for name in SECTION_ORDER]
    assert positions == sorted(positions)
    assert html.index('class="title-block"') < positions[0]
    assert 'id="drift"' not in html  # a plain run has no history


def test_hostile_free_text_is_escaped(hostile_results: Path) -> None:
    html = build_html(hostile_results)
    assert "<script" not in html
    assert "<img src=x" not in html
    assert "<b>2</b>" not in html
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in html  # positioner
    assert "&lt;script&gt;alert(&#39;stage&#39;)&lt;/script&gt;" in html  # stage name
    assert "Actuator &amp; hinge" in html
    assert "AP &amp; 1" in html
    assert "probe &lt;img src=x onerror=alert(2)&gt; &amp; cable fault" in html  # message
    assert "&lt;script&gt;document.title=&#39;pwned&#39;&lt;/script&gt; &amp; more" in html


def test_hostile_folder_still_renders_a_pdf(hostile_results: Path) -> None:
    paths = render_report(hostile_results)
    assert paths.pdf.stat().st_size > 10_000


def test_minimal_sections_say_why_they_are_empty(minimal_report: ReportPaths) -> None:
    html = minimal_report.html.read_text(encoding="utf-8")
    expected = {
        "accuracy": "accuracy.csv has no rows",
        "repeatability": "No sensor was calibrated more than once",
        "registration": "Results stay in CPCS",
        "monitoring": "No monitoring data",
        "budget": "No accuracy figure of the weighted method",
        "problems": "None: every sensor calibrated",
    }
    for name, reason in expected.items():
        section = _section(html, name)
        assert "Nothing to show." in section, name
        assert reason in section, name
    assert "No WCS parameters" in _section(html, "summary")
    assert "NO ACCURACY FIGURE" in html


def test_minimal_has_data_where_it_has_data(minimal_report: ReportPaths) -> None:
    html = minimal_report.html.read_text(encoding="utf-8")
    for name in ("summary", "distributions", "residuals"):
        assert "Nothing to show." not in _section(html, name), name
    assert "[0.000 0.000 12.500] mm" in html  # pivot from settings


def test_missing_detail_files_are_explained(
    results_copy: Callable[[Path], Path], full_results: Path
) -> None:
    folder = results_copy(full_results)
    (folder / "details" / "samples.parquet").unlink()
    (folder / "details" / "bins.csv").unlink()
    html = build_html(folder)
    assert "details/samples.parquet is absent" in _section(html, "residuals")
    assert "details/bins.csv is absent" in _section(html, "distributions")


def test_tolerance_argument_overrides_run_json(full_results: Path) -> None:
    html = build_html(full_results, tolerance_um=5.0)
    assert "OUT OF TOLERANCE" in html
    assert "±5.00 µm (set for this report)" in html
    budget = _section(html, "budget")
    assert budget.count(">FAIL<") == 2


def test_default_tolerance_when_run_json_has_none(
    results_copy: Callable[[Path], Path], full_results: Path
) -> None:
    import json

    folder = results_copy(full_results)
    run = json.loads((folder / "run.json").read_text(encoding="utf-8"))
    del run["settings"]["tolerance_um"]
    del run["settings"]["working_range_m"]
    (folder / "run.json").write_text(json.dumps(run), encoding="utf-8")
    html = build_html(folder)
    assert "±76.00 µm (default for tooling inspection)" in html
    assert "× 7.0 m working range" in html


def test_figures_are_small_vector_svg(full_report: ReportPaths) -> None:
    html = full_report.html.read_text(encoding="utf-8")
    figures = re.findall(r'<figure id="([a-z-]+)">(.*?)</figure>', html, re.S)
    assert [name for name, _ in figures] == [
        "fig-distributions",
        "fig-residuals",
        "fig-accuracy",
        "fig-monitoring",
    ]
    for name, body in figures:
        assert body.lstrip().startswith("<svg"), name
        assert "<image" not in body, f"{name} embeds a raster image"
        assert len(body.encode()) < MAX_FIGURE_BYTES, f"{name}: {len(body.encode())} bytes"
    ids = re.findall(r'\bid="([^"]+)"', html)
    assert len(ids) == len(set(ids)), "duplicate ids between inlined figures"


def test_subsampling_is_stated(full_report: ReportPaths) -> None:
    html = full_report.html.read_text(encoding="utf-8")
    assert re.search(r"Subsampled for plotting: \d+ of 5292 points shown", html)
    assert re.search(r"Decimated for plotting to \d+ of 21600 samples", html)


def test_problems_list_failures_quarantine_and_warnings(full_report: ReportPaths) -> None:
    problems = _section(full_report.html.read_text(encoding="utf-8"), "problems")
    assert "TP9" in problems and "poses never tilt the plane: t is unobservable" in problems
    assert "delta_mm is NaN" in problems and "17, 230, 231" in problems
    assert "quarantine/distances__outside_stages.csv" in problems
    assert "validation planes missing for HP2" in problems


def test_accuracy_sources_are_stated(full_report: ReportPaths) -> None:
    accuracy = _section(full_report.html.read_text(encoding="utf-8"), "accuracy")
    assert "hold-out calibration samples (k-fold): HP2" in accuracy
    assert "CMM validation planes: SP1, AP1, AP2, HP1, SP2" in accuracy


def test_repeatability_frame_is_detected(full_report: ReportPaths) -> None:
    section = _section(full_report.html.read_text(encoding="utf-8"), "repeatability")
    assert "frame: WCS" in section


def test_summary_uses_first_repeat(full_report: ReportPaths, full_results: Path) -> None:
    calibration = pl.read_csv(full_results / "calibration.csv")
    row = calibration.filter(
        (pl.col("sensor_id") == "AP1")
        & (pl.col("repeat") == 0)
        & (pl.col("method") == "weighted")
        & (pl.col("frame") == "wcs")
    )
    html = full_report.html.read_text(encoding="utf-8")
    assert f"{row['o_x_mm'][0]:.3f}" in _section(html, "summary")
    assert "first calibration repeat" in _section(html, "summary")


def _write_nightly_files(
    folder: Path, flagged_sensor: str, *, with_u: bool = False, by_u: str = ""
) -> None:
    """drift.csv and history.csv; ``with_u``: as written since the u test (``by_u`` is a
    sensor flagged by the u test only), else as written before it (no u columns)."""
    rows = []
    for sensor in ("SP1", "AP1", "AP2", "HP1", "HP2", "SP2"):
        flagged = sensor == flagged_sensor
        row: dict[str, object] = {
            "sensor_id": sensor,
            "method": "weighted",
            "frame": "wcs",
            "reference": "median",
            "n_history": 5,
            "shift_o_um": 31.5 if flagged else 2.0,
            "shift_o_x_um": 1.0,
            "shift_o_y_um": 2.0,
            "shift_o_z_um": 0.5,
            "shift_t_deg": 0.01,
            "threshold_o_um": 20.0,
            "threshold_t_deg": 0.05,
            "flagged": flagged or sensor == by_u,
        }
        if with_u:
            hit_u = sensor == by_u
            row |= {
                "u_shift_o_x_um": 5.0,
                "u_shift_o_y_um": 5.0,
                "u_shift_o_z_um": 0.1 if hit_u else 2.5,
                "u_shift_t_deg": 0.02,
                "k": 3.0,
                "ratio_u": 5.0 if hit_u else 0.4,
                "flagged_repeatability": flagged,
                "flagged_u": hit_u,
                "flag_reason": "uncertainty" if hit_u else ("repeatability" if flagged else ""),
                "u_test": "applied",
            }
        rows.append(row)
    pl.DataFrame(rows).write_csv(folder / "drift.csv")
    history = []
    for run in range(5):
        for sensor in ("SP1", "AP1"):
            for method in ("weighted", "robust") if with_u else ("weighted",):
                history.append(
                    {
                        "run_id": f"r{run}",
                        "finished_at": f"2026-11-2{run}T02:00:00Z",
                        "sensor_id": sensor,
                        "method": method,
                        "frame": "wcs",
                        "o_x_mm": -1680.0 + 0.002 * run,
                        "o_y_mm": -748.0,
                        "o_z_mm": 123.8,
                        "t_x": 0.0,
                        "t_y": 1.0,
                        "t_z": 0.0,
                        **(
                            {"u_o_x_um": 20.0, "u_o_y_um": 15.0, "u_o_z_um": 3.0, "u_t_deg": 0.5}
                            if with_u
                            else {}
                        ),
                    }
                )
    pl.DataFrame(history).write_csv(folder / "details" / "history.csv")


def test_history_and_drift_section_when_nightly(
    results_copy: Callable[[Path], Path], full_results: Path
) -> None:
    folder = results_copy(full_results)
    _write_nightly_files(folder, flagged_sensor="HP1")
    html = build_html(folder)
    drift = _section(html, "drift")
    assert html.index('id="drift"') < html.index('id="problems"')
    assert "1 of 6 sensor/method/frame/reference combinations shifted" in drift
    assert "(0 by the uncertainty test" in drift
    first_row = re.search(r"<tbody class=\"group\">\s*<tr><th scope=\"row\">(\w+)</th>", drift)
    assert first_row and first_row.group(1) == "HP1"  # flagged first
    assert 'id="fig-drift"' in drift
    # written before the u test: it did not apply, and the report says so
    assert "The u test did not apply to 6 rows: drift.csv has no u columns." in drift
    assert "FLAGGED (repeatability)" in drift


def test_drift_section_shows_the_u_test_and_the_u_bands(
    results_copy: Callable[[Path], Path], full_results: Path
) -> None:
    folder = results_copy(full_results)
    _write_nightly_files(folder, flagged_sensor="HP1", with_u=True, by_u="AP2")
    drift = _section(build_html(folder), "drift")
    assert "2 of 6 sensor/method/frame/reference combinations shifted" in drift
    assert "(1 by the uncertainty test" in drift
    assert "FLAGGED (u)" in drift and "FLAGGED (repeatability)" in drift
    assert "did not apply" not in drift
    assert "[15.00 15.00 0.30]" in drift  # AP2's k·u limits per axis: 3 × (5, 5, 0.1) µm
    # the figure: per method a line and a U band per panel (2 sensors × 4 panels × 2 methods)
    assert drift.count('id="fig-drift-method:weighted:band-') == 2 * 4
    assert drift.count('id="fig-drift-method:robust:line-') == 2 * 4


def test_missing_folder_raises_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="results folder does not exist"):
        render_report(tmp_path / "nope")


def test_unreadable_run_json_raises_input_error(
    results_copy: Callable[[Path], Path], full_results: Path
) -> None:
    folder = results_copy(full_results)
    (folder / "run.json").write_text("[1, 2]", encoding="utf-8")
    with pytest.raises(InputError, match=r"run\.json must hold an object, got list"):
        build_html(folder)


def test_monitoring_table_shows_weighted_with_robust_beside_it(
    results_copy: Callable[[Path], Path], full_results: Path
) -> None:
    folder = results_copy(full_results)
    before = _section(build_html(folder), "monitoring")
    assert "D (Aft.) robust" not in before  # a folder without the method column: weighted only
    weighted = pl.read_csv(folder / "monitoring.csv").with_columns(method=pl.lit("weighted"))
    robust = weighted.with_columns(method=pl.lit("robust"), dx_um=pl.lit(123.456))
    pl.concat([weighted, robust]).write_csv(folder / "monitoring.csv")
    section = _section(build_html(folder), "monitoring")
    assert "D (Aft.) robust [x y z] (µm)" in section
    assert section.count("<tr><th") == before.count("<tr><th")  # one row per sensor and stage
    assert "123.46" in section  # robust's D, beside weighted's
