"""The acquisition journal: append-only JSON lines that make ``microdisp acquire`` resumable.

``<dataset>/acquisition/journal.jsonl``, one JSON object per line, written and fsync'ed before
the next pose starts:

- ``{"event": "start", "plan_sha256": …, "controller": "*IDN? answer", "time": …}`` per session;
- ``{"event": "pose", "sensor_id", "repeat", "sample", "commanded": [α β γ l m n],
  "measured": [α β γ l m n] (POS?), "delta_mm", "time"}`` per measured pose;
- ``{"event": "stop", "reason": …, "time": …}`` when a session ends (``done``, ``SIGTERM``,
  ``SIGINT`` or the error's message).

A pose is journaled once its reading is in hand; a resumed session skips every journaled key
(sensor_id, repeat, sample), so a pose is never measured twice, and one measured but not yet
journaled when the process died is measured again, so none is lost. A torn last line (the
process killed mid-write) is cut off when the journal is opened.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from pipelines.acquisition.hexapod import AcquisitionError

JOURNAL_DIR = "acquisition"
JOURNAL_FILE = "journal.jsonl"

Key = tuple[str, int, int]


def now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


@dataclass
class Journal:
    """An open journal: its records so far, and :meth:`append` for new ones."""

    path: Path
    records: list[dict[str, Any]] = field(default_factory=list)

    @classmethod
    def open(cls, path: Path) -> Journal:
        """Read the journal at ``path`` (cutting a torn last line), or start an empty one."""
        path.parent.mkdir(parents=True, exist_ok=True)
        records: list[dict[str, Any]] = []
        if path.is_file():
            data = path.read_bytes()
            good = data.rfind(b"\n") + 1  # everything after the last LF is a torn write
            for number, line in enumerate(data[:good].splitlines(), start=1):
                try:
                    records.append(json.loads(line))
                except json.JSONDecodeError as error:
                    raise AcquisitionError(
                        f"{path}: line {number} is not JSON ({error}); the journal is damaged"
                    ) from error
            if good < len(data):
                with path.open("r+b") as handle:
                    handle.truncate(good)
        return cls(path, records)

    def append(self, record: dict[str, Any]) -> None:
        line = json.dumps(record, separators=(",", ":"), allow_nan=False) + "\n"
        with self.path.open("a", encoding="utf-8") as handle:
            handle.write(line)
            handle.flush()
            os.fsync(handle.fileno())
        self.records.append(record)

    def poses(self) -> list[dict[str, Any]]:
        return [r for r in self.records if r.get("event") == "pose"]

    def done(self) -> set[Key]:
        return {(str(r["sensor_id"]), int(r["repeat"]), int(r["sample"])) for r in self.poses()}

    def plan_sha256(self) -> str | None:
        for record in self.records:
            if record.get("event") == "start":
                return str(record["plan_sha256"])
        return None
