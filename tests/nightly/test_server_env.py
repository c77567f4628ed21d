"""The local server of ``microdisp schedule``/``serve`` tells its UI where its API listens."""

from pathlib import Path

import pytest

from pipelines.nightly.server import server_env


def test_the_ui_is_told_the_port_the_server_listens_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("PREFECT_SERVER_UI_API_URL", raising=False)
    monkeypatch.delenv("PREFECT_UI_API_URL", raising=False)
    monkeypatch.setenv("PREFECT_API_URL", "http://elsewhere:1/api")
    env = server_env(tmp_path, port=48123)
    assert env["PREFECT_SERVER_UI_API_URL"] == "http://127.0.0.1:48123/api"  # not :4200
    assert env["PREFECT_SERVER_API_PORT"] == "48123"
    assert env["PREFECT_SERVER_API_HOST"] == "127.0.0.1"
    assert "PREFECT_API_URL" not in env


def test_a_configured_ui_api_url_is_kept(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PREFECT_UI_API_URL", "https://proxy.example/api")
    monkeypatch.delenv("PREFECT_SERVER_UI_API_URL", raising=False)
    env = server_env(tmp_path, port=48123)
    assert "PREFECT_SERVER_UI_API_URL" not in env
    assert env["PREFECT_UI_API_URL"] == "https://proxy.example/api"
