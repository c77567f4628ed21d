"""Find dataset folders in an inbox and decide which are ready to process.

A dataset folder is a folder with ``dataset.toml`` directly inside (dataset.md). Readiness rules
(docs/operations.md):

- ``settle`` (default): the manifest parses and names a valid id, the required files exist, and
  no file in the folder changed size or modification time across the settle interval.
- ``marker``: a ``READY`` file exists in the folder and the manifest parses.

The content hash that identifies a delivery is :func:`pipelines.iotools.dataset_content_hash`
(the product's one content-hash formula; registries written before keep their hashes: the
fallback formula that existed beside it was never used, since iotools always provides it).
"""

from __future__ import annotations

import contextlib
import os
import time
import tomllib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from pipelines.nightly.settings import READY_MARKER, NightlySettings

MANIFEST = "dataset.toml"

# dataset.md: required tables, each as CSV or Parquet; the plane as plane.* or plane_points.*.
_REQUIRED_TABLES: tuple[tuple[str, ...], ...] = (
    ("sensors",),
    ("calibration/poses",),
    ("calibration/plane", "calibration/plane_points"),
)

Snapshot = Mapping[str, tuple[int, int]]
"""relative path → (size in bytes, mtime in ns) of every file of a folder."""


class NotReadyError(Exception):
    """A dataset folder is not (yet) ready; the message says why."""


@dataclass(frozen=True)
class Candidate:
    """One dataset folder found in the inbox and what the readiness check said.

    Attributes
    ----------
    path
        The dataset folder (absolute).
    ready
        True when the folder passed the readiness rule.
    reason
        Why it is not ready (empty when ready).
    dataset_id
        ``[dataset] id`` of the manifest, when it parsed.
    content_hash
        ``"sha256:<hex>"`` over its input files, when ready.
    """

    path: Path
    ready: bool
    reason: str = ""
    dataset_id: str | None = None
    content_hash: str | None = None


def find_dataset_dirs(inbox: Path, *, exclude: Iterable[Path] = ()) -> list[Path]:
    """List the dataset folders under ``inbox``, sorted by path.

    A dataset folder is one with ``dataset.toml`` directly inside; the walk does not descend
    into a dataset folder, nor into hidden folders or the folders in ``exclude`` (e.g. the
    output folder when it lies inside the inbox).

    Parameters
    ----------
    inbox
        Folder to search.
    exclude
        Folders to skip entirely.

    Returns
    -------
    list of Path
        Absolute dataset folders in sorted order.
    """
    excluded = {Path(p).resolve() for p in exclude}
    found: list[Path] = []
    for root, dirs, files in os.walk(Path(inbox).resolve()):
        here = Path(root)
        if MANIFEST in files:
            found.append(here)
            dirs[:] = []
            continue
        dirs[:] = sorted(
            d for d in dirs if not d.startswith(".") and (here / d).resolve() not in excluded
        )
    return sorted(found)


def take_snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    """Return relative path → (size [B], mtime [ns]) for every regular file under ``folder``."""
    snap: dict[str, tuple[int, int]] = {}
    for root, _dirs, files in os.walk(folder):
        for name in files:
            path = Path(root) / name
            try:
                stat = path.stat()
            except FileNotFoundError:  # removed between listing and stat: it is changing
                snap[path.relative_to(folder).as_posix()] = (-1, -1)
                continue
            snap[path.relative_to(folder).as_posix()] = (stat.st_size, stat.st_mtime_ns)
    return snap


def changed_files(before: Snapshot, after: Snapshot) -> list[str]:
    """Relative paths that appeared, vanished or changed size/mtime between two snapshots."""
    return sorted(name for name in set(before) | set(after) if before.get(name) != after.get(name))


