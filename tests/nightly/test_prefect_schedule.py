"""``microdisp schedule`` end to end: a real local Prefect server, a served interval schedule,
a scheduled nightly run that completes, then a clean shutdown of everything.

Bounded: the scheduled run must complete within RUN_TIMEOUT_S; the command must stop (and stop
its server) within STOP_TIMEOUT_S of SIGTERM. The fake per-dataset pipeline keeps it fast.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import sqlite3
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

HERE = Path(__file__).parent
RUN_TIMEOUT_S = 150.0
STOP_TIMEOUT_S = 60.0


def _post(url: str, body: dict[str, Any]) -> Any:
    request = urllib.request.Request(
        url, data=json.dumps(body).encode(), headers={"Content-Type": "application/json"}
    )
    with urllib.request.urlopen(request, timeout=10) as response:
        return json.loads(response.read())


def _done_runs(out: Path) -> list[tuple[str, str]]:
    path = out / "registry.sqlite"
    if not path.exists():
        return []
    try:
        connection = sqlite3.connect(path, timeout=5)
        try:
            rows = connection.execute("SELECT run_id, status FROM runs").fetchall()
        finally:
            connection.close()
    except sqlite3.Error:
        return []
    return [(str(r[0]), str(r[1])) for r in rows if r[1] == "done"]


def _kill_pid_file(path: Path) -> None:
    with contextlib.suppress(FileNotFoundError, ValueError, ProcessLookupError):
        os.killpg(int(path.read_text().strip()), signal.SIGKILL)


@pytest.mark.slow
@pytest.mark.prefect
def test_schedule_serves_and_a_scheduled_run_completes(
    tmp_path: Path, make_dataset: Callable[..., Path]
) -> None:
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    make_dataset(inbox / "night-1", "night-1")
    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    env.update(
        PYTHONPATH=os.pathsep.join([str(HERE), env.get("PYTHONPATH", "")]),
        PREFECT_SERVER_SERVICES_SCHEDULER_LOOP_SECONDS="5",
        PREFECT_RUNNER_POLL_FREQUENCY="2",
        PREFECT_UI_ENABLED="false",
        PREFECT_HOME=str(out / ".prefect"),
    )
    command = [
        str(Path(sys.executable).parent / "microdisp"), "schedule", "--interval", "15",
        "--inbox", str(inbox), "--out", str(out), "--settle-seconds", "0",
        "--process", "nightly_fakes:fake_process",
    ]  # fmt: skip
    stderr_path = tmp_path / "schedule.stderr"
    with stderr_path.open("wb") as stderr, (tmp_path / "schedule.stdout").open("wb") as stdout:
        process = subprocess.Popen(
            command, env=env, stdout=stdout, stderr=stderr, start_new_session=True,
            cwd=tmp_path,
        )  # fmt: skip
    try:
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while not _done_runs(out):
            assert process.poll() is None, stderr_path.read_text()
            assert time.monotonic() < deadline, (
                f"no scheduled run completed in {RUN_TIMEOUT_S} s:\n{stderr_path.read_text()}"
            )
            time.sleep(1.0)
        log = stderr_path.read_text()
        assert "PREFECT_API_URL was not set" in log
        match = re.search(r"local Prefect server at (http://127\.0\.0\.1:\d+/api)", log)
        assert match, log
        api = match.group(1)
        # the server's UI is told where its API listens (not the default port 4200)
        with urllib.request.urlopen(api.removesuffix("/api") + "/ui-settings", timeout=10) as r:
            assert json.loads(r.read())["api_url"] == api
        # the run went through the scheduler: a Prefect flow run created by the deployment
        deadline = time.monotonic() + 30
        while True:
            runs = _post(
                f"{api}/flow_runs/filter",
                {"flow_runs": {"state": {"type": {"any_": ["COMPLETED"]}}}},
            )
            if runs or time.monotonic() > deadline:
                break
            time.sleep(1.0)
        assert runs, "no COMPLETED flow run on the server"
        assert any(r["deployment_id"] and r["auto_scheduled"] for r in runs), runs
        artifacts = _post(f"{api}/artifacts/filter",
                          {"artifacts": {"key": {"any_": ["microdisp-nightly"]}}})  # fmt: skip
        assert artifacts and artifacts[0]["type"] == "markdown"
        assert ": OK" in artifacts[0]["data"] and "night-1" in artifacts[0]["data"]
        assert "report.html" in artifacts[0]["data"]
        assert (out / "night-1" / "drift.csv").is_file()
        server_pid = int((out / ".prefect" / "server.pid").read_text())

        process.send_signal(signal.SIGTERM)
        process.wait(timeout=STOP_TIMEOUT_S)
        log = stderr_path.read_text()
        assert "stopped the local Prefect server" in log, log
        assert not (out / ".prefect" / "server.pid").exists()
        with pytest.raises(ProcessLookupError):
            os.kill(server_pid, 0)
    finally:
        if process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(process.pid, signal.SIGKILL)
            process.wait(timeout=STOP_TIMEOUT_S)
        _kill_pid_file(out / ".prefect" / "server.pid")
