"""The per-dataset flow run's final state tells the truth of the run (Prefect 3 takes it from the
returned State): exit 0 → Completed, 2 → Failed naming the failed sensors, 1 → Failed.

One test starts a temporary Prefect server (prefect_test_harness, ~10 s) and runs ``microdisp
run`` against it in a subprocess; the others need no server.
"""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipelines.run import EXIT_NOTHING_DONE, EXIT_OK, EXIT_SOME_FAILED, RunOutcome

CORPUS = Path(__file__).parents[1] / "data" / "broken"
REPO = Path(__file__).parents[2]


def outcome(code: int, status: dict[str, str]) -> RunOutcome:
    return RunOutcome("D1", Path("/r/D1"), code, None, status, "message of the run")


def test_final_state_is_completed_only_for_exit_0() -> None:
    from pipelines.flows.dataset import final_state

    ok = final_state(outcome(EXIT_OK, {"S1": "ok", "S2": "ok-with-warnings"}))
    assert ok.is_completed()
    partial = final_state(outcome(EXIT_SOME_FAILED, {"S1": "failed", "S2": "ok", "S3": "not-run"}))
    assert partial.is_failed()
    assert partial.message is not None
    assert partial.message.startswith("D1: sensor(s) failed: S1, S3 (the other sensors' results")
    nothing = final_state(
        RunOutcome("D2", None, EXIT_NOTHING_DONE, None, {}, "dataset folder not found: x")
    )
    assert nothing.is_failed()
    assert nothing.message == "D2: dataset folder not found: x (exit code 1)"


def test_a_mistyped_dataset_path_fails_before_prefect_starts(tmp_path: Path) -> None:
    from pipelines.cli import main

    started = time.monotonic()
    code = main(["run", str(tmp_path / "no-such-dataset"), "--out", str(tmp_path / "out")])
    assert code == EXIT_NOTHING_DONE
    assert time.monotonic() - started < 2.0  # no server was started
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


@pytest.mark.prefect
@pytest.mark.slow
def test_a_run_with_a_failed_sensor_exits_2_and_its_flow_run_is_failed(tmp_path: Path) -> None:
    from prefect.client.orchestration import get_client
    from prefect.settings import PREFECT_API_URL
    from prefect.testing.utilities import prefect_test_harness

    with prefect_test_harness(server_startup_timeout=90):
        api_url = PREFECT_API_URL.value()
        env = dict(os.environ, PREFECT_API_URL=api_url, PYTHONPATH=str(REPO))
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "pipelines.cli",
                "run",
                str(CORPUS / "translation_only_poses"),
                "--out",
                str(tmp_path / "reports"),
                "--no-report",
            ],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert done.returncode == EXIT_SOME_FAILED, done.stderr[-2000:]
        with get_client(sync_client=True) as client:
            runs = client.read_flow_runs(limit=10)
            deadline = time.monotonic() + 20
            while (
                not any(r.state and r.state.is_final() for r in runs)
                and time.monotonic() < deadline
            ):
                time.sleep(0.5)
                runs = client.read_flow_runs(limit=10)
            logs = [entry.message for entry in client.read_logs(limit=200)]
            artifacts = {a.key: a for a in client.read_artifacts(limit=50) if a.key}
    assert len(runs) == 1, [r.name for r in runs]
    state = runs[0].state
    assert state is not None and state.is_failed(), state
    assert state.message is not None and "sensor(s) failed: S2" in state.message, state.message
    # the other sensor's results are written
    assert (tmp_path / "reports").is_dir()
    # progress and the sensors' INFO lines reach the run's log
    assert any("sensors: 2 item(s)" in line for line in logs), logs[:30]
    assert any("S1 calibrated" in line for line in logs), logs[:30]
    # the table artifact carries status, verdict, U and tolerance
    table = next(a for k, a in artifacts.items() if k.endswith("-sensors"))
    assert "U_um" in str(table.data) and "tolerance_um" in str(table.data), table.data
    assert "failed" in str(table.data)


def test_the_flow_has_a_time_out_and_run_takes_another() -> None:
    from pipelines.cli import build_parser
    from pipelines.flows.dataset import FLOW_TIMEOUT_S, process_dataset

    assert process_dataset.timeout_seconds == FLOW_TIMEOUT_S
    assert process_dataset.with_options(timeout_seconds=60).timeout_seconds == 60
    args = build_parser().parse_args(["run", "d", "--timeout-s", "90"])
    assert args.timeout_s == 90.0
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "d", "--timeout-s", "0"])
