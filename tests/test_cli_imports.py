"""``microdisp --help`` and an empty nightly pass stay fast: they import no heavy library."""

import subprocess
import sys
from pathlib import Path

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


NIGHTLY_PROBE = """
import sys
from pipelines.cli import main
code = main(["nightly", "--inbox", sys.argv[1], "--out", sys.argv[2]])
heavy = sorted(m for m in {heavy!r} if m in sys.modules)
print("exit:" + str(code))
print("heavy:" + ",".join(heavy))
"""


def test_a_nightly_pass_with_nothing_to_do_imports_no_heavy_library(tmp_path: Path) -> None:
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    completed = subprocess.run(
        [sys.executable, "-c", NIGHTLY_PROBE.format(heavy=HEAVY), str(inbox), str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    lines = completed.stdout.splitlines()
    assert lines[-2:] == ["exit:0", "heavy:"], completed.stdout + completed.stderr
    assert (tmp_path / "o" / "registry.sqlite").is_file()  # the pass did run


def test_runner_options_are_refused_without_prefect(capsys: pytest.CaptureFixture[str]) -> None:
    from pipelines.cli import main

    assert main(["run", "data/demo", "--no-prefect", "--runner", "dask"]) == 1
    assert "--runner and --dask-address need Prefect" in capsys.readouterr().err
    assert main(["run", "data/demo", "--dask-address", "tcp://127.0.0.1:1"]) == 1
    assert "--dask-address needs --runner dask" in capsys.readouterr().err
