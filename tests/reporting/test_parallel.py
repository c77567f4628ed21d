"""Figures drawn in a worker process (while WeasyPrint lays the PDF out) equal those drawn here."""

from __future__ import annotations

import multiprocessing
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from pipelines.iotools import read_results
from pipelines.reporting import render
from pipelines.reporting.blocks import Figure
from pipelines.reporting.facts import gather_facts
from pipelines.reporting.render import build_sections, draw_sections, figure_workers


def _figures(sections: list[render.Section]) -> list[Figure]:
    return [b for s in sections for b in s.blocks if isinstance(b, Figure)]


def test_sections_come_back_with_their_figures_undrawn(full_results: Path) -> None:
    facts = gather_facts(read_results(full_results, require_run_json=False), None)
    figures = _figures(build_sections(facts))
    assert [f.name for f in figures] == [
        "fig-distributions",
        "fig-residuals",
        "fig-accuracy",
        "fig-monitoring",
    ]
    for figure in figures:
        assert figure.drawing is not None and figure.pdf is None and figure.svg == ""
        assert figure.width_in == pytest.approx(7.0) and figure.height_in > 1.0


@pytest.mark.slow
def test_figures_drawn_in_a_worker_equal_those_drawn_here(full_results: Path) -> None:
    facts = gather_facts(read_results(full_results, require_run_json=False), None)
    here = _figures(draw_sections(build_sections(facts), workers=0))
    pooled = _figures(draw_sections(build_sections(facts), workers=1))
    assert [f.name for f in pooled] == [f.name for f in here]
    for a, b in zip(here, pooled, strict=True):
        assert a.drawing is None and b.drawing is None
        assert a.svg == b.svg and a.svg.startswith("<svg ")
        assert a.size_bytes == len(a.svg.encode())
        assert a.pdf is not None and a.pdf.startswith(b"%PDF")
        assert a.pdf == b.pdf


