"""Time report generation (a script, not a timed test).

Usage::

    .venv/bin/python benchmarks/bench_report.py [--repeats 3] [--copies 8] [--skip-demo]

Folders: the fixture of tests/reporting/conftest.py (six sensors, three repeats, both methods and
frames, monitoring through six stages); the demo (``microdisp run data/demo --no-prefect
--no-report`` into a temporary folder: 6 sensors, three methods, uncertainty); and, with
``--copies N``, the demo with every sensor replicated N times (``bench_sensors.replicate``).

For each folder, in this process: the split of one in-process report (read + build the sections,
draw the figures, WeasyPrint layout, drawing the PDF and stamping the figures, HTML), then
``render_report`` end to end as ``microdisp report`` runs it (figures drawn in a worker process
while WeasyPrint lays out here). Prints medians of the repeats: wall time, CPU time of this
process and of its descendants (the figure workers, once they exited), the load
average, output sizes. Target (issue 11): demo report ≤ 4 s; cost at most linear in sensors.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _load(name: str, path: Path) -> object:
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise RuntimeError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


class ChildCpu:
    """CPU seconds of this process's children (the figure workers), read after they exited.

    Not sampled while the report renders: a sampling thread here competes with WeasyPrint for
    the GIL (measured: +1.3 s wall on the demo). The workers exit after ``render_report``
    returns (it does not wait for them); their time is in RUSAGE_CHILDREN once
    multiprocessing has reaped them.
    """

    def __init__(self) -> None:
        self.last_s = 0.0

    @staticmethod
    def _reaped_s() -> float:
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        return usage.ru_utime + usage.ru_stime

    @contextmanager
    def measure(self) -> Iterator[None]:
        before = self._reaped_s()
        yield
        import psutil

        me = psutil.Process()
        deadline = time.monotonic() + 10.0
        while me.children() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.1)  # the executor's thread reaps them
        self.last_s = self._reaped_s() - before


def _timed(fn: Callable[[], object], children: ChildCpu) -> tuple[float, float, float]:
    with children.measure():
        wall, cpu = time.perf_counter(), time.process_time()
        fn()
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return wall, cpu, children.last_s


def bench_folder(label: str, folder: Path, repeats: int, children: ChildCpu) -> None:
    """Print the split and the end-to-end timings of one results folder."""
    from pypdf import PdfReader

    from pipelines.iotools import read_results
    from pipelines.reporting.facts import gather_facts
    from pipelines.reporting.render import (
        _render_template,
        build_sections,
        draw_sections,
        figure_workers,
        finish_pdf,
        layout_pdf,
        pending_figures,
        render_report,
    )

    split: dict[str, list[float]] = {}

    def note(name: str, began: float) -> float:
        now = time.process_time()
        split.setdefault(name, []).append(now - began)
        return now

    for _ in range(repeats):
        t = time.process_time()
        facts = gather_facts(read_results(folder, require_run_json=False), None)
        sections = build_sections(facts)
        t = note("read + sections (figures made, not drawn)", t)
        n_figures = len(pending_figures(sections))
        sections = draw_sections(sections, workers=0)
        t = note(f"draw {n_figures} figures (SVG + PDF each)", t)
        document = layout_pdf(_render_template(facts, sections, "img"), folder)
        t = note("WeasyPrint layout", t)
        figures = {b.name: b.pdf for s in sections for b in s.blocks if getattr(b, "pdf", None)}
        finish_pdf(document, figures)  # type: ignore[arg-type]
        t = note("WeasyPrint drawing + stamping the figures", t)
        _render_template(facts, sections, "inline")
        note("HTML template", t)
    print(f"{label}: {len(facts.sensors)} sensors; split of one in-process report (CPU s):")
    for name, values in split.items():
        print(f"  {name:44s} {statistics.median(values):6.2f}")

    runs = [_timed(lambda: render_report(folder), children) for _ in range(repeats)]
    wall, cpu, child = (statistics.median(v) for v in zip(*runs, strict=True))
    paths = render_report(folder)
    pages = len(PdfReader(paths.pdf).pages)
    print(
        f"  render_report, {figure_workers()} figure worker(s): wall {wall:5.2f} s, CPU "
        f"{cpu:5.2f} s here + {child:5.2f} s in workers; load {os.getloadavg()[0]:.1f}; "
        f"report.html {paths.html.stat().st_size / 1e3:.0f} kB, "
        f"report.pdf {paths.pdf.stat().st_size / 1e3:.0f} kB, {pages} pages"
    )


def _demo_results(scratch: Path, dataset: Path) -> Path:
    out = scratch / f"out-{dataset.name}"
    subprocess.run(
        [
            str(Path(sys.executable).with_name("microdisp")),
            "run",
            str(dataset),
            "--out",
            str(out),
            "--no-prefect",
            "--no-report",
        ],
        check=True,
        capture_output=True,
    )
    (folder,) = [p for p in out.iterdir() if (p / "calibration.csv").exists()]
    return folder


def cpu_reference_s() -> float:
    """Seconds of a fixed pure-Python loop (2·10⁷ squares summed), printed beside the timings:
    this shared host's single-core speed varied by ±25 % within an hour (1.4–2.6 s)."""
    began = time.perf_counter()
    sum(i * i for i in range(20_000_000))
    return time.perf_counter() - began


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the timings [s]."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--copies", type=int, default=0, help="also the demo with each sensor copied N times"
    )
    parser.add_argument("--skip-demo", action="store_true", help="the test fixture only")
    args = parser.parse_args(argv)

    started = time.perf_counter()
    import weasyprint  # noqa: F401  (its import is part of the cost)

    import pipelines.reporting.render  # noqa: F401

    print(f"imports (pipelines.reporting + weasyprint): {time.perf_counter() - started:6.2f} s")
    print(f"CPU reference (the host's speed varies by ±25 %): {cpu_reference_s():.2f} s")
    children = ChildCpu()
    fixture = _load("report_fixture", ROOT / "tests" / "reporting" / "conftest.py")
    with tempfile.TemporaryDirectory() as name:
        scratch = Path(name)
        folder = fixture.write_full_results(scratch / "tailplane-2026-12-01")  # type: ignore[attr-defined]
        bench_folder("test fixture", folder, args.repeats, children)
        if not args.skip_demo:
            bench_folder(
                "demo", _demo_results(scratch, ROOT / "data" / "demo"), args.repeats, children
            )
        if args.copies > 1:
            sensors = _load("bench_sensors", ROOT / "benchmarks" / "bench_sensors.py")
            copied = scratch / "demo-copies"
            sensors.replicate(ROOT / "data" / "demo", copied, args.copies)  # type: ignore[attr-defined]
            bench_folder(
                f"demo × {args.copies}", _demo_results(scratch, copied), args.repeats, children
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
