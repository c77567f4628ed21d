"""``microdisp nightly`` and ``microdisp schedule`` (the CLI layer over pipelines.nightly).

    microdisp nightly  --inbox /data/inbox --out /data/results            # once (cron, systemd)
    microdisp schedule --cron "0 2 * * *" --inbox /data/inbox --out /data/results   # Prefect

:func:`register` adds both sub-parsers. Prefect (``pipelines.flows``) is imported only by
``schedule`` and by ``nightly --prefect``, after the environment is set.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import Any

from pipelines.nightly.settings import CLI_MAX_DATASETS as CLI_MAX_DATASETS
from pipelines.nightly.settings import NightlySettings

__all__ = ["cmd_nightly", "cmd_schedule", "register"]

# The runner (and through it polars) is imported inside the handlers: ``microdisp --help`` and a
# nightly pass with nothing to do stay fast.

PREFECT_SUBDIR = ".prefect"


def _log(line: str) -> None:
    print(f"microdisp nightly: {line}", file=sys.stderr, flush=True)


def _add_common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--inbox", type=Path, required=True, help="folder searched for datasets")
    parser.add_argument("--out", type=Path, required=True, help="output folder (results, registry)")
    parser.add_argument(
        "--settle-seconds",
        type=float,
        default=NightlySettings.settle_seconds,
        metavar="S",
        help="a dataset is ready when no file changed for S seconds [default %(default)s]",
    )
    parser.add_argument(
        "--ready-marker",
        action="store_true",
        help="instead of the settle rule, a dataset is ready when a READY file exists in it",
    )
    parser.add_argument(
        "--median-window",
        type=int,
        default=NightlySettings.median_window,
        metavar="N",
        help="drift reference: median of the last N runs [default %(default)s]",
    )
    parser.add_argument(
        "--drift-k",
        type=float,
        default=NightlySettings.drift_k,
        metavar="K",
        help=(
            "flag a shift beyond K × the pooled repeatability SD, or beyond K × the combined u "
            "of the two results on an axis of O or for t [default %(default)s]"
        ),
    )
    parser.add_argument(
        "--floor-o-um",
        type=float,
        default=NightlySettings.floor_o_um,
        metavar="UM",
        help="smallest threshold for a shift of O, in µm [default %(default)s]",
    )
    parser.add_argument(
        "--floor-t-deg",
        type=float,
        default=NightlySettings.floor_t_deg,
        metavar="DEG",
        help="smallest threshold for a turn of t, in degrees [default %(default)s]",
    )
    parser.add_argument(
        "--process",
        metavar="MODULE:FUNCTION",
        default=None,
        help="alternative per-dataset pipeline (default: pipelines.flows.dataset)",
    )
    parser.add_argument(
        "--max-datasets",
        type=_at_least_one,
        default=CLI_MAX_DATASETS,
        metavar="N",
        help=(
            "process up to N datasets at once (threads of this process; each dataset's drift, "
            "report and registry record still follow tonight's order) [default %(default)s]"
        ),
    )
    parser.add_argument(
        "--notify",
        action="append",
        default=[],
        metavar="URL",
        help=(
            "Apprise URL to notify when a dataset fails, a sensor fails or a sensor drifts "
            "(repeatable; e.g. mailtos://user:pass@host, msteams://..., json://host/path; "
            "docs/operations.md)"
        ),
    )
    parser.add_argument(
        "--runner",
        choices=("threads", "dask"),
        default="threads",
        help=(
            "with Prefect: task runner of every dataset's per-sensor tasks, threads in this "
            "process (default) or one Dask cluster for the whole night (a local one unless "
            "--dask-address; docs/operations.md)"
        ),
    )
    parser.add_argument(
        "--dask-address",
        metavar="tcp://HOST:PORT",
        help="scheduler of an existing Dask cluster for --runner dask (default: a local cluster)",
    )
    parser.add_argument(
        "--dask-workers",
        type=_at_least_one,
        metavar="N",
        help="worker processes of the local Dask cluster (default: the CPU count)",
    )


def _at_least_one(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _runner_problem(args: argparse.Namespace, *, prefect: bool) -> str | None:
    """Why the runner options do not fit together, or None."""
    if args.dask_address and args.runner != "dask":
        return "--dask-address needs --runner dask"
    if args.dask_workers and (args.runner != "dask" or args.dask_address):
        return "--dask-workers is for the local cluster of --runner dask (without --dask-address)"
    if args.runner == "dask" and not prefect:
        return "--runner dask needs --prefect (the per-sensor tasks are Prefect tasks)"
    return None


def register(subparsers: Any) -> None:
    """Register ``nightly`` and ``schedule`` on the ``microdisp`` sub-parsers.

    Parameters
    ----------
    subparsers
        The object returned by ``ArgumentParser.add_subparsers()``.
    """
    nightly = subparsers.add_parser(
        "nightly",
        help="process every new dataset of an inbox once (for cron or a systemd timer)",
        description=(
            "Process every dataset folder of the inbox that is ready and not yet processed "
            "(identified by the content hash of its inputs), keep going past failures, record "
            "everything in <out>/registry.sqlite and write drift.csv and details/history.csv. "
            "Exit 0: all processed datasets ok; 2: a dataset failed, had failed sensors or "
            "conflicted; 1: the run could not start."
        ),
    )
    _add_common(nightly)
    nightly.add_argument("--force", action="store_true", help="reprocess processed datasets too")
    nightly.add_argument(
        "--retry-failed", action="store_true", help="reprocess datasets whose last run failed"
    )
    nightly.add_argument(
        "--prefect",
        action="store_true",
        help="run as the Prefect nightly flow (ephemeral API unless PREFECT_API_URL is set)",
    )
    nightly.set_defaults(handler=cmd_nightly)

    schedule = subparsers.add_parser(
        "schedule",
        help="serve the nightly flow on a Prefect schedule (starts a local server if needed)",
        description=(
            "Serve the nightly flow on a cron or interval schedule until interrupted. Without "
            "PREFECT_API_URL a local 'prefect server start' is run on 127.0.0.1 (PREFECT_HOME "
            "under <out>/.prefect) and stopped on exit."
        ),
    )
    _add_common(schedule)
    when = schedule.add_mutually_exclusive_group(required=True)
    when.add_argument(
        "--cron", help='cron expression, e.g. "0 2 * * *" (in --timezone, default UTC)'
    )
    when.add_argument("--interval", type=float, metavar="SECONDS", help="run every SECONDS")
    schedule.add_argument(
        "--timezone",
        metavar="ZONE",
        help='IANA time zone of --cron, e.g. "Europe/Berlin" (default: UTC)',
    )
    schedule.add_argument("--name", default="microdisp-nightly", help="deployment name")
    schedule.set_defaults(handler=cmd_schedule)


def _settings(args: argparse.Namespace) -> NightlySettings:
    return NightlySettings(
        readiness="marker" if args.ready_marker else "settle",
        settle_seconds=args.settle_seconds,
        force=getattr(args, "force", False),
        retry_failed=getattr(args, "retry_failed", False),
        median_window=args.median_window,
        drift_k=getattr(args, "drift_k", NightlySettings.drift_k),
        floor_o_um=getattr(args, "floor_o_um", NightlySettings.floor_o_um),
        floor_t_deg=getattr(args, "floor_t_deg", NightlySettings.floor_t_deg),
    )


def cmd_nightly(args: argparse.Namespace) -> int:
    """Handler of ``microdisp nightly``; returns the exit code."""
    try:
        settings = _settings(args)
    except ValueError as exc:
        _log(str(exc))
        return 1
    problem = _runner_problem(args, prefect=args.prefect) or _notify_problem(args.notify)
    if problem is not None:
        _log(problem)
        return 1
    if args.prefect:
        return _nightly_prefect(args, settings)
    from pipelines.nightly.runner import NightlyLockedError, load_process, run_nightly
    from pipelines.nightly.verdict import verdict_markdown

    try:
        # an ImportError here is the user's --process module; the product's own are not caught
        process = load_process(args.process) if args.process else None
    except (ImportError, AttributeError, ValueError, TypeError) as exc:
        _log(f"cannot run: --process {args.process}: {type(exc).__name__}: {exc}")
        return 1
    try:
        summary = run_nightly(
            args.inbox,
            args.out,
            settings=settings,
            process=process,
            log=_log,
            max_datasets=args.max_datasets,
        )
    except (NightlyLockedError, FileNotFoundError, ValueError) as exc:
        _log(f"cannot run: {exc}")
        return 1
    print(verdict_markdown(summary), end="")
    if args.notify:
        from pipelines.nightly.notify import notify_night

        notify_night(args.notify, summary, _log)
    return summary.exit_code


def _notify_problem(urls: list[str]) -> str | None:
    """Why a ``--notify`` URL cannot be used (checked before the night starts), or None."""
    if not urls:
        return None
    from pipelines.nightly.notify import check_urls

    return check_urls(urls)


def _nightly_prefect(args: argparse.Namespace, settings: NightlySettings) -> int:
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    os.environ.setdefault("DO_NOT_TRACK", "1")
    parameters: dict[str, Any] = {
        "inbox": str(args.inbox),
        "out": str(args.out),
        "force": settings.force,
        "retry_failed": settings.retry_failed,
        "readiness": settings.readiness,
        "settle_seconds": settings.settle_seconds,
        "median_window": settings.median_window,
        "drift_k": settings.drift_k,
        "floor_o_um": settings.floor_o_um,
        "floor_t_deg": settings.floor_t_deg,
        "process": args.process,
        "max_datasets": args.max_datasets,
        "runner": args.runner,
        "dask_address": args.dask_address,
        "dask_workers": args.dask_workers,
        "notify": list(args.notify),
    }
    if args.runner == "dask":
        from pipelines.cli.common import PREFECT_DEFAULTS

        for key, value in PREFECT_DEFAULTS.items():
            os.environ.setdefault(key, value)
    state = _nightly_flow_with_api(parameters)
    if state is None:
        return 1
    data: Any = state.result(raise_on_failure=False)
    if isinstance(data, dict) and "verdict_markdown" in data:
        print(data["verdict_markdown"], end="")
    if state.is_completed():
        return 0
    message = state.message or ""
    _log(f"Prefect nightly flow ended {state.type.value}: {message}")
    return 2 if "needs attention" in message else 1


def _nightly_flow_with_api(parameters: dict[str, Any]) -> Any | None:
    """The nightly flow's final state, on a Prefect API; None when no API could be started.

    As ``microdisp run``: without a named API (``PREFECT_API_URL``, or the settings in force) a
    temporary API server is started first, so that it boots while this process imports prefect
    and the pipeline (each takes seconds), and it dies with this process, even on SIGKILL
    (pipelines.flows.api_server). It is named in the settings in force: Dask workers get it from
    the context shipped with each task (in Prefect's ephemeral mode each would start its own).
    """
    from pipelines.flows.api_server import temporary_api_server

    named = _named_prefect_api()
    if not named:
        _log("starting Prefect...")
    with contextlib.nullcontext(None) if named else temporary_api_server() as server:
        from prefect.settings import PREFECT_API_URL, temporary_settings

        from pipelines.flows.dataset import drain_prefect, warm_up
        from pipelines.flows.nightly import nightly_flow

        if server is not None:
            warm_up()  # while the server boots
            try:
                server.wait()
            except RuntimeError as exc:
                _log(f"cannot run: {exc}")
                return None
        api = {PREFECT_API_URL: server.api_url} if server is not None else {}
        try:
            with temporary_settings(updates=api):
                return nightly_flow(**parameters, return_state=True)
        finally:
            if server is not None:
                drain_prefect()  # the queued logs, while the temporary server still listens


def _named_prefect_api() -> bool:
    """Whether a Prefect API is named: configured as Prefect reads it (environment, .env, TOML
    files, the active profile: :func:`pipelines.flows.api_server.configured_api_url`), or in the
    settings in force when prefect is already imported (an embedding program,
    prefect_test_harness)."""
    from pipelines.flows.api_server import configured_api_url

    if configured_api_url():
        return True
    settings = sys.modules.get("prefect.settings")
    return settings is not None and bool(settings.PREFECT_API_URL.value())


def _timezone_problem(zone: str | None) -> str | None:
    """Why ``--timezone`` is not an IANA time zone, or None (checked before a server starts)."""
    if zone is None:
        return None
    from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

    try:
        ZoneInfo(zone)
    except (ZoneInfoNotFoundError, ValueError):
        return (
            f"--timezone: unknown time zone {zone!r}: expected an IANA name such as 'Europe/Berlin'"
        )
    return None


def _raise_on_sigterm(signum: int, frame: FrameType | None) -> None:
    raise SystemExit(128 + signum)


def cmd_schedule(args: argparse.Namespace) -> int:
    """Handler of ``microdisp schedule``: serve the nightly flow until interrupted."""
    from pipelines.nightly.server import local_prefect_server

    try:
        _settings(args)  # check the values before starting anything
    except ValueError as exc:
        _log(str(exc))
        return 1
    problem = _runner_problem(args, prefect=True)
    if problem is not None:
        _log(problem)
        return 1
    problem = _timezone_problem(args.timezone) or _notify_problem(args.notify)
    if problem is not None:
        _log(problem)
        return 1
    out = Path(args.out).resolve()
    home = out / PREFECT_SUBDIR
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    os.environ.setdefault("DO_NOT_TRACK", "1")
    # a SIGTERM before Prefect installs its own handler must still stop our server
    previous = signal.signal(signal.SIGTERM, _raise_on_sigterm)
    try:
        with contextlib.ExitStack() as stack:
            if not os.environ.get("PREFECT_API_URL"):
                os.environ.setdefault("PREFECT_HOME", str(home))
                api_url = stack.enter_context(local_prefect_server(home))
                os.environ["PREFECT_API_URL"] = api_url
                _log(f"PREFECT_API_URL was not set: using the local server at {api_url}")
            else:
                _log(f"using the Prefect server at {os.environ['PREFECT_API_URL']}")
            from pipelines.flows.nightly import serve_nightly  # after PREFECT_API_URL is set

            zone = args.timezone or "UTC"
            schedule = f"cron {args.cron!r} {zone}" if args.cron else f"every {args.interval:g} s"
            _log(f"serving deployment {args.name!r} ({schedule}) on inbox {args.inbox}")
            serve_nightly(
                inbox=args.inbox,
                out=out,
                cron=args.cron,
                interval_s=args.interval,
                timezone=args.timezone,
                name=args.name,
                parameters={
                    "readiness": "marker" if args.ready_marker else "settle",
                    "settle_seconds": args.settle_seconds,
                    "median_window": args.median_window,
                    "drift_k": args.drift_k,
                    "floor_o_um": args.floor_o_um,
                    "floor_t_deg": args.floor_t_deg,
                    "process": args.process,
                    "max_datasets": args.max_datasets,
                    "runner": args.runner,
                    "dask_address": args.dask_address,
                    "dask_workers": args.dask_workers,
                    "notify": list(args.notify),
                },
            )
    except RuntimeError as exc:
        _log(f"cannot serve: {exc}")
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
    _log("schedule stopped")
    return 0
