"""``nightly --notify URL``: a night with a failed dataset, failed sensors or a drift alarm sends
one Apprise notification naming the dataset, the sensors and the report; a quiet night none.
Delivered to a local HTTP endpoint (Apprise ``json://`` URL on the loopback)."""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Iterator
from http.server import BaseHTTPRequestHandler, HTTPServer
from pathlib import Path
from typing import Any

import pytest

from pipelines.cli import main
from pipelines.nightly.notify import dataset_alerts
from pipelines.nightly.runner import DatasetReport

HERE = Path(__file__).parent


@pytest.fixture(autouse=True)
def _fakes_importable(monkeypatch: pytest.MonkeyPatch, fakes: object) -> None:
    monkeypatch.syspath_prepend(str(HERE))


@pytest.fixture
def endpoint() -> Iterator[tuple[str, list[dict[str, Any]]]]:
    """A loopback HTTP server recording the JSON bodies POSTed to it, and its json:// URL."""
    received: list[dict[str, Any]] = []

    class Handler(BaseHTTPRequestHandler):
        def do_POST(self) -> None:
            length = int(self.headers.get("Content-Length", 0))
            received.append(json.loads(self.rfile.read(length)))
            self.send_response(200)
            self.end_headers()

        def log_message(self, *args: object) -> None:
            pass

    server = HTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"json://127.0.0.1:{server.server_port}/hook", received
    finally:
        server.shutdown()
        server.server_close()


def _nightly(inbox: Path, out: Path, *extra: str) -> int:
    return main(["nightly", "--inbox", str(inbox), "--out", str(out), "--settle-seconds", "0",
                 "--process", "nightly_fakes:fake_process", *extra])  # fmt: skip


def test_a_failed_dataset_and_a_failed_sensor_reach_the_endpoint(
    tmp_path: Path,
    make_dataset: Callable[..., Path],
    endpoint: tuple[str, list[dict[str, Any]]],
) -> None:
    url, received = endpoint
    inbox, out = tmp_path / "inbox", tmp_path / "out"
    make_dataset(inbox / "1", "night-ok")
    assert _nightly(inbox, out, "--notify", url) == 0
    assert received == []  # a quiet night says nothing
    make_dataset(inbox / "2", "night-crash", fail=True)
    make_dataset(inbox / "3", "night-partial", exit_code=2)
    assert _nightly(inbox, out, "--notify", url, "--notify", url) == 2
    assert len(received) == 2  # one message per URL
    message = received[0]
    assert message["title"].startswith("microdisp nightly ") and "2 alert(s)" in message["title"]
    body = message["message"]
    assert "- night-crash: dataset failed:" in body
    partial = next(line for line in body.splitlines() if line.startswith("- night-partial"))
    assert "sensors failed [" in partial and "report: file://" in partial


def test_a_wrong_url_is_refused_before_the_night(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _nightly(tmp_path, tmp_path / "out", "--notify", "nonsense") == 1
    assert "--notify 'nonsense' is not an Apprise URL" in capsys.readouterr().err


def test_a_drift_alarm_names_the_drifting_sensors(tmp_path: Path) -> None:
    entry = DatasetReport(
        path=tmp_path, dataset_id="d", action="process", reason="new content", status="done",
        exit_code=0, results_dir=None, flagged=("SP1/weighted/wcs/median", "SP2/robust/wcs/median"),
    )  # fmt: skip
    (alert,) = dataset_alerts(entry)
    assert (alert.kind, alert.sensors) == ("drift", ("SP1", "SP2"))