def test_one_idle_core_is_left_to_weasyprint(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(render, "busy_cores", lambda: 0.1)
    monkeypatch.setattr(render.os, "sched_getaffinity", lambda _pid: {0, 1}, raising=False)
    assert figure_workers() == 1
    monkeypatch.setattr(render.os, "sched_getaffinity", lambda _pid: {0, 1, 2, 3}, raising=False)
    assert figure_workers() == 3
    monkeypatch.setattr(render.os, "sched_getaffinity", lambda _pid: {0}, raising=False)
    assert figure_workers() == 0


def test_a_busy_machine_draws_in_this_process(monkeypatch: pytest.MonkeyPatch) -> None:
    """Other processes keep the cores busy: a worker would only share them."""
    monkeypatch.setattr(render.os, "sched_getaffinity", lambda _pid: {0, 1}, raising=False)
    monkeypatch.setattr(render, "busy_cores", lambda: 0.9)
    assert figure_workers() == 0
    monkeypatch.setattr(render.os, "sched_getaffinity", lambda _pid: {0, 1, 2, 3}, raising=False)
    assert figure_workers() == 2


def test_busy_cores_counts_the_window_not_the_past(monkeypatch: pytest.MonkeyPatch) -> None:
    """busy_cores counts the jiffies of its window only: scripted /proc/stat readings (days of
    past work, then 150 of 200 jiffies busy in the window) give 1.5 of 2 cores, whatever the
    machine is doing (the measurement is controlled, not the machine's load)."""
    readings = iter([(9_000_000, 20_000_000), (9_000_150, 20_000_200)])
    monkeypatch.setattr(render, "_cpu_jiffies", lambda: next(readings))
    monkeypatch.setattr(render, "_children_jiffies", lambda: 0)
    monkeypatch.setattr(render.os, "cpu_count", lambda: 2)
    assert render.busy_cores(0.0) == pytest.approx(1.5)


def test_busy_cores_sees_a_spinning_process_on_a_busy_machine_too() -> None:
    """On the real /proc/stat, with a spinning process of someone else's (not this process's
    child: its shell parent has exited): at least half a core is busy (the spinner's, or
    others' if they hold every core), never more than there are cores. Only this holds under
    any load; the window arithmetic is tested above."""
    if not Path("/proc/stat").exists():
        pytest.skip("no /proc/stat: the load average is used")
    shell = subprocess.run(
        ["sh", "-c", f"'{sys.executable}' -c 'while True: pass' >/dev/null 2>&1 & echo $!"],
        capture_output=True,
        text=True,
        check=True,
    )
    spinner = int(shell.stdout)
    try:
        time.sleep(0.2)
        spinning = render.busy_cores(0.2)
    finally:
        os.kill(spinner, signal.SIGKILL)
    assert 0.5 < spinning <= (os.cpu_count() or 1) + 1e-9


def test_busy_cores_leaves_out_this_process_s_children(monkeypatch: pytest.MonkeyPatch) -> None:
    """This run's own child processes (the temporary Prefect server recording the run's events)
    are not others' work: scripted readings, 150 of 200 jiffies busy of which a child used 100,
    give 0.5 of 2 cores."""
    readings = iter([(9_000_000, 20_000_000), (9_000_150, 20_000_200)])
    children = iter([5_000, 5_100])
    monkeypatch.setattr(render, "_cpu_jiffies", lambda: next(readings))
    monkeypatch.setattr(render, "_children_jiffies", lambda: next(children))
    monkeypatch.setattr(render.os, "cpu_count", lambda: 2)
    assert render.busy_cores(0.0) == pytest.approx(0.5)


def test_children_jiffies_counts_a_spinning_child() -> None:
    """The real /proc: a spinning child's CPU time is in this process's children's jiffies."""
    if not Path("/proc/stat").exists():
        pytest.skip("no /proc/stat: the load average is used")
    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        before = render._children_jiffies()
        time.sleep(0.5)
        after = render._children_jiffies()
    finally:
        spinner.kill()
        spinner.wait()
    assert after > before


def test_a_daemonic_process_draws_its_figures_itself(monkeypatch: pytest.MonkeyPatch) -> None:
    """A daemonic process (e.g. a pool worker running a nightly pass) may not start children."""
    monkeypatch.setattr(render.os, "sched_getaffinity", lambda _pid: {0, 1}, raising=False)
    monkeypatch.setattr(multiprocessing.current_process(), "_config", {"daemon": True})
    assert figure_workers() == 0


def test_a_figure_that_does_not_pickle_is_drawn_here(full_results: Path) -> None:
    """A closure in an axis function cannot go to a worker: the drawer draws it itself."""
    facts = gather_facts(read_results(full_results, require_run_json=False), None)
    sections = build_sections(facts)
    (accuracy,) = [f for f in _figures(sections) if f.name == "fig-accuracy"]
    axes = accuracy.drawing.axes[0]  # type: ignore[attr-defined]
    axes.secondary_yaxis("right", functions=(lambda v: v, lambda v: v))
    drawn = {f.name: f for f in _figures(draw_sections(sections, workers=1))}
    assert drawn["fig-accuracy"].svg.startswith("<svg ")
    assert drawn["fig-accuracy"].pdf is not None


def test_a_figure_worker_imports_matplotlib_but_not_the_report_builders() -> None:
    """The spawned worker unpickles its initializer and figures: drawing.py only, no polars."""
    from pipelines.reporting.render import FigureDrawer

    probe = "sorted(m for m in ('polars', 'jinja2', 'pipelines.reporting.render', "
    probe += "'matplotlib.figure') if m in __import__('sys').modules)"
    with FigureDrawer(1) as drawer:
        assert drawer._pool is not None
        loaded = drawer._pool.submit(eval, probe).result(timeout=120)
    assert loaded == ["matplotlib.figure"]


def test_a_report_collects_cycles_rarely_and_restores_the_thresholds(
    full_results: Path, results_copy: Callable[[Path], Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    """WeasyPrint's garbage ran a collection every 700 allocations (20 % of the demo report)."""
    import gc

    before = gc.get_threshold()
    seen: list[tuple[int, ...]] = []
    layout = render.layout_pdf

    def watched(html: str, base_dir: Path) -> object:
        seen.append(gc.get_threshold())
        return layout(html, base_dir)

    monkeypatch.setattr(render, "layout_pdf", watched)
    render.render_report(results_copy(full_results), workers=0)
    assert seen == [render.REPORT_GC_THRESHOLD]
    assert gc.get_threshold() == before
    with render.fewer_collections():  # nested (or another thread's report): the last one out
        with render.fewer_collections():
            assert gc.get_threshold() == render.REPORT_GC_THRESHOLD
        assert gc.get_threshold() == render.REPORT_GC_THRESHOLD
    assert gc.get_threshold() == before
