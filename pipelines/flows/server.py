"""Prefect's ephemeral API server, started so that it dies with microdisp.

Prefect 3 starts its ephemeral server (``prefect.server.api.server.SubprocessASGIServer``) the
first time a client needs an API and no ``PREFECT_API_URL`` is set: ``subprocess.Popen`` of
``python -m uvicorn ... prefect.server.api.server:create_app``, stopped by an ``atexit`` hook.
An ``atexit`` hook runs on a normal exit and after SIGINT, not after SIGKILL (nor after SIGTERM
without a handler), so the server was orphaned. :func:`start_ephemeral_server` starts that same
singleton server from the calling (main) thread with :func:`pipelines.children.die_with_parent_hook`
as the child's ``preexec_fn``; Prefect's clients then find it running and use it.
"""

from __future__ import annotations

import os
import subprocess
from typing import Any

from pipelines.children import die_with_parent_hook


class _PopenDyingWithParent:
    """``subprocess`` as Prefect's server module sees it, with ``Popen`` tied to this process."""

    def __init__(self, hook: Any) -> None:
        self._hook = hook

    def __getattr__(self, name: str) -> Any:
        return getattr(subprocess, name)

    def Popen(self, *args: Any, **kwargs: Any) -> subprocess.Popen[Any]:
        kwargs.setdefault("preexec_fn", self._hook)
        return subprocess.Popen(*args, **kwargs)


def start_ephemeral_server() -> str | None:
    """Start Prefect's ephemeral API server now, in this thread, dying with this process.

    Does nothing (returns None) when ``PREFECT_API_URL`` names a server, or when ephemeral mode
    is off. Returns the server's API URL otherwise.
    """
    from prefect.settings import PREFECT_API_URL, PREFECT_SERVER_ALLOW_EPHEMERAL_MODE

    if PREFECT_API_URL.value() or os.environ.get("PREFECT_API_URL"):
        return None
    if not PREFECT_SERVER_ALLOW_EPHEMERAL_MODE.value():
        return None
    from prefect.server.api import server as server_module

    from pipelines.flows.api_server import database_env

    for key, value in database_env(os.environ).items():  # its own SQLite file per version
        os.environ.setdefault(key, value)

    hook = die_with_parent_hook()
    seen = getattr(server_module, "subprocess", None)
    if hook is not None and seen is subprocess:  # Prefect's module as we read it (3.4-3.9)
        setattr(server_module, "subprocess", _PopenDyingWithParent(hook))  # noqa: B010
    server = server_module.SubprocessASGIServer()
    server.start()
    return str(server.api_url)
