"""The verdict of a nightly run as Markdown (for the Prefect artifact and the log)."""

from __future__ import annotations

from pipelines.nightly.runner import NightlySummary

_VERDICTS = {0: "OK", 2: "ATTENTION"}


def verdict_markdown(summary: NightlySummary) -> str:
    """Markdown summary of a nightly run: verdict, one table row per dataset, report paths.

    Parameters
    ----------
    summary
        The outcome of :func:`pipelines.nightly.runner.run_nightly`.

    Returns
    -------
    str
        Markdown, not indented (Prefect renders indented Markdown as code).
    """
    processed = summary.by_action("process")
    flagged = [d for d in processed if d.flagged]
    counts = ", ".join(
        f"{len(summary.by_action(a))} {label}"
        for a, label in (
            ("process", "processed"),
            ("skip", "already done"),
            ("pending", "not ready"),
            ("conflict", "in conflict"),
        )
    )
    lines = [
        f"# microdisp nightly {summary.run_id}: {_VERDICTS.get(summary.exit_code, 'FAILED')}",
        "",
        f"Exit code {summary.exit_code}; {counts}; "
        f"{len(flagged)} dataset(s) with drift beyond threshold.",
        f"Started {summary.started_at}, finished {summary.finished_at} (UTC). "
        f"Output folder: `{summary.out_dir}`.",
    ]
    if summary.interrupted:
        lines.append(f"Retried after an interrupted run: {', '.join(summary.interrupted)}.")
    lines += [
        "",
        "| dataset | action | status | exit | drift flags | report | note |",
        "|---|---|---|---|---|---|---|",
    ]
    for d in summary.datasets:
        report = ""
        if d.results_dir is not None:
            report = f"`{d.results_dir / 'report.html'}`"
        note = (d.message or d.reason).replace("|", "/").replace("\n", " ")
        lines.append(
            f"| {d.dataset_id or d.path.name} | {d.action} | {d.status or '-'} | "
            f"{'-' if d.exit_code is None else d.exit_code} | "
            f"{', '.join(d.flagged) or '-'} | {report or '-'} | {note or '-'} |"
        )
    if not summary.datasets:
        lines.append("| (no dataset folder in the inbox) | - | - | - | - | - | - |")
    return "\n".join(lines) + "\n"
