"""nightly's registry: a foreign SQLite file at <out>/registry.sqlite is refused before its
journal mode is touched, and every registry error line names the registry's path."""

import hashlib
import sqlite3
from pathlib import Path

import pytest

from pipelines.cli import main


def nightly(inbox: Path, out: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    inbox.mkdir(exist_ok=True)
    code = main(["nightly", "--inbox", str(inbox), "--out", str(out), "--settle-seconds", "0"])
    lines = [x for x in capsys.readouterr().err.splitlines() if x.startswith("microdisp: ")]
    return code, lines[-1] if lines else ""


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_a_foreign_sqlite_file_is_refused_and_left_unchanged(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    out.mkdir()
    path = out / "registry.sqlite"
    with sqlite3.connect(path) as db:  # someone else's database, in rollback-journal mode
        db.execute("CREATE TABLE invoices (id INTEGER PRIMARY KEY, amount REAL)")
        db.execute("INSERT INTO invoices (amount) VALUES (12.5)")
    db.close()
    before = digest(path)
    code, line = nightly(tmp_path / "inbox", out, capsys)
    assert code == 1
    assert line == (
        f"microdisp: the run registry ({path}): not a microdisp run registry (it holds the "
        "tables invoices); it was left unchanged: move it away or give another --out"
    )
    assert digest(path) == before
    assert not [p.name for p in out.iterdir() if p.name.startswith("registry.sqlite-")]  # -wal
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "delete"
    db.close()


def test_a_file_that_is_not_sqlite_is_named_by_its_path(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    out.mkdir()
    path = out / "registry.sqlite"
    path.write_bytes(b"these are not the pages of a database\n" * 200)
    before = digest(path)
    code, line = nightly(tmp_path / "inbox", out, capsys)
    assert code == 1
    assert line == (
        f"microdisp: the run registry ({path}): file is not a database; it was left unchanged"
    )
    assert "<out>" not in line
    assert digest(path) == before
