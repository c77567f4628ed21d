"""``microdisp schedule --timezone``: the cron runs in the named IANA zone (default UTC), and a
mistyped zone is refused before any server starts."""

from pathlib import Path

import pytest

from pipelines.flows.nightly import nightly_schedule


def test_the_cron_schedule_carries_the_time_zone() -> None:
    schedule = nightly_schedule(cron="0 2 * * *", timezone="Europe/Berlin")
    assert (schedule.cron, schedule.timezone) == ("0 2 * * *", "Europe/Berlin")
    assert nightly_schedule(cron="0 2 * * *").timezone == "UTC"
    assert nightly_schedule(interval_s=60).interval.total_seconds() == 60


def test_an_unknown_time_zone_is_refused_quoting_it() -> None:
    with pytest.raises(ValueError, match=r"^unknown time zone 'Europe/Berln': expected an IANA"):
        nightly_schedule(cron="0 2 * * *", timezone="Europe/Berln")
    with pytest.raises(ValueError, match="exactly one of cron and interval_s"):
        nightly_schedule(timezone="UTC")


def test_schedule_refuses_a_mistyped_zone_before_starting_prefect(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from pipelines.cli import main

    code = main(
        [
            "schedule",
            "--cron",
            "0 2 * * *",
            "--timezone",
            "Mars/Olympus",
            "--inbox",
            str(tmp_path),
            "--out",
            str(tmp_path / "out"),
        ]
    )
    assert code == 1
    assert "--timezone: unknown time zone 'Mars/Olympus'" in capsys.readouterr().err
    assert not (tmp_path / "out" / ".prefect").exists()
