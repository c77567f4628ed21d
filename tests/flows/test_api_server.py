"""The command's temporary Prefect API server: a start that fails while booting is retried on a
new port (two commands started at once share Prefect's SQLite database and race for ports), and
a server that keeps failing is reported with its own last log lines."""

import subprocess
import sys
from pathlib import Path

import pytest

from pipelines.flows.api_server import START_ATTEMPTS, ApiServer, database_env
from pipelines.nightly.server import free_port, stop_process_group

FAIL = [
    sys.executable,
    "-c",
    "import sys; print('database is locked', file=sys.stderr); sys.exit(3)",
]


def _failing(log: Path) -> subprocess.Popen[bytes]:
    with log.open("ab") as out:
        return subprocess.Popen(FAIL, stderr=out)


def _healthy(root: Path) -> tuple[str, subprocess.Popen[bytes]]:
    """A plain HTTP server whose /api/health answers 200 (a file), on a free port."""
    (root / "api").mkdir(exist_ok=True)
    (root / "api" / "health").write_text("true")
    port = free_port()
    process = subprocess.Popen(
        [sys.executable, "-m", "http.server", str(port), "--bind", "127.0.0.1"],
        cwd=root,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    return f"http://127.0.0.1:{port}/api", process


@pytest.fixture(autouse=True)
def _api_url_restored(monkeypatch: pytest.MonkeyPatch) -> None:
    """ApiServer.wait exports the URL of a restarted server: undo it after each test."""
    monkeypatch.setenv("PREFECT_API_URL", "")  # recorded, so that undoing removes it again
    monkeypatch.delenv("PREFECT_API_URL")


def test_a_start_that_fails_while_booting_is_retried(tmp_path: Path) -> None:
    log = tmp_path / "server.log"
    started: list[subprocess.Popen[bytes]] = []

    def spawn() -> tuple[str, subprocess.Popen[bytes]]:
        url, process = _healthy(tmp_path)
        started.append(process)
        return url, process

    server = ApiServer("http://127.0.0.1:9/api", _failing(log), 30.0, spawn, log)
    try:
        server.wait()
        assert len(started) == 1 and server.process is started[0]
        assert server.api_url.endswith("/api") and ":9/" not in server.api_url
    finally:
        for process in started:
            stop_process_group(process, timeout_s=5.0)


def test_a_server_that_keeps_failing_says_why(tmp_path: Path) -> None:
    log = tmp_path / "server.log"
    spawned = []

    def spawn() -> tuple[str, subprocess.Popen[bytes]]:
        spawned.append(1)
        return "http://127.0.0.1:9/api", _failing(log)

    server = ApiServer("http://127.0.0.1:9/api", _failing(log), 30.0, spawn, log)
    with pytest.raises(RuntimeError, match=r"exited with code 3: .*database is locked"):
        server.wait()
    assert len(spawned) == START_ATTEMPTS - 1


def test_the_temporary_server_has_a_database_per_prefect_version(tmp_path: Path) -> None:
    import importlib.metadata

    version = importlib.metadata.version("prefect")
    found = database_env({"PREFECT_HOME": str(tmp_path / "home")})
    expected = f"sqlite+aiosqlite:///{tmp_path / 'home' / f'microdisp-prefect-{version}.db'}"
    assert found == {"PREFECT_SERVER_DATABASE_CONNECTION_URL": expected}
    assert (tmp_path / "home").is_dir()
    configured = {"PREFECT_API_DATABASE_CONNECTION_URL": "postgresql+asyncpg://db/prefect"}
    assert database_env(configured) == {}  # a configured database is the user's choice
