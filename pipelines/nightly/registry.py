"""The run registry: an embedded SQLite database in WAL mode, ``<out>/registry.sqlite``.

The results folders stay the system of record; the registry indexes them so that a nightly run
knows what it has already done and where each sensor's history lies. Every state change is its
own transaction: a dataset is recorded ``running`` before it is processed and ``done`` /
``failed`` (with its sensors) after, so a crash leaves the finished datasets recorded and the
interrupted one ``running``, which the next run marks ``interrupted`` and retries.

Tables (units in the column names):

- ``runs``: run_id, started_at, finished_at, status (running/done/interrupted),
  software_version, settings_json, inbox, summary_json.
- ``datasets``: row_id, run_id, dataset_id, content_hash, path, status
  (running/done/failed/interrupted), exit_code, results_dir, message, started_at, finished_at.
- ``sensors``: dataset_row, run_id, dataset_id, content_hash, sensor_id, method, frame,
  o_x_mm, o_y_mm, o_z_mm, t_x, t_y, t_z, n_repeats, residual_rms_um, sd_o_x_um, sd_o_y_um,
  sd_o_z_um, sd_t_deg, accuracy_rms_um, accuracy_min_um, accuracy_max_um, status, message,
  u_o_x_um, u_o_y_um, u_o_z_um, u_t_deg (u of the mean over repeats, schema 2; NULL in rows
  recorded before). A failed sensor has one row with NULL method, frame and parameters.

Schema 2 added the u columns; a schema-1 registry is migrated in place (ALTER TABLE ADD COLUMN).
"""

from __future__ import annotations

import json
import math
import sqlite3
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

REGISTRY_NAME = "registry.sqlite"
SCHEMA_VERSION = 2
BUSY_TIMEOUT_S = 30.0

DatasetStatus = Literal["running", "done", "failed", "interrupted"]

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    run_id           TEXT PRIMARY KEY,
    started_at       TEXT NOT NULL,
    finished_at      TEXT,
    status           TEXT NOT NULL CHECK (status IN ('running', 'done', 'interrupted')),
    software_version TEXT NOT NULL,
    settings_json    TEXT NOT NULL,
    inbox            TEXT NOT NULL,
    summary_json     TEXT
);
CREATE TABLE IF NOT EXISTS datasets (
    row_id       INTEGER PRIMARY KEY AUTOINCREMENT,
    run_id       TEXT NOT NULL REFERENCES runs(run_id),
    dataset_id   TEXT NOT NULL,
    content_hash TEXT NOT NULL,
    path         TEXT NOT NULL,
    status       TEXT NOT NULL
                 CHECK (status IN ('running', 'done', 'failed', 'interrupted')),
    exit_code    INTEGER,
    results_dir  TEXT,
    message      TEXT NOT NULL DEFAULT '',
    started_at   TEXT NOT NULL,
    finished_at  TEXT
);
CREATE INDEX IF NOT EXISTS datasets_by_hash ON datasets(content_hash, status);
CREATE INDEX IF NOT EXISTS datasets_by_id ON datasets(dataset_id);
CREATE TABLE IF NOT EXISTS sensors (
    dataset_row      INTEGER NOT NULL REFERENCES datasets(row_id),
    run_id           TEXT NOT NULL REFERENCES runs(run_id),
    dataset_id       TEXT NOT NULL,
    content_hash     TEXT NOT NULL,
    sensor_id        TEXT NOT NULL,
    method           TEXT,
    frame            TEXT,
    o_x_mm REAL, o_y_mm REAL, o_z_mm REAL,
    t_x REAL, t_y REAL, t_z REAL,
    n_repeats        INTEGER,
    residual_rms_um  REAL,
    sd_o_x_um REAL, sd_o_y_um REAL, sd_o_z_um REAL, sd_t_deg REAL,
    accuracy_rms_um REAL, accuracy_min_um REAL, accuracy_max_um REAL,
    status           TEXT NOT NULL CHECK (status IN ('ok', 'failed')),
    message          TEXT NOT NULL DEFAULT '',
    u_o_x_um REAL, u_o_y_um REAL, u_o_z_um REAL, u_t_deg REAL,
    UNIQUE (dataset_row, sensor_id, method, frame)
);
CREATE INDEX IF NOT EXISTS sensors_by_key ON sensors(sensor_id, method, frame);
"""

SENSOR_COLUMNS: tuple[str, ...] = (
    "sensor_id",
    "method",
    "frame",
    "o_x_mm",
    "o_y_mm",
    "o_z_mm",
    "t_x",
    "t_y",
    "t_z",
    "n_repeats",
    "residual_rms_um",
    "sd_o_x_um",
    "sd_o_y_um",
    "sd_o_z_um",
    "sd_t_deg",
    "accuracy_rms_um",
    "accuracy_min_um",
    "accuracy_max_um",
    "status",
    "message",
    "u_o_x_um",
    "u_o_y_um",
    "u_o_z_um",
    "u_t_deg",
)
#: Columns schema 2 added to ``sensors`` (NULL in rows recorded by schema 1).
U_COLUMNS: tuple[str, ...] = ("u_o_x_um", "u_o_y_um", "u_o_z_um", "u_t_deg")


@dataclass(frozen=True)
class SensorRecord:
    """One sensor × method × frame of one processed dataset (means over repeats).

    Attributes follow the ``sensors`` table; lengths [mm], SDs and errors [µm], angles [deg].
    ``method``/``frame`` and the numbers are None for a failed sensor.
    """

    sensor_id: str
    method: str | None
    frame: str | None
    o_x_mm: float | None = None
    o_y_mm: float | None = None
    o_z_mm: float | None = None
    t_x: float | None = None
    t_y: float | None = None
    t_z: float | None = None
    n_repeats: int | None = None
    residual_rms_um: float | None = None
    sd_o_x_um: float | None = None
    sd_o_y_um: float | None = None
    sd_o_z_um: float | None = None
    sd_t_deg: float | None = None
    accuracy_rms_um: float | None = None
    accuracy_min_um: float | None = None
    accuracy_max_um: float | None = None
    status: Literal["ok", "failed"] = "ok"
    message: str = ""
    u_o_x_um: float | None = None
    u_o_y_um: float | None = None
    u_o_z_um: float | None = None
    u_t_deg: float | None = None

    def values(self) -> tuple[Any, ...]:
        """Values in :data:`SENSOR_COLUMNS` order, NaN stored as NULL."""
        out: list[Any] = []
        for name in SENSOR_COLUMNS:
            value = getattr(self, name)
            out.append(None if isinstance(value, float) and math.isnan(value) else value)
        return tuple(out)


@dataclass(frozen=True)
class DatasetRow:
    """One row of the ``datasets`` table."""

    row_id: int
    run_id: str
    dataset_id: str
    content_hash: str
    path: str
    status: DatasetStatus
    exit_code: int | None
    results_dir: str | None
    message: str
    started_at: str
    finished_at: str | None


@dataclass(frozen=True)
class HistoryRecord:
    """An earlier run's parameters of one sensor, method and frame (one per dataset id)."""

    run_id: str
    dataset_id: str
    finished_at: str
    sensor: SensorRecord


