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
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from types import FrameType

from pipelines.children import die_with_parent_hook
from pipelines.nightly.server import free_port, is_healthy, stop_process_group

STARTUP_TIMEOUT_S = 90.0


@dataclass
class ApiServer:
    """A started server; :meth:`wait` blocks until ``/api/health`` answers."""

    api_url: str
    process: subprocess.Popen[bytes]
    timeout_s: float = STARTUP_TIMEOUT_S

    def wait(self) -> None:
        """Wait until the server is healthy.

        Raises
        ------
        RuntimeError
            When the server exits, or is not healthy within ``timeout_s``.
        """
        deadline = time.monotonic() + self.timeout_s
        while not is_healthy(self.api_url, timeout_s=1.0):
            if self.process.poll() is not None:
                raise RuntimeError(
                    f"the temporary Prefect server exited with code {self.process.returncode}"
                )
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"the temporary Prefect server at {self.api_url} was not healthy after "
                    f"{self.timeout_s:g} s (PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS)"
                )
            time.sleep(0.05)


def _timeout_s() -> float:
    try:
        return float(os.environ.get("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", ""))
    except ValueError:
        return STARTUP_TIMEOUT_S


def _exit_on_sigterm(signum: int, frame: FrameType | None) -> None:
    raise SystemExit(128 + signum)


@contextlib.contextmanager
def temporary_api_server() -> Iterator[ApiServer | None]:
    """Start a temporary API server unless ``PREFECT_API_URL`` is set; stop it on exit.

    Sets ``PREFECT_API_URL`` for the ``with`` block (and the processes it starts), and restores it
    afterwards. Yields None when a server was already configured.
    """
    if os.environ.get("PREFECT_API_URL"):
        yield None
        return
    port = free_port()
    api_url = f"http://127.0.0.1:{port}/api"
    env = {
        **os.environ,
        "PREFECT_UI_ENABLED": "0",
        "PREFECT__SERVER_EPHEMERAL": "1",
        "PREFECT__SERVER_FINAL": "1",
        "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    }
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
    process = subprocess.Popen(
        command,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # its own process group, stopped as a whole
        preexec_fn=die_with_parent_hook(),  # and killed with this process, even on SIGKILL
    )
    os.environ["PREFECT_API_URL"] = api_url
    # SIGTERM must unwind this block too, or the server would outlive the command
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _exit_on_sigterm) if main_thread else None
    try:
        yield ApiServer(api_url, process, _timeout_s())
    finally:
        os.environ.pop("PREFECT_API_URL", None)
        stop_process_group(process, timeout_s=10.0)
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
