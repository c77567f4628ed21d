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
