"""Process groups and their stop on a platform without POSIX process groups (Windows, faked:
``os.killpg`` and ``signal.SIGKILL`` removed), and on this one (a real group of two processes)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from typing import Any

import pytest

from pipelines import children


class FakeProcess:
    """What stop_process_group calls on a Popen, recorded; exits on the chosen call."""

    def __init__(self, exits_on: str) -> None:
        self.pid = 4242
        self.calls: list[str] = []
        self.exits_on = exits_on
        self.done = False

    def poll(self) -> int | None:
        return 0 if self.done else None

    def send_signal(self, sig: Any) -> None:
        self.calls.append(f"send_signal({sig})")
        self.done = self.done or self.exits_on == "break"

    def terminate(self) -> None:
        self.calls.append("terminate")
        self.done = self.done or self.exits_on == "terminate"

    def kill(self) -> None:
        self.calls.append("kill")
        self.done = True

    def wait(self, timeout: float | None = None) -> int:
        if not self.done:
            raise subprocess.TimeoutExpired("fake", timeout or 0)
        return 0


@pytest.fixture
def windows(monkeypatch: pytest.MonkeyPatch) -> list[list[str]]:
    """No killpg, no SIGKILL, a CTRL_BREAK_EVENT; records the taskkill commands run."""
    monkeypatch.delattr(os, "killpg")
    monkeypatch.delattr(signal, "SIGKILL")
    monkeypatch.setattr(signal, "CTRL_BREAK_EVENT", 1, raising=False)
    monkeypatch.setattr(subprocess, "CREATE_NEW_PROCESS_GROUP", 0x200, raising=False)
    ran: list[list[str]] = []
    monkeypatch.setattr(children.subprocess, "run", lambda command, **kw: ran.append(command))
    return ran


def test_windows_children_get_a_new_process_group(windows: list[list[str]]) -> None:
    assert not children.posix_groups()
    assert children.new_process_group_kwargs() == {"creationflags": 0x200}


def test_windows_stop_sends_ctrl_break_to_the_group(windows: list[list[str]]) -> None:
    process = FakeProcess(exits_on="break")
    children.stop_process_group(process, timeout_s=0.01)  # type: ignore[arg-type]
    assert process.calls == ["send_signal(1)"]
    assert windows == []


def test_windows_stop_kills_the_tree_when_the_group_ignores_ctrl_break(
    windows: list[list[str]],
) -> None:
    process = FakeProcess(exits_on="never")
    children.stop_process_group(process, timeout_s=0.01)  # type: ignore[arg-type]
    assert process.calls == ["send_signal(1)", "kill"]
    assert windows == [["taskkill", "/PID", "4242", "/T", "/F"]]


def test_without_ctrl_break_the_process_is_terminated(
    windows: list[list[str]], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delattr(signal, "CTRL_BREAK_EVENT")
    process = FakeProcess(exits_on="terminate")
    children.stop_process_group(process, timeout_s=0.01)  # type: ignore[arg-type]
    assert process.calls == ["terminate"]


@pytest.mark.skipif(not hasattr(os, "killpg"), reason="POSIX process groups")
def test_posix_stop_ends_the_whole_group() -> None:
    import psutil

    sleeper = "import time; time.sleep(60)"
    code = (
        "import subprocess, sys, time; "
        f"subprocess.Popen([sys.executable, '-c', {sleeper!r}]); time.sleep(60)"
    )
    process = subprocess.Popen([sys.executable, "-c", code], **children.new_process_group_kwargs())
    deadline = time.monotonic() + 10
    while not psutil.Process(process.pid).children() and time.monotonic() < deadline:
        time.sleep(0.1)
    (grandchild,) = psutil.Process(process.pid).children()
    started = time.monotonic()
    children.stop_process_group(process, timeout_s=10)
    assert process.returncode == -signal.SIGTERM
    assert time.monotonic() - started < 5
    # the grandchild, in the same group, is gone too (or a zombie awaiting its reaper)
    with contextlib.suppress(psutil.NoSuchProcess, psutil.TimeoutExpired):
        grandchild.wait(timeout=5)
    assert not grandchild.is_running() or grandchild.status() == psutil.STATUS_ZOMBIE
