"""A temporary Prefect API server for one command, started before prefect is imported.

Without ``PREFECT_API_URL`` Prefect starts its own temporary server the first time a flow runs,
after ``import prefect``: the two (each several seconds here) run one after the other. Starting
the same server (``uvicorn prefect.server.api.server:create_app``, no UI, as Prefect's
``SubprocessASGIServer`` does) as the command's first action lets it boot on the other core while
this process imports prefect and the pipeline. Its URL goes into ``PREFECT_API_URL``, so Dask or
process workers use it too rather than each starting a temporary server of their own
(docs/operations.md).

No prefect import here: this module must stay cheap.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

from pipelines.children import die_with_parent_hook, new_process_group_kwargs, stop_process_group
from pipelines.nightly.server import free_port, is_healthy

STARTUP_TIMEOUT_S = 90.0


#: Starts the server process on a fresh free port: (api_url, process).
Spawn = Callable[[], tuple[str, "subprocess.Popen[bytes]"]]
#: Starts tried when the server exits while booting: two commands started at once share
#: Prefect's SQLite database (PREFECT_HOME), and one may fail its start-up migration, or lose
#: its free port to the other.
START_ATTEMPTS = 3


@dataclass
class ApiServer:
    """A started server; :meth:`wait` blocks until ``/api/health`` answers."""

    api_url: str
    process: subprocess.Popen[bytes]
    timeout_s: float = STARTUP_TIMEOUT_S
    spawn: Spawn | None = None
    log_path: Path | None = None

    def wait(self) -> None:
        """Wait until the server is healthy; start it again (a new port) when it exits while
        booting, up to START_ATTEMPTS starts in all.

        Raises
        ------
        RuntimeError
            When the server exits on every attempt (with the last lines of its log), or is not
            healthy within ``timeout_s``.
        """
        deadline = time.monotonic() + self.timeout_s
        attempts = 1
        while not is_healthy(self.api_url, timeout_s=1.0):
            if self.process.poll() is not None:
                if self.spawn is None or attempts >= START_ATTEMPTS:
                    raise RuntimeError(
                        f"the temporary Prefect server exited with code "
                        f"{self.process.returncode}{self._last_log_lines()}"
                    )
                attempts += 1
                self.api_url, self.process = self.spawn()
                os.environ["PREFECT_API_URL"] = self.api_url
                deadline = time.monotonic() + self.timeout_s
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"the temporary Prefect server at {self.api_url} was not healthy after "
                    f"{self.timeout_s:g} s (PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS)"
                )
            time.sleep(0.05)

    def _last_log_lines(self, n: int = 3) -> str:
        if self.log_path is None:
            return ""
        try:
            lines = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return f": {' | '.join(lines[-n:])}" if lines else ""


def _timeout_s() -> float:
    try:
        return float(os.environ.get("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", ""))
    except ValueError:
        return STARTUP_TIMEOUT_S


def database_env(env: Mapping[str, str]) -> dict[str, str]:
    """The temporary server's database: one SQLite file per Prefect version under PREFECT_HOME
    (``microdisp-prefect-<version>.db``), unless a database is configured.

    Prefect's default ``prefect.db`` there is shared by every Prefect on the machine; once a
    newer one has migrated it, an older one cannot start ("Can't locate revision"), and this
    package's Prefect is whatever its environment resolved."""
    names = ("PREFECT_SERVER_DATABASE_CONNECTION_URL", "PREFECT_API_DATABASE_CONNECTION_URL")
    if any(env.get(name) for name in names):
        return {}
    try:
        version = importlib.metadata.version("prefect")
    except importlib.metadata.PackageNotFoundError:
        return {}
    home = Path(env.get("PREFECT_HOME") or Path.home() / ".prefect").expanduser()
    home.mkdir(parents=True, exist_ok=True)
    database = home / f"microdisp-prefect-{version}.db"
    return {names[0]: f"sqlite+aiosqlite:///{database}"}


def _toml_table(path: Path, *keys: str) -> dict[str, object]:
    """The table at ``keys`` of the TOML file ``path``; empty when absent or unreadable."""
    try:
        table: object = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return {}
    for key in keys:
        table = table.get(key, {}) if isinstance(table, dict) else {}
    return table if isinstance(table, dict) else {}


def _dotenv(path: Path) -> dict[str, str]:
    """``KEY=value`` lines of a ``.env`` file (comments, blanks and quotes as python-dotenv)."""
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError):
        return {}
    pairs = (line.removeprefix("export ").split("=", 1) for line in lines if "=" in line)
    return {
        key.strip(): value.strip().strip("'\"")
        for key, value in pairs
        if not key.strip().startswith("#")
    }


