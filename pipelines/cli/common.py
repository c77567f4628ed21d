"""Helpers shared by the commands: logging set-up, progress display, outcome printing.

Standard library only at module level (``microdisp --help`` must not import the pipeline).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

PREFECT_DEFAULTS = {
    # The ephemeral (server-less) API takes 6–12 s to start on a 2-core machine.
    "PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS": "90",
    "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    "DO_NOT_TRACK": "1",
    "PREFECT_LOGGING_LEVEL": "WARNING",
    # The ephemeral server logs tracebacks when its event services are cancelled at exit; they
    # concern Prefect's own bookkeeping, never microdisp's results.
    "PREFECT_LOGGING_SERVER_LEVEL": "CRITICAL",
}


#: How long ``run`` waits for a Prefect API at PREFECT_API_URL to answer before refusing [s].
PREFECT_PROBE_TIMEOUT_S = 3.0


EXIT_CODES_TEXT = (
    "Exit codes: 0 every sensor succeeded; 2 some sensors (or the monitoring) failed, the others "
    "are written and run.json says why; 1 nothing could be done: an unreadable dataset, an "
    "unusable --out, an unreachable Prefect API, or a usage error (a bad option or value)."
)


class UsageParser(argparse.ArgumentParser):
    """argparse with usage errors as one line and exit 1 (argparse's 2 means "some sensors
    failed" here)."""

    def error(self, message: str) -> NoReturn:
        self.exit(1, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def fail(message: str) -> int:
    """Print one line ``microdisp: <message>`` to stderr; return exit code 1."""
    print(f"microdisp: {message}", file=sys.stderr)
    return 1


def _by_rule[V](
    text: str, convert: Callable[[str], V], problem_of: Callable[[object], str | None]
) -> V:
    """Convert a CLI value and check it with the manifest's own rule (one message for both)."""
    try:
        value: object = convert(text)
    except ValueError:
        value = text
    problem = problem_of(value)
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return convert(text)


def bins_arg(text: str) -> int:
    """``--bins``: a whole number from 1 to MAX_BINS (the manifest's rule)."""
    from pipelines.settings import bins_problem

    return _by_rule(text, int, bins_problem)


def epsilon_arg(text: str) -> float:
    """``--epsilon-mm``: a finite number ≥ 0 [mm] (the manifest's rule)."""
    from pipelines.settings import epsilon_problem

    return _by_rule(text, float, epsilon_problem)


def positive_um_arg(text: str) -> float:
    """A length in µm that must be finite and > 0 (``--tolerance-um``)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number > 0 [µm], got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a number > 0 [µm], got {text!r}")
    return value


def out_dir_problem(out: Path) -> str | None:
    """Why ``--out`` cannot hold results, checked before any work: not a folder, or not writable."""
    if out.exists() and not out.is_dir():
        return f"--out {out} exists and is not a folder"
    existing = out
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        return f"--out {out}: {existing} is not a folder"
    if not os.access(existing, os.W_OK | os.X_OK):
        reason = "read-only file system" if _read_only(existing) else "permission denied"
        return f"--out {out} is not writable ({existing}: {reason})"
    return None


def _read_only(folder: Path) -> bool:
    """Whether ``folder`` is on a file system mounted read-only (EROFS refuses root too)."""
    try:
        return bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
    except (AttributeError, OSError):  # no statvfs (Windows), or the folder went away
        return False


def prefect_api_problem(url: str, timeout_s: float = PREFECT_PROBE_TIMEOUT_S) -> str | None:
    """Why the Prefect API at ``url`` cannot be used, or None: a quick GET of its /health.

    Any HTTP answer means a server listens; a refused connection, an unknown host or a timeout
    means it does not.
    """
    import urllib.error
    import urllib.request

    probe = url.rstrip("/") + "/health"
    try:
        with urllib.request.urlopen(probe, timeout=timeout_s):  # the user's own URL
            return None
    except urllib.error.HTTPError:
        return None  # it answered
    except (urllib.error.URLError, OSError, ValueError) as exc:
        reason = getattr(exc, "reason", exc)
        return (
            f"Prefect API at {url} is not reachable: {reason}; "
            "unset PREFECT_API_URL or use --no-prefect"
        )


def dataset_dir_problem(folder: Path) -> str | None:
    """Why ``folder`` cannot be a dataset folder (missing, not a folder, no dataset.toml), or None.

    The run says the same later; checked first where a Prefect server would be started for
    nothing.
    """
    folder = Path(folder)
    if not folder.exists():
        return f"dataset folder not found: {folder}"
    if not folder.is_dir():
        return f"not a dataset folder (a file): {folder}"
    if not (folder / "dataset.toml").is_file():
        return f"not a dataset folder: {folder / 'dataset.toml'} not found"
    return None


def setup_logging(verbose: bool) -> None:
    """Log records of the ``microdisp`` logger to stderr (rich on a terminal)."""
    level = logging.DEBUG if verbose else logging.INFO
    if sys.stderr.isatty():
        from rich.logging import RichHandler

        handler: logging.Handler = RichHandler(show_path=False, show_time=False)
    else:
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    root = logging.getLogger("microdisp")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False


def renderer(tolerance_um: float | None) -> Callable[[Path], Any]:
    """A report renderer for ``run_dataset(render=...)`` (imports the reporting on first use)."""

    def render(results_dir: Path) -> Any:
        from pipelines.reporting import render_report

        return render_report(results_dir, tolerance_um=tolerance_um)

    return render


def print_outcome(outcome: Any) -> None:
    """The run's summary: each sensor's status with its key figures, or its failure's reason.

    Figures are the weighted method's (METHODS[0]) mean over repeats, in the result frame (WCS when
    registered, else CPCS): O [mm], t [-], the RMS point-to-plane residual [µm].
    """
    out = sys.stdout
    if outcome.results_dir is None:
        print(f"microdisp: nothing could be done: {outcome.message}", file=sys.stderr)
        return
    print(f"{outcome.dataset_id}: {outcome.message}", file=out)
    figures, reasons = _summary_facts(Path(outcome.results_dir))
    notes = getattr(outcome, "sensor_notes", {}) or {}
    for sensor_id, status in outcome.sensor_status.items():
        name = _printable(sensor_id)
        calibrated = status in ("ok", "ok-with-warnings")
        if calibrated and sensor_id in figures:
            print(f"  {name:<12} {status:<7} {figures[sensor_id]}", file=out)
        elif calibrated:
            print(f"  {name:<12} {status}", file=out)
        else:
            reason = reasons.get(sensor_id, "")
            print(f"  {name:<12} {status:<7} {reason}".rstrip(), file=out)
    for sensor_id, note in notes.items():  # verdicts (ISO 14253-1) and warnings, after the table
        if outcome.sensor_status.get(sensor_id) in ("ok", "ok-with-warnings"):
            print(f"  {_printable(sensor_id):<12} {note}", file=out)
    print(f"results: {outcome.results_dir}", file=out)


def _printable(sensor_id: str) -> str:
    """A sensor id as a terminal may show it: quoted and escaped unless it is plain text."""
    plain = sensor_id.isascii() and sensor_id.isprintable() and sensor_id == sensor_id.strip()
    return sensor_id if plain and sensor_id else repr(sensor_id)


def _summary_facts(folder: Path) -> tuple[dict[str, str], dict[str, str]]:
    """Per sensor: the figures line (ok sensors) and the failure reason (failed sensors)."""
    import json

    import polars as pl

    reasons: dict[str, str] = {}
    try:
        run = json.loads((folder / "run.json").read_text(encoding="utf-8"))
        reasons = {sid: str(s.get("message", "")) for sid, s in run.get("sensors", {}).items()}
    except (OSError, ValueError):
        pass
    figures: dict[str, str] = {}
    try:
        from pipelines.iotools import read_table

        table = read_table(folder / "calibration.csv")
    except Exception:  # the summary never fails a run that wrote its results
        return figures, reasons
    if table.is_empty():
        return figures, reasons
    frame = "wcs" if (table["frame"] == "wcs").any() else "cpcs"
    mean = (
        table.filter((pl.col("method") == "weighted") & (pl.col("frame") == frame))
        .group_by("sensor_id", maintain_order=True)
        .agg(pl.col("o_x_mm", "o_y_mm", "o_z_mm", "t_x", "t_y", "t_z", "residual_rms_um").mean())
    )
    for row in mean.iter_rows(named=True):
        t = [row["t_x"], row["t_y"], row["t_z"]]
        norm = math.sqrt(sum(v * v for v in t)) or 1.0
        figures[row["sensor_id"]] = (
            f"{frame.upper()} O = ({row['o_x_mm']:.4f}, {row['o_y_mm']:.4f}, "
            f"{row['o_z_mm']:.4f}) mm"
            f"  t = ({t[0] / norm:.5f}, {t[1] / norm:.5f}, {t[2] / norm:.5f})"
            f"  RMS {row['residual_rms_um']:.2f} µm"
        )
    return figures, reasons


class progress_display:
    """Rich progress bars on a terminal, plain log lines otherwise."""

    def __enter__(self) -> Any:
        from pipelines.run import LogProgress

        if not sys.stderr.isatty():
            self.bars = None
            return LogProgress()
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

        self.bars = Progress(
            "[progress.description]{task.description}",
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            transient=False,
        )
        self.bars.start()
        return _RichProgress(self.bars)

    def __exit__(self, *exc: object) -> None:
        if self.bars is not None:
            self.bars.stop()


class _RichProgress:
    def __init__(self, bars: Any) -> None:
        self.bars = bars
        self.tasks: dict[str, Any] = {}

    def start(self, stage: str, total: int) -> None:
        self.tasks[stage] = self.bars.add_task(stage, total=max(total, 1))

    def advance(self, stage: str) -> None:
        self.bars.advance(self.tasks[stage])

    def finish(self, stage: str) -> None:
        task = self.tasks[stage]
        self.bars.update(task, completed=self.bars.tasks[task].total)
