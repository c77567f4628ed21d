"""A results folder appears complete or not at all (issue 12, "Faults").

A full disk, a read-only output, ``--out`` naming a file, or a report that cannot be rendered:
each gives exit 1, one line saying what happened, no new results folder, no temporary folder
left behind, and an earlier result untouched. The report is part of the results.
"""

from __future__ import annotations

import errno
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest

from pipelines.cli import main
from pipelines.iotools.results import write_table
from pipelines.nightly.runner import run_nightly
from pipelines.nightly.settings import NightlySettings
from pipelines.run import EXIT_NOTHING_DONE, EXIT_OK, run_dataset

DATASET = Path(__file__).parent / "data" / "broken" / "valid"
DATASET_ID = "valid"


def full_disk(*_: Any, **__: Any) -> None:
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), "calibration.csv")


def leftovers(out: Path) -> list[str]:
    """Everything in ``out`` (hidden temporary folders included)."""
    return sorted(p.name for p in out.iterdir()) if out.exists() else []


def test_a_report_that_fails_leaves_no_results_folder(tmp_path: Path) -> None:
    def render(folder: Path) -> None:
        (folder / "report.html").write_text("<html>")  # half a report, then the disk is full
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(folder / "report.pdf"))

    outcome = run_dataset(DATASET, tmp_path, render=render)
    assert outcome.exit_code == EXIT_NOTHING_DONE
    assert outcome.results_dir is None
    assert "\n" not in outcome.message
    assert outcome.message.startswith(
        "the report could not be rendered: OSError: No space left on device"
    )
    assert "--no-report" in outcome.message
    assert leftovers(tmp_path) == []


def test_a_report_failure_keeps_the_earlier_result_untouched(tmp_path: Path) -> None:
    first = run_dataset(DATASET, tmp_path)
    assert first.exit_code == EXIT_OK and first.results_dir is not None
    before = {p.name: p.read_bytes() for p in first.results_dir.rglob("*") if p.is_file()}

    def render(_: Path) -> None:
        raise RuntimeError("renderer crashed")

    second = run_dataset(DATASET, tmp_path, render=render)
    assert second.exit_code == EXIT_NOTHING_DONE
    assert second.message.startswith("the report could not be rendered: RuntimeError: renderer")
    after = {p.name: p.read_bytes() for p in first.results_dir.rglob("*") if p.is_file()}
    assert after == before
    assert leftovers(tmp_path) == [DATASET_ID]