class RegistryError(sqlite3.DatabaseError):
    """A registry that cannot be used (a foreign or broken file, a full disk), with its path."""

    def __init__(self, path: Path, reason: str) -> None:
        super().__init__(reason)
        self.path = path


#: The tables of a microdisp registry: a file with any other table is foreign and never touched
#: (a schema-1 registry may hold only some of them; it is migrated).
REGISTRY_TABLES = frozenset({"runs", "datasets", "sensors"})


def foreign_problem(connection: sqlite3.Connection) -> str | None:
    """Why an SQLite file is not a microdisp registry (read only: nothing is changed), or None
    for a registry or an empty database."""
    names = {
        str(row[0])
        for row in connection.execute("SELECT name FROM sqlite_master WHERE type = 'table'")
        if not str(row[0]).startswith("sqlite_")  # SQLite's own (sqlite_sequence, …)
    }
    if names - REGISTRY_TABLES:  # an earlier schema may lack some of ours, never add others
        return (
            f"not a microdisp run registry (it holds the tables {', '.join(sorted(names))}); "
            "it was left unchanged: move it away or give another --out"
        )
    return None


class Registry:
    """Connection to ``<out>/registry.sqlite``; use :meth:`open` as a context manager."""

    def __init__(self, connection: sqlite3.Connection, path: Path) -> None:
        self._db = connection
        self.path = path

    @classmethod
    @contextmanager
    def open(cls, out_dir: Path) -> Iterator[Registry]:
        """Open (creating if needed) the registry of ``out_dir`` in WAL mode.

        Parameters
        ----------
        out_dir
            The nightly output folder; created if absent.
        """
        out_dir.mkdir(parents=True, exist_ok=True)
        path = out_dir / REGISTRY_NAME
        try:
            connection = sqlite3.connect(path, timeout=BUSY_TIMEOUT_S, isolation_level=None)
        except sqlite3.Error as error:
            raise RegistryError(path, str(error)) from error
        try:
            connection.row_factory = sqlite3.Row
            try:
                problem = foreign_problem(connection)  # before the journal mode is touched
            except sqlite3.DatabaseError as error:  # not an SQLite file at all
                raise RegistryError(path, f"{error}; it was left unchanged") from error
            if problem is not None:
                raise RegistryError(path, problem)
            mode = connection.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            if str(mode).lower() != "wal":
                raise RuntimeError(f"{path}: SQLite refused WAL mode (journal_mode={mode})")
            connection.execute("PRAGMA synchronous=FULL")
            connection.execute("PRAGMA foreign_keys=ON")
            registry = cls(connection, path)
            registry._migrate()
            yield registry
        except RegistryError:
            raise
        except sqlite3.Error as error:  # a full disk, a broken file: named by its path
            raise RegistryError(path, str(error)) from error
        finally:
            connection.close()

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield self._db
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        self._db.execute("COMMIT")

    def _migrate(self) -> None:
        version = int(self._db.execute("PRAGMA user_version").fetchone()[0])
        if version > SCHEMA_VERSION:
            raise RuntimeError(
                f"{self.path}: registry schema {version} is newer than this software's "
                f"{SCHEMA_VERSION}"
            )
        if version < SCHEMA_VERSION:
            with self._transaction() as db:
                for statement in _SCHEMA.split(";"):
                    if statement.strip():
                        db.execute(statement)
                present = {str(r[1]) for r in db.execute("PRAGMA table_info(sensors)")}
                for column in U_COLUMNS:  # schema 1 → 2: the u of the mean over repeats
                    if column not in present:
                        db.execute(f"ALTER TABLE sensors ADD COLUMN {column} REAL")
                db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")

    # -- runs -----------------------------------------------------------------------------
    def begin_run(
        self,
        run_id: str,
        *,
        started_at: str,
        software_version: str,
        settings: dict[str, Any],
        inbox: str,
    ) -> None:
        """Record a nightly run as ``running``."""
        with self._transaction() as db:
            db.execute(
                "INSERT INTO runs (run_id, started_at, status, software_version, settings_json,"
                " inbox) VALUES (?, ?, 'running', ?, ?, ?)",
                (run_id, started_at, software_version, json.dumps(settings), inbox),
            )

    def finish_run(self, run_id: str, *, finished_at: str, summary: dict[str, Any]) -> None:
        """Record a nightly run as ``done`` with its summary."""
        with self._transaction() as db:
            db.execute(
                "UPDATE runs SET status = 'done', finished_at = ?, summary_json = ?"
                " WHERE run_id = ?",
                (finished_at, json.dumps(summary), run_id),
            )

    def mark_interrupted(self, *, current_run_id: str, at: str) -> list[DatasetRow]:
        """Mark runs and datasets left ``running`` by an earlier, crashed run as ``interrupted``.

        Only call this while holding the nightly lock (no other run is alive).

        Returns
        -------
        list of DatasetRow
            The datasets that were interrupted (as they were, status ``running``).
        """
        with self._transaction() as db:
            rows = [
                _dataset_row(r)
                for r in db.execute(
                    "SELECT * FROM datasets WHERE status = 'running' AND run_id != ?"
                    " ORDER BY row_id",
                    (current_run_id,),
                )
            ]
            db.execute(
                "UPDATE datasets SET status = 'interrupted', finished_at = ?,"
                " message = 'interrupted: the run processing it stopped before it finished'"
                " WHERE status = 'running' AND run_id != ?",
                (at, current_run_id),
            )
            db.execute(
                "UPDATE runs SET status = 'interrupted' WHERE status = 'running' AND run_id != ?",
                (current_run_id,),
            )
        return rows

    # -- datasets ---------------------------------------------------------------------------
    def outcomes_by_hash(self) -> dict[str, DatasetStatus]:
        """Content hash → status of its latest finished record (``done`` or ``failed``)."""
        result: dict[str, DatasetStatus] = {}
        for row in self._db.execute(
            "SELECT content_hash, status FROM datasets WHERE status IN ('done', 'failed')"
            " ORDER BY row_id"
        ):
            result[str(row["content_hash"])] = row["status"]
        return result

    def start_dataset(
        self, run_id: str, *, dataset_id: str, content_hash: str, path: str, started_at: str
    ) -> int:
        """Record a dataset as ``running`` (own transaction); return its row id."""
        with self._transaction() as db:
            cursor = db.execute(
                "INSERT INTO datasets (run_id, dataset_id, content_hash, path, status,"
                " started_at) VALUES (?, ?, ?, ?, 'running', ?)",
                (run_id, dataset_id, content_hash, path, started_at),
            )
            row_id = cursor.lastrowid
        if row_id is None:  # pragma: no cover - sqlite always sets it after INSERT
            raise RuntimeError("SQLite returned no row id")
        return row_id

    def finish_dataset(
        self,
        row_id: int,
        *,
        status: DatasetStatus,
        exit_code: int | None,
        results_dir: str | None,
        message: str,
        finished_at: str,
        sensors: Sequence[SensorRecord] = (),
    ) -> None:
        """Record a dataset's final status and its sensors in one transaction."""
        with self._transaction() as db:
            row = db.execute(
                "SELECT run_id, dataset_id, content_hash FROM datasets WHERE row_id = ?",
                (row_id,),
            ).fetchone()
            if row is None:
                raise KeyError(f"no dataset row {row_id} in {self.path}")
            db.execute(
                "UPDATE datasets SET status = ?, exit_code = ?, results_dir = ?, message = ?,"
                " finished_at = ? WHERE row_id = ?",
                (status, exit_code, results_dir, message, finished_at, row_id),
            )
            db.execute("DELETE FROM sensors WHERE dataset_row = ?", (row_id,))
            columns = ", ".join(SENSOR_COLUMNS)
            marks = ", ".join("?" for _ in SENSOR_COLUMNS)
            db.executemany(
                f"INSERT INTO sensors (dataset_row, run_id, dataset_id, content_hash, {columns})"
                f" VALUES (?, ?, ?, ?, {marks})",
                [
                    (row_id, row["run_id"], row["dataset_id"], row["content_hash"], *s.values())
                    for s in sensors
                ],
            )

    def move_results(self, old_results_dir: str, new_results_dir: str) -> int:
        """Point earlier rows whose results folder was moved (superseded) at its new place."""
        with self._transaction() as db:
            cursor = db.execute(
                "UPDATE datasets SET results_dir = ? WHERE results_dir = ?",
                (new_results_dir, old_results_dir),
            )
        return cursor.rowcount

    def datasets(self) -> list[DatasetRow]:
        """Every dataset row, oldest first."""
        return [_dataset_row(r) for r in self._db.execute("SELECT * FROM datasets ORDER BY row_id")]

    def sensors(self, dataset_row: int | None = None) -> list[SensorRecord]:
        """Sensor rows of one dataset row (or all), in insertion order."""
        query = f"SELECT {', '.join(SENSOR_COLUMNS)} FROM sensors"
        params: tuple[Any, ...] = ()
        if dataset_row is not None:
            query += " WHERE dataset_row = ?"
            params = (dataset_row,)
        return [_sensor_record(r) for r in self._db.execute(query + " ORDER BY rowid", params)]

    def runs(self) -> list[dict[str, Any]]:
        """Every run row as a dict, oldest first."""
        return [dict(r) for r in self._db.execute("SELECT * FROM runs ORDER BY started_at")]

    def history(
        self, sensor_id: str, method: str, frame: str, *, exclude_dataset_id: str, limit: int
    ) -> list[HistoryRecord]:
        """Earlier ``ok`` parameters of a sensor, oldest first, one per dataset id.

        Only datasets recorded ``done`` count; of a dataset id delivered several times only the
        latest delivery counts; rows of ``exclude_dataset_id`` (tonight's) are left out.

        Parameters
        ----------
        sensor_id, method, frame
            The key.
        exclude_dataset_id
            Tonight's dataset id.
        limit
            At most this many (the most recent).
        """
        columns = ", ".join(f"s.{c}" for c in SENSOR_COLUMNS)
        rows = self._db.execute(
            f"SELECT d.run_id, d.dataset_id, d.finished_at, {columns}"
            " FROM sensors s JOIN datasets d ON d.row_id = s.dataset_row"
            " WHERE s.sensor_id = ? AND s.method = ? AND s.frame = ? AND s.status = 'ok'"
            " AND d.status = 'done' AND d.dataset_id != ?"
            " AND d.row_id = (SELECT MAX(d2.row_id) FROM datasets d2"
            "                 WHERE d2.dataset_id = d.dataset_id AND d2.status = 'done')"
            " ORDER BY d.finished_at DESC, d.row_id DESC LIMIT ?",
            (sensor_id, method, frame, exclude_dataset_id, limit),
        ).fetchall()
        return [
            HistoryRecord(
                str(r["run_id"]), str(r["dataset_id"]), str(r["finished_at"]), _sensor_record(r)
            )
            for r in reversed(rows)
        ]


def _dataset_row(row: sqlite3.Row) -> DatasetRow:
    return DatasetRow(**{key: row[key] for key in row.keys()})  # noqa: SIM118


def _sensor_record(row: sqlite3.Row) -> SensorRecord:
    return SensorRecord(**{key: row[key] for key in SENSOR_COLUMNS})
