"""Files and folders that appear complete or not at all, and the sweep of what a kill left.

- :func:`write_atomic` — the one atomic file write: a hidden temporary file beside the target,
  flushed, then ``os.replace``\\ d over it (a reader sees the old file or the new one, never half).
- :func:`held_folder` — a fresh hidden working folder ``<out>/.<id>.tmp-<12 hex>`` guarded by the
  lock file ``<out>/.<id>.lck-<12 hex>`` for as long as a run uses it.
- :func:`publish_folder` — put a finished folder at ``<out>/<id>``: an earlier one is set aside
  as ``<out>/.<id>.old-<12 hex>`` (same token), the new one renamed in, the old one deleted.
- :func:`sweep_stale` — at the start of a run on an out folder: every ``tmp``/``old`` folder
  whose lock nobody holds was left by a killed run; it is removed (an ``old`` folder whose
  ``<out>/<id>`` is missing was an earlier complete result caught mid-swap: it is put back).

Locks are :mod:`filelock` locks (``flock`` on POSIX, ``msvcrt`` on Windows): the operating system
releases them when the process dies, so a lock that can be taken belongs to no live run. Every
name adds 18 characters to the id (:data:`pipelines.iotools.ids.TEMPORARY_DECORATION`).
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


#: Mode of every result file: an ordinary new file under the process umask (0644 under the usual
#: 022), as polars and open() create them; mkstemp's 0600 would hide the report from others.
FILE_MODE = 0o666 & ~_umask()
#: A lock file without its folder is removed only when older than this [s] (it may belong to a
#: run that has just taken it and not yet made its folder).
LONE_LOCK_AGE_S = 60.0
_DECORATED = re.compile(r"\.(?P<id>.+)\.(?P<kind>tmp|lck|old)-(?P<token>[0-9a-f]{12})")


def write_atomic(path: str | Path, data: bytes | str, *, mode: int = FILE_MODE) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file beside it, then ``os.replace``).

    Parameters
    ----------
    path : str or Path
        The file; its folder is created when missing.
    data : bytes or str
        The content; text is written as UTF-8.
    mode : int
        Permission bits of the file (default :data:`FILE_MODE`, as every result file).

    Returns
    -------
    Path
        ``path``.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    payload = data.encode("utf-8") if isinstance(data, str) else data
    temporary = target.with_name(f".{target.name}.tmp-{secrets.token_hex(4)}")
    try:
        with temporary.open("wb") as handle:
            handle.write(payload)
            handle.flush()
            os.fsync(handle.fileno())
        temporary.chmod(mode)
        os.replace(temporary, target)
    except BaseException:
        with suppress(OSError):
            temporary.unlink()
        raise
    return target


def _names(out: Path, dataset_id: str, token: str) -> tuple[Path, Path, Path]:
    """(working folder, lock file, set-aside folder) of one token."""
    return (
        out / f".{dataset_id}.tmp-{token}",
        out / f".{dataset_id}.lck-{token}",
        out / f".{dataset_id}.old-{token}",
    )


@contextmanager
def held_folder(out_dir: str | Path, dataset_id: str) -> Iterator[Path]:
    """A fresh hidden working folder in ``out_dir``, locked while the ``with`` block runs.

    Sweeps stale folders of ``out_dir`` first (:func:`sweep_stale`). The folder is deleted when
    the block ends, unless the block has moved it away (:func:`publish_folder`).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sweep_stale(out)
    from filelock import FileLock  # here, not at import: a command that writes nothing skips it

    token = secrets.token_hex(6)
    folder, lock_path, _ = _names(out, dataset_id, token)
    lock = FileLock(str(lock_path), timeout=0)
    lock.acquire()  # before the folder exists: a sweeper never sees it unlocked
    try:
        folder.mkdir()
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)
        lock.release()
        with suppress(OSError):
            lock_path.unlink()


def publish_folder(folder: Path, final: Path, *, held: Path | None = None) -> None:
    """Rename the finished ``folder`` to ``final``, replacing it.

    An earlier ``final`` is renamed aside as ``.<id>.old-<token>``, with the token of the held
    folder (``held``, default ``folder`` itself, from :func:`held_folder`) so that its lock
    guards it; the new folder is renamed in and the old one deleted. If the rename in fails
    the old one is put back.
    """
    match = _DECORATED.fullmatch((held or folder).name)
    token = match["token"] if match else secrets.token_hex(6)
    old = final.parent / f".{final.name}.old-{token}"
    had_old = final.exists()
    if had_old:
        final.rename(old)
    try:
        folder.rename(final)
    except BaseException:
        if had_old:
            old.rename(final)
        raise
    if had_old:
        shutil.rmtree(old, ignore_errors=True)


def sweep_stale(out_dir: str | Path) -> list[Path]:
    """Remove what killed runs left in ``out_dir``; return the paths removed or restored.

    A ``.<id>.tmp-<t>`` or ``.<id>.old-<t>`` folder is stale when nobody holds
    ``.<id>.lck-<t>`` (a live run always does). A stale ``old`` folder goes back to ``<id>``
    when that is missing (it is an earlier complete result caught mid-swap), else it is removed.
    """
    out = Path(out_dir)
    try:
        entries = list(out.iterdir())
    except OSError:
        return []
    tokens: dict[tuple[str, str], set[str]] = {}
    for entry in entries:
        match = _DECORATED.fullmatch(entry.name)
        if match:
            tokens.setdefault((match["id"], match["token"]), set()).add(match["kind"])
    from filelock import FileLock, Timeout  # here, not at import (as in the writer above)

    swept: list[Path] = []
    for (dataset_id, token), kinds in sorted(tokens.items()):
        folder, lock_path, old = _names(out, dataset_id, token)
        if kinds == {"lck"} and time.time() - _mtime(lock_path) < LONE_LOCK_AGE_S:
            continue
        lock = FileLock(str(lock_path), timeout=0)
        try:
            lock.acquire()
        except Timeout:
            continue  # a live run holds it
        except OSError:
            continue
        try:
            final = out / dataset_id
            if "old" in kinds:
                if not final.exists():
                    old.rename(final)
                else:
                    shutil.rmtree(old, ignore_errors=True)
                swept.append(old)
            if "tmp" in kinds:
                shutil.rmtree(folder, ignore_errors=True)
                swept.append(folder)
        finally:
            lock.release()
            with suppress(OSError):
                lock_path.unlink()
    return swept


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except OSError:
        return 0.0
