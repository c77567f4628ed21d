"""``microdisp nightly --prefect --runner dask``: two datasets at once, their per-sensor tasks on
one real ``distributed.LocalCluster`` (started by the test, named by ``--dask-address``), give
the calibration.csv of the plain nightly run (no Prefect) byte for byte. (No reports: the
tables are what the runner could change, and four reports would double the test's time.)"""

from __future__ import annotations

import os
import shutil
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
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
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
    verdict = capsys.readouterr().out
    assert code == 0, verdict
    assert "PREFECT_API_URL" not in os.environ  # the command's temporary server is gone
    for name in ("line-a", "line-b"):
        assert f"| {name} | process | done | 0 |" in verdict
        for table in ("calibration.csv", "accuracy.csv", "repeatability.csv"):
            assert (dask / name / table).read_bytes() == (plain / name / table).read_bytes()
