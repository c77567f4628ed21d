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


#: What ``import pipelines.run`` must not pull in: they are imported where they are used (a table
#: validated, a figure drawn, a flow started, a distribution's tail), not by the import.
NOT_AT_IMPORT = (
    "sqlalchemy",
    "dataframely",
    "matplotlib",
    "prefect",
    "weasyprint",
    "pyarrow",
    "scipy",
    "jinja2",
    "dask",
    "distributed",
    "pydantic",
    "filelock",
)

RUN_IMPORT_PROBE = """
import sys
import pipelines.run
print("heavy:" + ",".join(sorted(m for m in {heavy!r} if m in sys.modules)))
"""


def test_importing_the_pipeline_imports_no_validation_drawing_or_flow_library() -> None:
    completed = subprocess.run(
        [sys.executable, "-c", RUN_IMPORT_PROBE.format(heavy=NOT_AT_IMPORT)],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    assert completed.stdout.splitlines()[-1] == "heavy:"


def test_the_table_specs_still_load_on_first_use() -> None:
    import schemas

    assert "calibration/poses" in schemas.TABLES
    assert schemas.TABLES["calibration/poses"].key == ("sensor_id", "repeat", "sample")
    assert schemas.TableSpec.__name__ == "TableSpec"
    with pytest.raises(AttributeError, match="module 'schemas' has no attribute 'NOPE'"):
        _ = schemas.NOPE  # type: ignore[attr-defined]


EXIT_PROBE = """
import atexit, sys
atexit.register(lambda: print("atexit hook ran", flush=True))
sys.argv = ["microdisp", "validate", sys.argv[1]]
from pipelines.cli import main
code = main()
print("not reached: the plain command leaves from main")
sys.exit(code)
"""


def test_a_plain_command_leaves_at_once_after_its_exit_hooks(tmp_path: Path) -> None:
    completed = subprocess.run(
        [sys.executable, "-c", EXIT_PROBE, "data/demo"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert completed.returncode == 0, completed.stderr
    lines = completed.stdout.splitlines()
    # Everything the command printed is there (flushed), then the hooks ran, then os._exit.
    assert lines[-2:] == ["verdict: every sensor can be processed", "atexit hook ran"]


def test_a_process_with_dask_or_threads_takes_the_normal_exit(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Dask, an in-process server or a thread of the command's own keep the normal exit;
    Prefect's event-loop threads, which its exit hooks stop, do not (only with prefect
    loaded: a thread of another owner with that name is not taken for one)."""
    import threading
    import types

    from pipelines import cli

    # The suite's own state (Prefect imported by other tests, their threads) is set aside.
    for name in (*cli._NEEDS_NORMAL_SHUTDOWN, "prefect"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    alone = [threading.main_thread()]
    monkeypatch.setattr(threading, "enumerate", lambda: alone)
    assert cli._plain_process()
    monkeypatch.setitem(sys.modules, "distributed", types.ModuleType("distributed"))
    assert not cli._plain_process()
    monkeypatch.delitem(sys.modules, "distributed")
    stop = threading.Event()
    worker = threading.Thread(target=stop.wait, daemon=True, name="GlobalEventLoopThread")
    worker.start()
    alone.append(worker)
    try:
        assert not cli._plain_process()  # prefect not loaded: not Prefect's thread
        monkeypatch.setitem(sys.modules, "prefect", types.ModuleType("prefect"))
        assert cli._plain_process()
        worker.name = "dataset-1"  # a thread of the command's own
        assert not cli._plain_process()
    finally:
        stop.set()
        worker.join()
    assert not worker.is_alive()
    alone.pop()
    assert cli._plain_process()


PREFECT_EXIT_PROBE = """
import atexit, sys
atexit.register(lambda: print("atexit hook ran", flush=True))
sys.argv = ["microdisp", "run", sys.argv[1], "--out", sys.argv[2], "--no-report"]
from pipelines.cli import main
code = main()
print("not reached: the command leaves from main")
sys.exit(code)
"""


@pytest.mark.slow
def test_a_prefect_run_leaves_at_once_after_its_exit_hooks(tmp_path: Path) -> None:
    """With the temporary server stopped and Prefect's queues drained, ``run`` leaves from main
    too: its results and its flow run are complete (the flow state test checks the latter)."""
    completed = subprocess.run(
        [sys.executable, "-c", PREFECT_EXIT_PROBE, "data/demo", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert completed.returncode == 0, completed.stderr
    lines = completed.stdout.splitlines()
    assert "not reached: the command leaves from main" not in lines
    assert lines[-1] == "atexit hook ran"
    assert (tmp_path / "demo" / "run.json").is_file()
