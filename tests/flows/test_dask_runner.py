"""``microdisp run --runner dask``: the per-sensor tasks on a real Dask cluster give the same files.

A real ``distributed.LocalCluster`` (2 worker processes, one thread each) is started by the test;
the command runs its flow on it through prefect-dask's DaskTaskRunner (``--dask-address``), with
the temporary Prefect API server the command starts itself (its URL reaches the workers through
``PREFECT_API_URL``, so no worker starts a server of its own).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from pipelines.cli import main
from pipelines.simulation import SCENARIOS, simulate
from pipelines.simulation.writer import write_dataset


@pytest.mark.prefect
@pytest.mark.slow
def test_dask_runner_writes_the_calibration_of_the_plain_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    distributed = pytest.importorskip("distributed")
    # prefect imported before the command sets PREFECT_API_URL (as in a full test session): the
    # workers must still get the command's server from the task context
    pytest.importorskip("prefect")
    monkeypatch.delenv("PREFECT_API_URL", raising=False)
    folder = write_dataset(simulate(SCENARIOS["demo"], 2021), tmp_path / "inbox" / "demo")
    plain, dask = tmp_path / "plain", tmp_path / "dask"
    assert main(["run", str(folder), "--out", str(plain), "--no-prefect", "--no-report"]) == 0

    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        address = cluster.scheduler_address
        code = main(
            ["run", str(folder), "--out", str(dask), "--no-report", "--runner", "dask",
             "--dask-address", address]
        )  # fmt: skip
        assert code == 0
    assert "PREFECT_API_URL" not in os.environ  # the command's temporary server is gone
    for name in ("calibration.csv", "accuracy.csv", "repeatability.csv", "monitoring.csv"):
        assert (dask / "demo" / name).read_bytes() == (plain / "demo" / name).read_bytes(), name


CORPUS = Path(__file__).parents[1] / "data" / "broken"
REPO = Path(__file__).parents[2]


@pytest.mark.prefect
@pytest.mark.slow
def test_on_dask_a_failed_sensor_fails_alone_and_the_flow_run_is_failed(tmp_path: Path) -> None:
    """Batched sensor tasks and the one monitoring task run keep each sensor's failure its own:
    exit 2, the flow run Failed naming S2, S1's results written, S2's failure in the log."""
    import subprocess
    import sys
    import time

    pytest.importorskip("distributed")
    from prefect.client.orchestration import get_client
    from prefect.settings import PREFECT_API_URL
    from prefect.testing.utilities import prefect_test_harness

    with prefect_test_harness(server_startup_timeout=90):
        env = dict(os.environ, PREFECT_API_URL=PREFECT_API_URL.value(), PYTHONPATH=str(REPO))
        done = subprocess.run(
            [sys.executable, "-m", "pipelines.cli", "run", str(CORPUS / "translation_only_poses"),
             "--out", str(tmp_path / "reports"), "--no-report", "--runner", "dask",
             "--dask-workers", "2"],
            env=env, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert done.returncode == 2, done.stderr[-2000:]
        with get_client(sync_client=True) as client:
            deadline = time.monotonic() + 20
            runs = client.read_flow_runs(limit=10)
            while not all(r.state and r.state.is_final() for r in runs):
                assert time.monotonic() < deadline, runs
                time.sleep(0.5)
                runs = client.read_flow_runs(limit=10)
            logs = [entry.message for entry in client.read_logs(limit=200)]
            task_runs = {r.name for r in client.read_task_runs(limit=50)}
    assert len(runs) == 1
    state = runs[0].state
    assert state is not None and state.is_failed(), state
    assert state.message is not None and "sensor(s) failed: S2" in state.message, state.message
    assert any("S1 calibrated" in line for line in logs), logs[:30]
    assert any(line.startswith("S2: ") for line in logs), logs[:30]  # its failure, by name
    assert {"calibrate-S1", "calibrate-S2", "monitoring"} <= task_runs, task_runs
    assert not any(name.startswith("monitor-") for name in task_runs), task_runs
    calibration = (tmp_path / "reports" / "translation_only_poses" / "calibration.csv").read_text()
    assert "S1" in calibration and "S2" not in calibration


@pytest.mark.slow
def test_the_local_cluster_starts_in_the_background_with_its_workers_warm() -> None:
    distributed = pytest.importorskip("distributed")
    from pipelines.flows.cluster import WORKER_MODULES, LocalClusterStart

    with LocalClusterStart(1) as cluster:
        address = cluster.address()
        with distributed.Client(address) as client:
            loaded = client.run(
                lambda: [name in __import__("sys").modules for name in WORKER_MODULES]
            )
    assert list(loaded.values()) == [[True] * len(WORKER_MODULES)]


def test_a_local_cluster_that_cannot_start_says_why(monkeypatch: pytest.MonkeyPatch) -> None:
    distributed = pytest.importorskip("distributed")
    from pipelines.flows.cluster import LocalClusterStart

    def refuse(**kwargs: object) -> None:
        raise OSError("no free port")

    monkeypatch.setattr(distributed, "LocalCluster", refuse)
    cluster = LocalClusterStart(2)
    with pytest.raises(OSError, match="no free port"):
        cluster.address()
    cluster.close()  # nothing to close, no error
