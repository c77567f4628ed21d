"""``microdisp --help`` stays fast: building the parser imports none of the heavy libraries."""

import subprocess
import sys

import pytest

HEAVY = ("polars", "dataframely", "prefect", "numpy", "scipy", "matplotlib", "weasyprint")

PROBE = """
import sys
from pipelines.cli import build_parser
parser = build_parser()
try:
    parser.parse_args(sys.argv[1:])
except SystemExit:
    pass
heavy = sorted(m for m in {heavy!r} if m in sys.modules)
print("heavy:" + ",".join(heavy))
"""


@pytest.mark.parametrize(
    "argv", [["--help"], ["run", "--help"], ["nightly", "--help"], ["schedule", "--help"]]
)
def test_help_imports_no_heavy_library(argv: list[str]) -> None:
    completed = subprocess.run(
        [sys.executable, "-c", PROBE.format(heavy=HEAVY), *argv],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    assert completed.stdout.splitlines()[-1] == "heavy:"
