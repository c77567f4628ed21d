"""The one atomic write, the held working folder, and the sweep of what killed runs left."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from pipelines.iotools import atomic_results_dir
from pipelines.iotools.atomic import held_folder, sweep_stale, write_atomic
from pipelines.iotools.ids import TEMPORARY_DECORATION

TOKEN = "0123456789ab"


def test_write_atomic_replaces_whole_files_with_mode_0644(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "a.json"
    write_atomic(target, "first")
    write_atomic(target, b"second")
    assert target.read_bytes() == b"second"
    assert target.stat().st_mode & 0o777 == 0o644
    assert sorted(p.name for p in target.parent.iterdir()) == ["a.json"]


def test_write_atomic_leaves_the_old_file_when_it_fails(tmp_path: Path) -> None:
    target = tmp_path / "a.txt"
    target.write_text("old")
    with pytest.raises(TypeError):
        write_atomic(target, 12)  # type: ignore[arg-type]
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_every_decorated_name_fits_the_id_rule(tmp_path: Path) -> None:
    with held_folder(tmp_path, "ds") as folder:
        names = [p.name for p in tmp_path.iterdir()]
        assert folder.name in names
    assert {len(n) - len("ds") for n in names} == {TEMPORARY_DECORATION}


def test_a_stale_temporary_folder_is_swept_by_the_next_run(tmp_path: Path) -> None:
    stale = tmp_path / f".ds.tmp-{TOKEN}"
    (stale / "details").mkdir(parents=True)
    (stale / "calibration.csv").write_text("half")
    (tmp_path / f".other.tmp-{TOKEN}").mkdir()  # another dataset's leftovers too
    with atomic_results_dir(tmp_path, "ds") as folder:
        (folder / "run.json").write_text("{}")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_a_folder_held_by_a_live_run_is_not_swept(tmp_path: Path) -> None:
    with held_folder(tmp_path, "ds") as folder:
        (folder / "a.csv").write_text("in progress")
        assert sweep_stale(tmp_path) == []
        with atomic_results_dir(tmp_path, "ds") as other:
            assert other != folder
        assert (folder / "a.csv").read_text() == "in progress"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_an_earlier_result_caught_mid_swap_is_put_back(tmp_path: Path) -> None:
    old = tmp_path / f".ds.old-{TOKEN}"
    old.mkdir()
    (old / "run.json").write_text("earlier")
    (tmp_path / f".ds.tmp-{TOKEN}").mkdir()
    swept = sweep_stale(tmp_path)
    assert (tmp_path / "ds" / "run.json").read_text() == "earlier"
    assert sorted(p.name for p in swept) == [f".ds.old-{TOKEN}", f".ds.tmp-{TOKEN}"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_a_lone_lock_file_is_kept_while_young(tmp_path: Path) -> None:
    lock = tmp_path / f".ds.lck-{TOKEN}"
    lock.write_text("")
    sweep_stale(tmp_path)
    assert lock.exists()  # it may belong to a run about to make its folder
    old = time.time() - 3600
    os.utime(lock, (old, old))
    sweep_stale(tmp_path)
    assert not lock.exists()


HOLDER = textwrap.dedent(
    """
    import sys, time
    from pipelines.iotools.atomic import held_folder
    with held_folder(sys.argv[1], "ds") as folder:
        print(folder, flush=True)
        time.sleep(120)
    """
)


def test_the_folder_of_a_killed_run_is_swept_once_its_lock_is_gone(tmp_path: Path) -> None:
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(tmp_path)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout is not None
        folder = Path(holder.stdout.readline().strip())
        assert folder.is_dir()
        assert sweep_stale(tmp_path) == []  # another process holds it
        assert folder.is_dir()
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=30)
    assert sweep_stale(tmp_path) == [folder]  # the kernel released the dead run's lock
    assert list(tmp_path.iterdir()) == []
