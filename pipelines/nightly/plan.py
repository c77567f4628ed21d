"""Decide what a nightly run does with each dataset folder (pure logic).

Identity of a delivery is its content hash. A ready folder is

- processed when no ``done``/``failed`` record exists for its hash (new, re-delivered with new
  content, or interrupted by a crash), or when ``force`` is set, or when its last record is
  ``failed`` and ``retry_failed`` is set;
- skipped when its hash is already recorded (``done``, or ``failed`` without ``retry_failed``),
  or when the same hash appears earlier in tonight's list (a copy of the same delivery);
- a conflict when two ready folders carry the same dataset id with different content tonight:
  neither is processed, since either could be the right one;
- pending when it is not ready (still being written, incomplete, unparsable manifest).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

from pipelines.nightly.inbox import Candidate
from pipelines.nightly.settings import NightlySettings

Action = Literal["process", "skip", "pending", "conflict"]

RESERVED_NAMES: frozenset[str] = frozenset(
    {
        "registry.sqlite",
        "registry.sqlite-wal",
        "registry.sqlite-shm",
        "nightly.lock",
        ".superseded",
        ".prefect",
    }
)
"""Names in the output folder that belong to the nightly machinery, not to a dataset."""


@dataclass(frozen=True)
class Decision:
    """What to do with one candidate folder and why."""

    candidate: Candidate
    action: Action
    reason: str


def decide(
    candidates: Sequence[Candidate],
    recorded: Mapping[str, str],
    settings: NightlySettings,
) -> list[Decision]:
    """Decide, for each candidate in order, whether tonight's run processes it.

    Parameters
    ----------
    candidates
        Assessed dataset folders, in processing order.
    recorded
        Content hash → status (``done``/``failed``) of its latest finished registry record.
    settings
        ``force`` and ``retry_failed``.

    Returns
    -------
    list of Decision
        One per candidate, same order.
    """
    hashes_by_id: dict[str, set[str]] = defaultdict(set)
    for c in candidates:
        if c.ready and c.dataset_id is not None and c.content_hash is not None:
            hashes_by_id[c.dataset_id].add(c.content_hash)
    decisions: list[Decision] = []
    seen_hashes: set[str] = set()
    for c in candidates:
        if not c.ready or c.dataset_id is None or c.content_hash is None:
            decisions.append(Decision(c, "pending", c.reason or "not ready"))
            continue
        if c.dataset_id in RESERVED_NAMES:
            decisions.append(
                Decision(
                    c, "conflict", f"dataset id {c.dataset_id!r} is reserved in the out folder"
                )
            )
            continue
        if len(hashes_by_id[c.dataset_id]) > 1:
            decisions.append(
                Decision(
                    c,
                    "conflict",
                    f"dataset id {c.dataset_id!r} is delivered "
                    f"{len(hashes_by_id[c.dataset_id])} times tonight with different content",
                )
            )
            continue
        if c.content_hash in seen_hashes:
            decisions.append(Decision(c, "skip", "same content as another folder tonight"))
            continue
        seen_hashes.add(c.content_hash)
        status = recorded.get(c.content_hash)
        if settings.force:
            decisions.append(Decision(c, "process", "forced"))
        elif status is None:
            decisions.append(Decision(c, "process", "new content"))
        elif status == "failed" and settings.retry_failed:
            decisions.append(Decision(c, "process", "retrying a failed run"))
        else:
            decisions.append(Decision(c, "skip", f"already processed ({status})"))
    return decisions
