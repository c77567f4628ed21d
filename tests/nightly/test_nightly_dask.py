"""``microdisp nightly --prefect --runner dask``: two datasets at once, their per-sensor tasks on
one real ``distributed.LocalCluster`` (started by the test, named by ``--dask-address``), give
the calibration.csv of the plain nightly run (no Prefect) byte for byte. (No reports: the
tables are what the runner could change, and four reports would double the test's time.)"""

from __future__ import annotations

import os
import shutil
import sqlite3
from pathlib import Path

import pytest

from pipelines.cli import main

VALID = Path(__file__).parents[1] / "data" / "broken" / "valid"


def _inbox(root: Path) -> Path:
    inbox = root / "inbox"
    for name in ("line-a", "line-b"):
        folder = shutil.copytree(VALID, inbox / name)
        manifest = folder / "dataset.toml"
        text = manifest.read_text()
        assert 'id = "valid"' in text
        manifest.write_text(text.replace('id = "valid"', f'id = "{name}"', 1))
    return inbox


@pytest.mark.prefect
@pytest.mark.slow
def test_nightly_on_dask_writes_the_calibration_of_the_plain_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # no capsys: Prefect's console log handler would keep the captured stream, closed after
    # this test, and fail the Prefect tests that follow in the same session
    distributed = pytest.importorskip("distributed")
    pytest.importorskip("prefect")
    monkeypatch.delenv("PREFECT_API_URL", raising=False)
    from pipelines.nightly import runner

    monkeypatch.setattr(runner, "default_render", lambda: None)  # the tables are the point
    inbox = _inbox(tmp_path)
    plain, dask = tmp_path / "plain", tmp_path / "dask"
    common = ["nightly", "--inbox", str(inbox), "--settle-seconds", "0", "--max-datasets", "2"]
    assert main([*common, "--out", str(plain)]) == 0
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        code = main(
            [*common, "--out", str(dask), "--prefect", "--runner", "dask",
             "--dask-address", cluster.scheduler_address]
        )  # fmt: skip
    assert code == 0
    assert "PREFECT_API_URL" not in os.environ  # the command's temporary server is gone
    with sqlite3.connect(dask / "registry.sqlite") as db:
        rows = list(db.execute("SELECT dataset_id, status, exit_code FROM datasets"))
    assert rows == [("line-a", "done", 0), ("line-b", "done", 0)]
    for name in ("line-a", "line-b"):
        for table in ("calibration.csv", "accuracy.csv", "repeatability.csv"):
            assert (dask / name / table).read_bytes() == (plain / name / table).read_bytes()