def read_dataset_id(folder: Path) -> str:
    """Parse ``dataset.toml`` and return its ``[dataset] id``.

    Raises
    ------
    NotReadyError
        When the manifest is missing, does not parse, or has no valid id.
    """
    manifest = folder / MANIFEST
    try:
        text = manifest.read_text(encoding="utf-8")
        data = tomllib.loads(text)
    except FileNotFoundError as exc:
        raise NotReadyError(f"{MANIFEST} is missing") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise NotReadyError(f"{MANIFEST} does not parse: {exc}") from exc
    # here, not at module level: importing pipelines.iotools loads polars, which a nightly pass
    # with nothing to do should not pay for (tests/test_cli_imports.py)
    from pipelines.iotools.ids import DATASET_ID_RULE, dataset_id_problem

    section = data.get("dataset")
    dataset_id = section.get("id") if isinstance(section, dict) else None
    problem = dataset_id_problem(dataset_id)
    if problem is not None or not isinstance(dataset_id, str):
        raise NotReadyError(
            f"{MANIFEST} has no valid [dataset] id: it {problem} (rule: {DATASET_ID_RULE}), "
            f"got {dataset_id!r}"
        )
    return dataset_id


def missing_required_files(folder: Path) -> list[str]:
    """Required tables of dataset.md that are absent (as ``stem.csv|parquet``)."""
    missing: list[str] = []
    for alternatives in _REQUIRED_TABLES:
        if not any(
            (folder / f"{stem}{ext}").is_file()
            for stem in alternatives
            for ext in (".csv", ".parquet")
        ):
            missing.append(" or ".join(f"{stem}.csv" for stem in alternatives))
    return missing


def content_hash_function() -> Callable[[Path], str]:
    """The content hash that identifies a delivery: :func:`pipelines.iotools.dataset_content_hash`.

    The one content-hash formula of the product (sha256 over the input files, the same as
    ``Dataset.content_hash``); imported here, when needed, so that a nightly pass with nothing
    to do stays fast.
    """

    def content_hash(path: Path) -> str:
        from pipelines.iotools.files import dataset_content_hash

        return str(dataset_content_hash(path))

    return content_hash


def assess(
    folders: Iterable[Path],
    settings: NightlySettings,
    *,
    sleep: Callable[[float], None] = time.sleep,
    content_hash: Callable[[Path], str] | None = None,
) -> list[Candidate]:
    """Apply the readiness rule to dataset folders and hash the ready ones.

    With the settle rule, every folder is snapshotted, one wait of ``settings.settle_seconds``
    covers all of them, and a second snapshot must match the first.

    Parameters
    ----------
    folders
        Dataset folders (from :func:`find_dataset_dirs`).
    settings
        Readiness rule and settle interval.
    sleep
        The wait function (injectable for tests).
    content_hash
        Hash function; default :func:`content_hash_function`.

    Returns
    -------
    list of Candidate
        One per folder, in the given order.
    """
    folders = list(folders)
    hasher = content_hash or content_hash_function()
    before: dict[Path, dict[str, tuple[int, int]]] = {}
    if settings.readiness == "settle" and folders:
        before = {folder: take_snapshot(folder) for folder in folders}
        sleep(settings.settle_seconds)
    candidates: list[Candidate] = []
    for folder in folders:
        dataset_id: str | None = None
        with contextlib.suppress(NotReadyError, OSError):
            dataset_id = read_dataset_id(folder)  # for the report, even when not ready
        try:
            if settings.readiness == "marker" and not (folder / READY_MARKER).is_file():
                raise NotReadyError(f"no {READY_MARKER} marker yet")
            if settings.readiness == "settle":
                changed = changed_files(before[folder], take_snapshot(folder))
                if changed:
                    raise NotReadyError(
                        f"still being written: {len(changed)} file(s) changed within "
                        f"{settings.settle_seconds:g} s (e.g. {changed[0]})"
                    )
            dataset_id = read_dataset_id(folder)
            missing = missing_required_files(folder)
            if missing:
                raise NotReadyError(f"incomplete: missing {', '.join(missing)}")
            digest = hasher(folder)
        except NotReadyError as exc:
            candidates.append(Candidate(folder, False, str(exc), dataset_id))
            continue
        except OSError as exc:
            candidates.append(Candidate(folder, False, f"unreadable: {exc}", dataset_id))
            continue
        candidates.append(Candidate(folder, True, "", dataset_id, digest))
    return candidates
