"""Time report generation for the test fixture (a script, not a timed test).

Usage::

    .venv/bin/python benchmarks/bench_report.py [--repeats 3]

Builds the full fixture folder of tests/reporting/conftest.py (six sensors, three repeats, both
methods and frames, monitoring through six stages) in a temporary directory, then times, in one
process: the imports, building the HTML (reading the folder, figures, template), writing the PDF
with WeasyPrint, and the whole ``render_report`` call. Prints the median of the repeats and the
output sizes.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _fixture_module() -> object:
    spec = importlib.util.spec_from_file_location(
        "report_fixture", ROOT / "tests" / "reporting" / "conftest.py"
    )
    if spec is None or spec.loader is None:
        raise RuntimeError("cannot load tests/reporting/conftest.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print the timings [s]."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    started = time.perf_counter()
    import weasyprint  # noqa: F401  (its import is part of the cost)

    from pipelines.reporting.render import build_documents, render_report, write_pdf

    imports_s = time.perf_counter() - started
    fixture = _fixture_module()
    with tempfile.TemporaryDirectory() as scratch:
        folder = fixture.write_full_results(Path(scratch) / "tailplane-2026-12-01")  # type: ignore[attr-defined]
        build, pdf, total = [], [], []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            _, print_html = build_documents(folder)
            t1 = time.perf_counter()
            write_pdf(print_html, folder / "bench.pdf", folder)
            t2 = time.perf_counter()
            paths = render_report(folder)
            t3 = time.perf_counter()
            build.append(t1 - t0)
            pdf.append(t2 - t1)
            total.append(t3 - t2)
        from pypdf import PdfReader

        pages = len(PdfReader(paths.pdf).pages)
        print(f"imports (pipelines.reporting + weasyprint): {imports_s:6.2f} s")
        print(f"build HTML (read folder, 4 figures, template): {statistics.median(build):6.2f} s")
        print(f"write PDF (WeasyPrint layout + drawing):       {statistics.median(pdf):6.2f} s")
        print(f"render_report (both files, end to end):        {statistics.median(total):6.2f} s")
        print(
            f"median of {args.repeats}; report.html {paths.html.stat().st_size / 1e3:.0f} kB, "
            f"report.pdf {paths.pdf.stat().st_size / 1e3:.0f} kB, {pages} pages"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
