"""Tell someone when a night needs attention: Apprise notifications (``nightly --notify URL``).

A nightly run notifies every URL given (Apprise URLs: ``mailtos://``, ``msteams://``,
``slack://``, ``json://host/path`` for a plain HTTP POST of JSON, ...; Prefect already depends
on Apprise) when tonight's run has an alert:

- a dataset that failed (exit 1, a crash, an interrupted run) or conflicted;
- a dataset with failed sensors (exit 2; the sensors are named from its run.json);
- a drift alarm (a sensor whose O or t moved beyond the threshold, drift.csv).

One message per night: the title names the run and the number of alerts, the body one line per
alert with the dataset, the sensors and the link to the report (``file://`` URI of report.pdf,
else the results folder). A notification that cannot be delivered is logged, never fails the
night (its results are written already).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from pipelines.nightly.runner import DatasetReport, NightlySummary


@dataclass(frozen=True)
class Alert:
    """One reason to tell someone.

    Attributes
    ----------
    dataset_id : str
        The dataset (its folder name when the manifest did not parse).
    kind : {"dataset failed", "sensors failed", "drift"}
    sensors : tuple of str
        The failed or drifting sensors (empty for a dataset that failed as a whole).
    link : str or None
        ``file://`` URI of the report (else of the results folder), when there is one.
    message : str
        How the dataset ended.
    """

    dataset_id: str
    kind: str
    sensors: tuple[str, ...]
    link: str | None
    message: str


def _failed_sensors(results_dir: Path | None) -> tuple[str, ...]:
    if results_dir is None:
        return ()
    try:
        record = json.loads((results_dir / "run.json").read_text(encoding="utf-8"))
        sensors = record["sensors"]
    except (OSError, ValueError, KeyError, TypeError):
        return ()
    return tuple(
        sorted(
            sid
            for sid, entry in sensors.items()
            if isinstance(entry, dict) and entry.get("status") not in ("ok", "ok-with-warnings")
        )
    )


def _link(results_dir: Path | None) -> str | None:
    if results_dir is None:
        return None
    report = results_dir / "report.pdf"
    target = report if report.is_file() else results_dir
    return target.resolve().as_uri()


def dataset_alerts(entry: DatasetReport) -> list[Alert]:
    """The alerts of one dataset of tonight's run (none for a skipped or pending one)."""
    name = entry.dataset_id or entry.path.name
    link = _link(entry.results_dir)
    out: list[Alert] = []
    if entry.action == "conflict":
        out.append(Alert(name, "dataset failed", (), link, entry.reason or entry.message))
    elif entry.action == "process":
        if entry.exit_code == 2:
            failed = _failed_sensors(entry.results_dir)
            out.append(Alert(name, "sensors failed", failed, link, entry.message))
        elif entry.exit_code != 0 or entry.status != "done":
            out.append(Alert(name, "dataset failed", (), link, entry.message or entry.status))
        if entry.flagged:
            drifting = tuple(sorted({key.split("/", 1)[0] for key in entry.flagged}))
            out.append(Alert(name, "drift", drifting, link, ", ".join(entry.flagged)))
    return out


def night_alerts(summary: NightlySummary) -> list[Alert]:
    """Every alert of tonight's run, in the order of its datasets."""
    return [alert for entry in summary.datasets for alert in dataset_alerts(entry)]


def notification(summary: NightlySummary) -> tuple[str, str] | None:
    """(title, body) of tonight's notification, or None when nothing needs attention."""
    alerts = night_alerts(summary)
    if not alerts:
        return None
    title = f"microdisp nightly {summary.run_id}: {len(alerts)} alert(s)"
    lines = []
    for alert in alerts:
        sensors = f" [{', '.join(alert.sensors)}]" if alert.sensors else ""
        link = f" report: {alert.link}" if alert.link else ""
        lines.append(f"- {alert.dataset_id}: {alert.kind}{sensors}: {alert.message}{link}")
    lines.append(f"results: {summary.out_dir}")
    return title, "\n".join(lines)


def send_apprise(urls: Sequence[str], title: str, body: str) -> bool:
    """Send one notification to every Apprise URL; True when all were delivered."""
    import apprise

    sender = apprise.Apprise()
    for url in urls:
        if not sender.add(url):
            raise ValueError(f"not an Apprise URL: {url!r}")
    return bool(sender.notify(title=title, body=body))


def check_urls(urls: Sequence[str]) -> str | None:
    """Why one of ``urls`` is not an Apprise URL Apprise can send to, or None."""
    import apprise

    for url in urls:
        if not apprise.Apprise().add(url):
            return f"--notify {url!r} is not an Apprise URL (e.g. mailtos://, json://host/path)"
    return None


def notify_night(
    urls: Sequence[str],
    summary: NightlySummary,
    log: Callable[[str], None],
    send: Callable[[Sequence[str], str, str], bool] = send_apprise,
) -> bool | None:
    """Notify ``urls`` of tonight's alerts; None when there was nothing to say (or no URL),
    else whether every notification was delivered (a failure is logged, not raised)."""
    if not urls:
        return None
    message = notification(summary)
    if message is None:
        return None
    try:
        delivered = send(urls, *message)
    except Exception as exc:  # a notification never fails the night
        log(f"notification not sent: {type(exc).__name__}: {exc}")
        return False
    log(f"notified {len(urls)} URL(s): {message[0]}" if delivered else "notification failed")
    return delivered