def configured_api_url(env: Mapping[str, str] | None = None, cwd: Path | None = None) -> str | None:
    """The Prefect API a user configured, read as Prefect 3 reads it, without importing prefect.

    In Prefect's order: the environment's ``PREFECT_API_URL``; a ``.env`` file, then
    ``prefect.toml`` (``[api] url``), then ``pyproject.toml`` (``[tool.prefect.api] url``) in the
    working folder; then the active profile of ``profiles.toml`` (``PREFECT_PROFILES_PATH``, else
    under ``PREFECT_HOME``, else ``~/.prefect``; the profile is ``PREFECT_PROFILE`` or the file's
    ``active``). None when none names a server: the command then starts a temporary one.
    """
    env = os.environ if env is None else env
    cwd = Path.cwd() if cwd is None else cwd
    dotenv = _dotenv(cwd / ".env")
    found = (
        env.get("PREFECT_API_URL")
        or dotenv.get("PREFECT_API_URL")
        or _toml_table(cwd / "prefect.toml", "api").get("url")
        or _toml_table(cwd / "pyproject.toml", "tool", "prefect", "api").get("url")
    )
    if not found:
        home = Path(env.get("PREFECT_HOME") or Path.home() / ".prefect").expanduser()
        profiles_path = Path(
            env.get("PREFECT_PROFILES_PATH")
            or dotenv.get("PREFECT_PROFILES_PATH")
            or home / "profiles.toml"
        )
        profiles = _toml_table(profiles_path)
        active = env.get("PREFECT_PROFILE") or profiles.get("active")
        found = _toml_table(profiles_path, "profiles", str(active)).get("PREFECT_API_URL")
    return str(found) if found else None


def _exit_on_sigterm(signum: int, frame: FrameType | None) -> None:
    raise SystemExit(128 + signum)


def _sigterm_handler(previous: object) -> Callable[[int, FrameType | None], None]:
    """The handler for the server's block: the caller's own (microdisp's CLI raises Terminated
    and remembers the signal), else SystemExit(143); either unwinds the block."""
    if callable(previous):
        return previous
    return _exit_on_sigterm


@contextlib.contextmanager
def temporary_api_server() -> Iterator[ApiServer | None]:
    """Start a temporary API server unless ``PREFECT_API_URL`` is set; stop it on exit.

    Sets ``PREFECT_API_URL`` for the ``with`` block (and the processes it starts), and restores it
    afterwards. Yields None when a server was already configured (:func:`configured_api_url`):
    that server is used, and nothing is started.
    """
    if configured_api_url():
        yield None
        return
    env = {
        **os.environ,
        "PREFECT_UI_ENABLED": "0",
        "PREFECT__SERVER_EPHEMERAL": "1",
        "PREFECT__SERVER_FINAL": "1",
        "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    }
    env.update(database_env(env))
    logs = tempfile.TemporaryDirectory(prefix="microdisp-prefect-server-")
    log_path = Path(logs.name) / "server.log"

    def spawn() -> tuple[str, subprocess.Popen[bytes]]:
        port = free_port()
        command = [
            sys.executable,
            "-m",
            "uvicorn",
            "--factory",
            "prefect.server.api.server:create_app",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--log-level",
            "error",
            "--lifespan",
            "on",
        ]
        with log_path.open("ab") as log:
            process = subprocess.Popen(
                command,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=log,  # why it failed, if it does (ApiServer.wait quotes it)
                **new_process_group_kwargs(),  # its own process group, stopped as a whole
                preexec_fn=die_with_parent_hook(),  # killed with this process, even on SIGKILL
            )
        return f"http://127.0.0.1:{port}/api", process

    api_url, process = spawn()
    os.environ["PREFECT_API_URL"] = api_url
    server = ApiServer(api_url, process, _timeout_s(), spawn, log_path)
    # SIGTERM must unwind this block too, or the server would outlive the command
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.getsignal(signal.SIGTERM) if main_thread else None
    if main_thread:
        signal.signal(signal.SIGTERM, _sigterm_handler(previous))
    try:
        yield server
    finally:
        os.environ.pop("PREFECT_API_URL", None)
        stop_process_group(server.process, timeout_s=10.0)
        logs.cleanup()
        if main_thread and previous is not None:
            signal.signal(signal.SIGTERM, previous)
