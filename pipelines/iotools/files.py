"""Which files of a dataset folder are inputs, and their content hash.

The choice is made from file *names* only (dataset.md: Parquet wins over CSV; plane.csv over
plane_points.csv over a point cloud), so :func:`dataset_content_hash` can hash exactly the files
:func:`pipelines.iotools.read_dataset` reads without parsing any table.

The content hash is the SHA-256 of the text ``"<sha256 hex>  <relative path>\\n"`` for every input
file, sorted by relative path (POSIX separators, code-point order). It can be checked by hand::

    cd <dataset> && sha256sum <files...> | LC_ALL=C sort -k2 | sha256sum
"""

import hashlib
from dataclasses import dataclass
from pathlib import Path

import schemas

MANIFEST = "dataset.toml"
POINT_CLOUD_STEM = "calibration/plane_points"
POINT_CLOUD_SUFFIXES = (".ply", ".pcd", ".xyz")
#: Key of the point-cloud source in :attr:`InputFiles.paths`.
POINT_CLOUD = "calibration/plane_points:cloud"
_CHUNK = 1 << 20
STREAM_STEM = "monitoring/distances"
#: Key prefix of the files of a split or TDMS monitoring stream in :attr:`InputFiles.paths`.
PART_KEY = "monitoring/stream:"
#: The bracket temperatures' table; as TDMS ``monitoring/temperatures.tdms`` (not a stream part).
TEMPERATURES_STEM = "monitoring/temperatures"
TEMPERATURES_TDMS = "temperatures.tdms"


def stream_parts(root: Path) -> tuple[list[Path], list[str]]:
    """The files of a monitoring stream split over ``monitoring/distances/*.parquet`` (else
    ``*.csv``), else ``monitoring/*.tdms``, in name order; and notes on files ignored."""
    folder = root / STREAM_STEM
    notes: list[str] = []
    parquet = sorted(folder.glob("*.parquet")) if folder.is_dir() else []
    csv = sorted(folder.glob("*.csv")) if folder.is_dir() else []
    tdms = [p for p in sorted((root / "monitoring").glob("*.tdms")) if p.name != TEMPERATURES_TDMS]
    if parquet and csv:
        notes.append(f"{STREAM_STEM}/*.csv ignored: {STREAM_STEM}/*.parquet beside them win")
    if (parquet or csv) and tdms:
        notes.append(f"monitoring/*.tdms ignored: {STREAM_STEM}/ gives the stream")
    return [p for p in (parquet or csv or tdms) if p.is_file()], notes


@dataclass(frozen=True)
class InputFiles:
    """The input files of a dataset, chosen by name.

    Attributes
    ----------
    root : Path
        The dataset folder.
    paths : dict[str, Path]
        Key → file. Keys: ``dataset.toml``, a table stem of :data:`schemas.TABLES`
        (``calibration/poses``), or :data:`POINT_CLOUD`.
    ignored : tuple[str, ...]
        Human notes on files present but shadowed (a CSV beside its Parquet, ...).
    """

    root: Path
    paths: dict[str, Path]
    ignored: tuple[str, ...]

    def relpath(self, key: str) -> str:
        """The file's path relative to the dataset, POSIX style (``calibration/poses.csv``)."""
        return self.paths[key].relative_to(self.root).as_posix()


def resolve_input_files(root: Path) -> InputFiles:
    """Choose the input files of the dataset folder ``root`` by name (no file is opened)."""
    paths: dict[str, Path] = {}
    ignored: list[str] = []
    manifest = root / MANIFEST
    if manifest.is_file():
        paths[MANIFEST] = manifest
    for stem in schemas.TABLES:
        parquet, csv = root / f"{stem}.parquet", root / f"{stem}.csv"
        if parquet.is_file():
            paths[stem] = parquet
            if csv.is_file():
                ignored.append(f"{stem}.csv ignored: {stem}.parquet beside it wins")
        elif csv.is_file():
            paths[stem] = csv
    temperatures_tdms = root / "monitoring" / TEMPERATURES_TDMS
    if temperatures_tdms.is_file():
        if TEMPERATURES_STEM in paths:
            shadow = paths[TEMPERATURES_STEM].relative_to(root).as_posix()
            ignored.append(f"monitoring/{TEMPERATURES_TDMS} ignored: {shadow} beside it wins")
        else:
            paths[TEMPERATURES_STEM] = temperatures_tdms
    if STREAM_STEM not in paths:  # a stream split over files, or TDMS (iotools.streams)
        parts, notes = stream_parts(root)
        ignored.extend(notes)
        for part in parts:
            paths[PART_KEY + part.relative_to(root).as_posix()] = part
    clouds = [root / f"{POINT_CLOUD_STEM}{s}" for s in POINT_CLOUD_SUFFIXES]
    clouds = [c for c in clouds if c.is_file()]
    plane, points = "calibration/plane", "calibration/plane_points"
    if plane in paths and points in paths:
        ignored.append(
            f"{paths.pop(points).relative_to(root).as_posix()} ignored: "
            f"{paths[plane].relative_to(root).as_posix()} gives the plane"
        )
    shadowing = paths.get(plane) or paths.get(points)
    for cloud in clouds:
        rel = cloud.relative_to(root).as_posix()
        if shadowing is not None:
            ignored.append(
                f"{rel} ignored: {shadowing.relative_to(root).as_posix()} gives the plane"
            )
        elif POINT_CLOUD in paths:
            ignored.append(f"{rel} ignored: {paths[POINT_CLOUD].relative_to(root).as_posix()} wins")
        else:
            paths[POINT_CLOUD] = cloud
    return InputFiles(root=root, paths=paths, ignored=tuple(ignored))


def sha256_hex(data: bytes) -> str:
    """SHA-256 of bytes, hex."""
    return hashlib.sha256(data).hexdigest()


def combine_hashes(files: dict[str, str]) -> str:
    """The dataset content hash from relpath → sha256 hex: ``"sha256:<hex>"`` (module docstring)."""
    text = "".join(f"{digest}  {rel}\n" for rel, digest in sorted(files.items()))
    return "sha256:" + sha256_hex(text.encode("utf-8"))


def _file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        while chunk := handle.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def dataset_content_hash(path: str | Path) -> str:
    """The content hash of a dataset folder, without parsing any table.

    Equal to ``read_dataset(path).content_hash`` for a readable dataset.

    Parameters
    ----------
    path : str or Path
        The dataset folder.

    Returns
    -------
    str
        ``"sha256:<64 hex digits>"``.
    """
    root = Path(path)
    files = resolve_input_files(root)
    return combine_hashes({files.relpath(k): _file_sha256(p) for k, p in files.paths.items()})