def test_a_full_disk_while_writing_the_tables(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(pl.DataFrame, "write_csv", full_disk)
    outcome = run_dataset(DATASET, tmp_path)
    assert outcome.exit_code == EXIT_NOTHING_DONE
    assert outcome.message == (
        f"could not write the results into {tmp_path}: No space left on device (calibration.csv)"
    )
    assert leftovers(tmp_path) == []


def test_cli_out_naming_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "reports"
    target.write_text("not a folder")
    code = main(["run", str(DATASET), "--out", str(target), "--no-prefect", "--no-report"])
    captured = capsys.readouterr()
    assert code == 1
    assert "Traceback" not in captured.err + captured.out
    lines = [line for line in captured.err.splitlines() if str(target) in line]
    assert len(lines) == 1, captured.err
    assert target.read_text() == "not a folder"


@pytest.mark.skipif(
    hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes into read-only folders"
)
def test_cli_read_only_out(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "reports"
    out.mkdir()
    out.chmod(0o555)
    try:
        code = main(["run", str(DATASET), "--out", str(out), "--no-prefect", "--no-report"])
    finally:
        out.chmod(0o755)
    captured = capsys.readouterr()
    assert code == 1
    assert "Permission denied" in captured.err
    assert "Traceback" not in captured.err + captured.out
    assert leftovers(out) == []


def test_cli_report_failure_exits_1_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import pipelines.reporting

    monkeypatch.setattr(pipelines.reporting, "render_report", full_disk)
    code = main(["run", str(DATASET), "--out", str(tmp_path / "r"), "--no-prefect"])
    captured = capsys.readouterr()
    assert code == 1
    assert "Traceback" not in captured.err + captured.out
    assert [line for line in captured.err.splitlines() if "report could not be rendered" in line]
    assert leftovers(tmp_path / "r") == []


# --- Real read-only and full file systems (a small tmpfs mounted per test) -----------------------
#
# The tests above inject the fault (a monkeypatched ENOSPC) or use permission bits, which root
# ignores (CI runs as root). These mount a real tmpfs, read-only or a few hundred KiB small, and
# run the real CLI on it: the kernel refuses the writes (EROFS refuses root too).

#: A tmpfs this small cannot hold the tables of DATASET (about 25 files of one 4 KiB page or more).
TABLES_DO_NOT_FIT_KIB = 64
#: Holds the tables (about 110 KiB) but not the report (report.html alone is about 300 KiB).
REPORT_DOES_NOT_FIT_KIB = 256


class Tmpfs:
    """Mount small tmpfs file systems under one folder; :meth:`unmount_all` at teardown."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.mounted: list[Path] = []

    def mount(self, size_kib: int, name: str = "disk") -> Path:
        """A fresh tmpfs of ``size_kib`` KiB at ``root/name``; skips the test if not permitted."""
        if sys.platform != "linux" or shutil.which("mount") is None:
            pytest.skip("a real full or read-only disk needs Linux's mount(8) to mount a tmpfs")
        if os.geteuid() != 0:
            pytest.skip("mounting a tmpfs needs root with CAP_SYS_ADMIN (not running as root)")
        where = self.root / name
        where.mkdir(parents=True)
        options = f"size={size_kib}k,mode=0755"
        done = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)],
            capture_output=True,
            text=True,
            check=False,
        )
        if done.returncode != 0:
            refused = ("permission denied", "not permitted", "must be superuser", "only root")
            if any(word in done.stderr.lower() for word in refused):
                pytest.skip(f"mounting a tmpfs is not permitted here: {done.stderr.strip()}")
            pytest.fail(f"mount -t tmpfs failed: {done.stderr.strip()}")
        self.mounted.append(where)
        return where

    def remount(self, where: Path, options: str) -> None:
        """``mount -o remount,<options>`` (``ro``, ``size=...``)."""
        subprocess.run(
            ["mount", "-o", f"remount,{options}", str(where)], check=True, capture_output=True
        )

    def used_kib(self, where: Path) -> int:
        stat = os.statvfs(where)
        return (stat.f_blocks - stat.f_bfree) * stat.f_frsize // 1024

    def unmount_all(self) -> None:
        for where in reversed(self.mounted):
            done = subprocess.run(["umount", str(where)], capture_output=True, check=False)
            if done.returncode != 0:  # still busy: detach it now, the kernel frees it when idle
                subprocess.run(["umount", "-l", str(where)], capture_output=True, check=False)
        self.mounted.clear()


@pytest.fixture
def tmpfs(tmp_path: Path) -> Iterator[Tmpfs]:
    """Small tmpfs mounts under tmp_path, unmounted at teardown whatever the test did."""
    mounts = Tmpfs(tmp_path / "mnt")
    try:
        yield mounts
    finally:
        mounts.unmount_all()


def files_of(folder: Path) -> dict[str, bytes]:
    return {
        p.relative_to(folder).as_posix(): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def cli_fails_in_one_line(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """``microdisp <argv>`` exits 1 with exactly one ``microdisp:`` line and no traceback."""
    code = main(argv)
    captured = capsys.readouterr()
    assert code == 1, captured.err
    assert "Traceback" not in captured.err + captured.out
    lines = [line for line in captured.err.splitlines() if line.startswith("microdisp")]
    assert len(lines) == 1, captured.err
    return lines[0]


@pytest.mark.parametrize("state", ["absent", "empty", "earlier-result"])
def test_real_read_only_out(state: str, tmpfs: Tmpfs, capsys: pytest.CaptureFixture[str]) -> None:
    """--out on a file system mounted read-only: absent (its parent is read-only), an empty
    folder, or a folder holding an earlier result and a stale temporary folder of a killed run
    (which the run would sweep on a writable disk)."""
    disk = tmpfs.mount(1024)
    out = disk / "reports"
    if state != "absent":
        out.mkdir()
    if state == "earlier-result":
        assert main(["run", str(DATASET), "--out", str(out), "--no-prefect", "--no-report"]) == 0
        (out / f".{DATASET_ID}.tmp-killed01").mkdir()
    before = files_of(disk)
    tmpfs.remount(disk, "ro")
    argv = ["run", str(DATASET), "--out", str(out), "--no-prefect", "--no-report"]
    line = cli_fails_in_one_line(argv, capsys)
    where = out if state != "absent" else disk
    assert line == f"microdisp: --out {out} is not writable ({where}: read-only file system)"
    assert files_of(disk) == before  # an earlier result untouched, nothing new
    if state != "earlier-result":
        assert leftovers(out) == []


def test_real_full_disk_while_writing_the_tables(
    tmpfs: Tmpfs, capsys: pytest.CaptureFixture[str]
) -> None:
    disk = tmpfs.mount(TABLES_DO_NOT_FIT_KIB)
    out = disk / "reports"
    argv = ["run", str(DATASET), "--out", str(out), "--no-prefect", "--no-report"]
    line = cli_fails_in_one_line(argv, capsys)
    assert line.startswith(
        f"microdisp: nothing could be done: could not write the results into {out}: "
        "No space left on device"
    ), line
    assert leftovers(out) == []  # no results folder, no temporary folder
    assert tmpfs.used_kib(disk) == 0  # the partial write was removed


def test_real_full_disk_keeps_the_earlier_result(
    tmpfs: Tmpfs, capsys: pytest.CaptureFixture[str]
) -> None:
    """The rerun stages its results beside the earlier ones: a disk with room for one result
    and a half refuses the second, and the first is untouched."""
    disk = tmpfs.mount(1024)
    out = disk / "reports"
    argv = ["run", str(DATASET), "--out", str(out), "--no-prefect", "--no-report"]
    assert main(argv) == 0
    capsys.readouterr()
    one_result_kib = tmpfs.used_kib(disk)
    tmpfs.remount(disk, f"size={one_result_kib * 3 // 2}k")
    before = files_of(out)
    line = cli_fails_in_one_line(argv, capsys)
    assert "No space left on device" in line, line
    assert files_of(out) == before
    assert leftovers(out) == [DATASET_ID]
    assert tmpfs.used_kib(disk) == one_result_kib


@pytest.mark.slow
def test_real_full_disk_while_writing_the_report(
    tmpfs: Tmpfs, capsys: pytest.CaptureFixture[str]
) -> None:
    """The tables fit, the report does not: exit 1, and no results folder without its report."""
    disk = tmpfs.mount(REPORT_DOES_NOT_FIT_KIB)
    out = disk / "reports"
    line = cli_fails_in_one_line(["run", str(DATASET), "--out", str(out), "--no-prefect"], capsys)
    assert line.startswith(
        "microdisp: nothing could be done: the report could not be rendered: OSError: "
        "No space left on device"
    ), line
    assert leftovers(out) == []
    assert tmpfs.used_kib(disk) == 0


#: Holds nightly's registry (registry.sqlite and its WAL and shared-memory files, up to about
#: 130 KiB) but not the results of DATASET beside it.
REGISTRY_ONLY_KIB = 160
#: Too small for the registry itself.
NOTHING_FITS_KIB = 64


def test_real_full_disk_fails_the_nightly_dataset_and_a_retry_finishes(
    tmp_path: Path, tmpfs: Tmpfs, capsys: pytest.CaptureFixture[str]
) -> None:
    """nightly on a disk that fills while the dataset's results are staged: the dataset is
    recorded failed with the reason (exit 2), nothing at <out>/<id>; once there is room,
    ``--retry-failed`` finishes it."""
    inbox = tmp_path / "inbox"
    shutil.copytree(DATASET, inbox / DATASET_ID)
    disk = tmpfs.mount(REGISTRY_ONLY_KIB)
    out = disk / "out"
    argv = ["nightly", "--inbox", str(inbox), "--out", str(out), "--settle-seconds", "0"]
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err + captured.out
    assert re.search(
        r"\| valid \| process \| failed \| 1 \|.*could not write the results .*No space left",
        captured.out,
    ), captured.out
    assert DATASET_ID not in leftovers(out)
    assert not [name for name in leftovers(out) if ".tmp-" in name]
    tmpfs.remount(disk, "size=8m")  # room again
    settings = NightlySettings(settle_seconds=0.0, retry_failed=True)
    summary = run_nightly(inbox, out, settings=settings, render=None)  # the report: see above
    assert summary.exit_code == 0, summary.as_dict()
    assert {"calibration.csv", "run.json", "drift.csv"} <= set(leftovers(out / DATASET_ID))


def test_real_full_disk_before_the_nightly_registry(
    tmp_path: Path, tmpfs: Tmpfs, capsys: pytest.CaptureFixture[str]
) -> None:
    inbox = tmp_path / "inbox"
    shutil.copytree(DATASET, inbox / DATASET_ID)
    out = tmpfs.mount(NOTHING_FITS_KIB) / "out"
    argv = ["nightly", "--inbox", str(inbox), "--out", str(out), "--settle-seconds", "0"]
    line = cli_fails_in_one_line(argv, capsys)
    # SQLite says one or the other, depending on the write that meets the full disk
    assert re.fullmatch(
        rf"microdisp: the run registry \({re.escape(str(out / 'registry.sqlite'))}\): "
        r"(database or disk is full|disk I/O error)",
        line,
    ), line
    assert DATASET_ID not in leftovers(out)


def test_real_full_disk_while_writing_a_parquet_table(tmpfs: Tmpfs) -> None:
    """polars' Parquet writer wraps ENOSPC in a ComputeError ("internal error" to the user
    before): write_table raises the OSError, naming the file, as the CSV writer does."""
    disk = tmpfs.mount(8)
    table = pl.DataFrame({"x": np.random.default_rng(1).normal(size=20_000)})
    with pytest.raises(OSError, match=r"No space left on device") as raised:
        write_table(table, disk / "samples.parquet")
    assert raised.value.errno == errno.ENOSPC
    assert raised.value.filename == str(disk / "samples.parquet")


@pytest.mark.parametrize("size_kib", [8, 24, 48])
def test_real_full_disk_at_any_table_is_one_line(
    size_kib: int, tmpfs: Tmpfs, capsys: pytest.CaptureFixture[str]
) -> None:
    """Disks that fill at different tables of the results (a Parquet one at 8, 24 and 48 KiB
    when measured): the same one line, never an internal error."""
    out = tmpfs.mount(size_kib) / "reports"
    argv = ["run", str(DATASET), "--out", str(out), "--no-prefect", "--no-report"]
    line = cli_fails_in_one_line(argv, capsys)
    assert re.fullmatch(
        rf"microdisp: nothing could be done: could not write the results into {re.escape(str(out))}"
        r": No space left on device.*",
        line,
    ), line
    assert leftovers(out) == []
