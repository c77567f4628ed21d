"""Start and stop a local ``prefect server`` for ``microdisp schedule`` (no prefect import).

A Prefect schedule fires only with a real server (the ephemeral API runs no scheduler). When
``PREFECT_API_URL`` is not set, ``microdisp schedule`` runs one itself: ``prefect server start``
as a subprocess in its own process group, bound to 127.0.0.1 on a free port, with PREFECT_HOME
under the output folder and analytics off; it waits for ``/api/health`` and stops the whole
process group on exit.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path

from pipelines.children import new_process_group_kwargs
from pipelines.children import stop_process_group as _stop_group

STARTUP_TIMEOUT_S = 120.0
STOP_TIMEOUT_S = 20.0
PID_FILE = "server.pid"
LOG_FILE = "server.log"


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free on ``host`` a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def is_healthy(api_url: str, *, timeout_s: float = 2.0) -> bool:
    """Whether ``<api_url>/health`` answers HTTP 200."""
    try:
        with urllib.request.urlopen(f"{api_url}/health", timeout=timeout_s) as response:
            return int(response.status) == 200
    except (urllib.error.URLError, OSError, ValueError):
        return False


def server_env(home: Path, *, host: str = "127.0.0.1", port: int | None = None) -> dict[str, str]:
    """Environment of the server subprocess: PREFECT_HOME, analytics off, no API URL.

    With ``port``, the server's own settings say where it listens
    (``PREFECT_SERVER_API_HOST``/``_PORT``) and its UI is told the API URL
    (``PREFECT_SERVER_UI_API_URL``): otherwise the UI computes it from the default port 4200 and
    says "Can't connect to Server API" while the server listens elsewhere.
    """
    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    env.update(
        PREFECT_HOME=str(home),
        PREFECT_SERVER_ANALYTICS_ENABLED="false",
        DO_NOT_TRACK="1",
        PREFECT_UI_ENABLED=env.get("PREFECT_UI_ENABLED", "true"),
    )
    if port is not None:
        env.update(PREFECT_SERVER_API_HOST=host, PREFECT_SERVER_API_PORT=str(port))
        if not (env.get("PREFECT_SERVER_UI_API_URL") or env.get("PREFECT_UI_API_URL")):
            env["PREFECT_SERVER_UI_API_URL"] = f"http://{host}:{port}/api"  # unless configured
    return env


@contextlib.contextmanager
def local_prefect_server(
    home: Path,
    *,
    startup_timeout_s: float = STARTUP_TIMEOUT_S,
    log: Callable[[str], None] | None = None,
) -> Iterator[str]:
    """Run ``prefect server start`` on 127.0.0.1 for the duration of the ``with`` block.

    Parameters
    ----------
    home
        PREFECT_HOME of the server (its SQLite database, ``server.log``, ``server.pid``).
    startup_timeout_s
        How long to wait for ``/api/health`` [s].
    log
        Receives progress lines; default stderr.

    Yields
    ------
    str
        The API URL, ``http://127.0.0.1:<port>/api``.

    Raises
    ------
    RuntimeError
        When the server exits or does not become healthy in time (the log tail is quoted).
    """
    emit = log or (lambda line: print(line, file=sys.stderr, flush=True))
    home.mkdir(parents=True, exist_ok=True)
    port = free_port()
    api_url = f"http://127.0.0.1:{port}/api"
    command = [
        sys.executable,
        "-m",
        "prefect",
        "server",
        "start",
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
    ]
    log_path = home / LOG_FILE
    with log_path.open("ab") as log_file:
        process = subprocess.Popen(
            command,
            env=server_env(home, port=port),
            stdin=subprocess.DEVNULL,
            stdout=log_file,
            stderr=subprocess.STDOUT,
            **new_process_group_kwargs(),  # its own process group, stopped as a whole
        )
    (home / PID_FILE).write_text(f"{process.pid}\n")
    try:
        deadline = time.monotonic() + startup_timeout_s
        while not is_healthy(api_url):
            if process.poll() is not None:
                raise RuntimeError(
                    f"prefect server exited with code {process.returncode} before it was "
                    f"healthy; last lines of {log_path}:\n{_tail(log_path)}"
                )
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"prefect server not healthy at {api_url} after {startup_timeout_s:g} s; "
                    f"last lines of {log_path}:\n{_tail(log_path)}"
                )
            time.sleep(0.5)
        emit(
            f"microdisp: started a local Prefect server at {api_url} (PREFECT_HOME={home}, "
            f"log {log_path}); it stops when this command exits"
        )
        yield api_url
    finally:
        stop_process_group(process)
        with contextlib.suppress(FileNotFoundError):
            (home / PID_FILE).unlink()
        emit(f"microdisp: stopped the local Prefect server (pid {process.pid})")


def _tail(path: Path, lines: int = 20) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError as exc:
        return f"(cannot read: {exc})"


def stop_process_group(
    process: subprocess.Popen[bytes], *, timeout_s: float = STOP_TIMEOUT_S
) -> None:
    """Stop the process group of ``process`` (:func:`pipelines.children.stop_process_group`:
    SIGTERM then SIGKILL on POSIX, CTRL_BREAK then taskkill/TerminateProcess on Windows)."""
    _stop_group(process, timeout_s=timeout_s)
