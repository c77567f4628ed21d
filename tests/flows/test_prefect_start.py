"""What ``microdisp run`` does before its flow starts: a Prefect API the user configured (the
environment, .env, prefect.toml, pyproject.toml or the active profile, as Prefect 3 reads them) is
used and no temporary server is started; the dataset read while a temporary server boots is
handed to the flow run of the same folder and settings only."""

import time
from pathlib import Path

import pytest

from pipelines.flows.api_server import configured_api_url, temporary_api_server
from pipelines.flows.plain import current_read_ahead, read_ahead, using_read_ahead
from pipelines.nightly.server import free_port
from pipelines.run import EXIT_NOTHING_DONE
from pipelines.settings import RunSettings

DEMO = Path(__file__).parents[2] / "data" / "demo"
PROFILES = """active = "line"

[profiles.line]
PREFECT_API_URL = "http://tracker-pc:4200/api"

[profiles.other]
PREFECT_API_URL = "http://other:4200/api"
"""


@pytest.fixture
def home(tmp_path: Path) -> dict[str, str]:
    """An environment with its own PREFECT_HOME and nothing configured."""
    (tmp_path / "home").mkdir()
    (tmp_path / "cwd").mkdir()
    return {"PREFECT_HOME": str(tmp_path / "home")}


def test_nothing_configured_means_a_temporary_server(tmp_path: Path, home: dict[str, str]) -> None:
    assert configured_api_url(home, tmp_path / "cwd") is None
    (tmp_path / "home" / "profiles.toml").write_text(
        'active = "ephemeral"\n[profiles.ephemeral]\nPREFECT_SERVER_EPHEMERAL_ENABLED = "true"\n'
    )
    assert configured_api_url(home, tmp_path / "cwd") is None


def test_the_active_profile_names_the_server(tmp_path: Path, home: dict[str, str]) -> None:
    (tmp_path / "home" / "profiles.toml").write_text(PROFILES)
    cwd = tmp_path / "cwd"
    assert configured_api_url(home, cwd) == "http://tracker-pc:4200/api"
    assert configured_api_url({**home, "PREFECT_PROFILE": "other"}, cwd) == "http://other:4200/api"
    moved = tmp_path / "profiles-elsewhere.toml"
    (tmp_path / "home" / "profiles.toml").rename(moved)
    assert configured_api_url(home, cwd) is None
    assert configured_api_url({**home, "PREFECT_PROFILES_PATH": str(moved)}, cwd) == (
        "http://tracker-pc:4200/api"
    )


def test_prefects_order_environment_dotenv_toml_pyproject_profile(
    tmp_path: Path, home: dict[str, str]
) -> None:
    cwd = tmp_path / "cwd"
    (tmp_path / "home" / "profiles.toml").write_text(PROFILES)
    (cwd / "pyproject.toml").write_text('[tool.prefect.api]\nurl = "http://pyproject/api"\n')
    assert configured_api_url(home, cwd) == "http://pyproject/api"
    (cwd / "prefect.toml").write_text('[api]\nurl = "http://prefect-toml/api"\n')
    assert configured_api_url(home, cwd) == "http://prefect-toml/api"
    (cwd / ".env").write_text("# the line's server\nPREFECT_API_URL='http://dotenv/api'\n")
    assert configured_api_url(home, cwd) == "http://dotenv/api"
    assert configured_api_url({**home, "PREFECT_API_URL": "http://env/api"}, cwd) == (
        "http://env/api"
    )


def test_a_configured_server_is_used_and_none_is_started(
    tmp_path: Path, home: dict[str, str], monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "home" / "profiles.toml").write_text(PROFILES)
    monkeypatch.delenv("PREFECT_API_URL", raising=False)
    monkeypatch.setenv("PREFECT_HOME", home["PREFECT_HOME"])
    monkeypatch.chdir(tmp_path / "cwd")
    with temporary_api_server() as server:
        assert server is None


def test_run_checks_the_profiles_server_before_anything_starts(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from pipelines.cli import main

    url = f"http://127.0.0.1:{free_port()}/api"  # nobody listens there
    (tmp_path / "profiles.toml").write_text(
        f'active = "line"\n[profiles.line]\nPREFECT_API_URL = "{url}"\n'
    )
    monkeypatch.delenv("PREFECT_API_URL", raising=False)
    monkeypatch.setenv("PREFECT_PROFILES_PATH", str(tmp_path / "profiles.toml"))
    monkeypatch.chdir(tmp_path)
    started = time.monotonic()
    code = main(["run", str(DEMO), "--out", str(tmp_path / "out")])
    assert code == EXIT_NOTHING_DONE
    assert time.monotonic() - started < 5.0  # refused at once: no temporary server was started


def test_a_read_ahead_serves_only_its_own_folder_and_settings(tmp_path: Path) -> None:
    ahead = read_ahead(DEMO / "." / "")
    assert ahead.seconds > 0 and not isinstance(ahead.dataset, Exception)
    with using_read_ahead(ahead):
        assert current_read_ahead(DEMO, None) is ahead
        assert current_read_ahead(tmp_path, None) is None
        assert current_read_ahead(DEMO, RunSettings(bins=7)) is None
    assert current_read_ahead(DEMO, None) is None
    missing = read_ahead(tmp_path / "no-such-dataset")
    assert isinstance(missing.dataset, Exception)  # the error the flow's ingest would return
