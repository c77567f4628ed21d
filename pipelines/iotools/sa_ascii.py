"""SpatialAnalyzer (SA) ASCII point files: read a tracker export, write points for SA to import.

SA's *Export ASCII* writes one point per line, the name as *Collection Group Target* followed by
the coordinates in the working frame and the job's units, optionally the coordinate
uncertainties; with *Include SA Version and Frame Comments* / *Axis Comments* the file starts
with lines beginning ``//``. The separator is a comma or spaces (tab-separated files from
scripts are read too). microdisp reads:

    // SA Version ... (comment lines anywhere, ignored)
    Collection, Group, Target, X, Y, Z[, uX, uY, uZ]      (an optional header line)
    Job,SP1,H1,1234.5678,-456.789,78.9012,0.0021,0.0034,0.0019

- 6 fields (collection, group, target, X, Y, Z) or 9 (and per-axis standard uncertainties
  u_x, u_y, u_z, k = 1), the same count on every line; an empty uncertainty field (comma
  separated) is "not given";
- the separator of each line: a comma if it has one, else a tab, else runs of spaces (names
  with spaces need commas or tabs);
- the units are not in the file: the reader is told them (dataset.toml ``[tracker] units``).

For the tracker table (tracker/datum_holes, :mod:`schemas.tracker_holes`) the group is the
station (sensor_id) and the target the datum hole (hole_id); the collection is kept for messages.
:func:`format_sa_points` writes the same layout (comma separated, ``//`` header lines) for SA's
*Import ASCII* with format *Collection Group Target X Y Z*.

``parse_*`` take text or bytes, ``read_*`` a path.
"""

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl

import schemas
from pipelines.errors import InputError
from pipelines.iotools.tables import LINE, Table, table_from_rows

#: Length units of an SA job, and millimetres per unit.
MM_PER_UNIT = {"mm": 1.0, "m": 1000.0, "in": 25.4}
#: Decimals written per unit: 1 nm or finer (0.25 nm in inches), far below any tracker's u.
DECIMALS = {"mm": 6, "m": 9, "in": 8}
#: Decimals of a unit direction (1e-12 rad).
DIRECTION_DECIMALS = 12
#: Field counts: name (3) + X, Y, Z, and optionally u_x, u_y, u_z.
FIELD_COUNTS = (6, 9)
_HEADER_WORDS = {"x", "y", "z", "x[mm]", "x (mm)", "collection", "group", "target", "point"}


@dataclass(frozen=True)
class SaPoints:
    """The points of an SA ASCII file, in the file's units.

    Attributes
    ----------
    frame : pl.DataFrame
        collection, group, target (str), x, y, z (f64), u_x, u_y, u_z (f64, null where not
        given), line (i64, the line in the file, first line = 1).
    has_u : bool
        The file has uncertainty fields (9 per line).
    """

    frame: pl.DataFrame
    has_u: bool


def _decode(data: str | bytes, relpath: str) -> str:
    if isinstance(data, str):
        return data
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        pass
    try:
        return data.decode("cp1252")  # SA on Windows
    except UnicodeDecodeError:
        raise InputError("not a text file (neither UTF-8 nor Windows-1252)", file=relpath) from None


def split_fields(line: str) -> list[str]:
    """One line's fields: comma separated if it has a comma, else tab, else spaces."""
    if "," in line:
        return [f.strip() for f in line.split(",")]
    if "\t" in line:
        return [f.strip() for f in line.split("\t")]
    return line.split()


def _number(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def _is_header(fields: Sequence[str]) -> bool:
    return any(f.strip().lower() in _HEADER_WORDS for f in fields) or all(
        _number(f) is None for f in fields[3:6]
    )


def parse_sa_ascii(data: str | bytes, relpath: str = "SA ASCII file") -> SaPoints:
    """Parse an SA ASCII point export (module docstring) into :class:`SaPoints`.

    Parameters
    ----------
    data : str or bytes
        The file's content (bytes: UTF-8, else Windows-1252).
    relpath : str
        The file's name in messages.

    Raises
    ------
    InputError
        No points, a line with another field count than 6 or 9 or than the first point line,
        or a coordinate or uncertainty that is not a number (file, line and field named).
    """
    text = _decode(data, relpath)
    names: list[list[str]] = []
    values: list[list[float | None]] = []
    lines: list[int] = []
    count: int | None = None
    seen_data = False
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.rstrip("\r\n")  # keep trailing tabs: empty uncertainty fields
        if not line.strip() or line.lstrip().startswith("//"):
            continue
        fields = split_fields(line)
        if not seen_data and _is_header(fields):
            seen_data = True  # one header line, before the first point
            continue
        seen_data = True
        if len(fields) not in FIELD_COUNTS:
            raise InputError(
                f"{len(fields)} fields: expected collection, group, target, X, Y, Z "
                "(6 fields) or those and u_x, u_y, u_z (9 fields)",
                file=relpath,
                line=number,
            )
        if count is None:
            count = len(fields)
        elif len(fields) != count:
            raise InputError(
                f"{len(fields)} fields, but the first point line has {count}: every line must "
                "have the same fields",
                file=relpath,
                line=number,
            )
        row: list[float | None] = []
        for index, field in enumerate(fields[3:]):
            label = ("X", "Y", "Z", "u_x", "u_y", "u_z")[index]
            if field == "" and index >= 3:
                row.append(None)
                continue
            value = _number(field)
            if value is None:
                raise InputError(f"{label} {field!r} is not a number", file=relpath, line=number)
            row.append(value)
        names.append(fields[:3])
        values.append(row)
        lines.append(number)
    if not names:
        raise InputError("no points: the file has no point lines", file=relpath)
    has_u = count == 9
    columns = ["x", "y", "z", "u_x", "u_y", "u_z"]
    data_columns = {
        name: pl.Series(name, [r[i] if i < len(r) else None for r in values], dtype=pl.Float64)
        for i, name in enumerate(columns)
    }
    frame = pl.DataFrame(
        {
            "collection": [n[0] for n in names],
            "group": [n[1] for n in names],
            "target": [n[2] for n in names],
            **data_columns,
            LINE: pl.Series(LINE, lines, dtype=pl.Int64),
        }
    )
    return SaPoints(frame=frame, has_u=has_u)


def read_sa_ascii(path: str | Path) -> SaPoints:
    """:func:`parse_sa_ascii` of a file."""
    file = Path(path)
    try:
        data = file.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read the file ({exc.strerror})", file=str(file)) from None
    return parse_sa_ascii(data, str(file))


def check_units(units: str) -> float:
    """Millimetres per unit of ``units`` ("mm", "m", "in")."""
    if units not in MM_PER_UNIT:
        raise ValueError(f"units must be one of {', '.join(MM_PER_UNIT)}, got {units!r}")
    return MM_PER_UNIT[units]


def parse_tracker_holes(data: str | bytes, relpath: str, units: str) -> Table:
    """An SA ASCII export as the tracker table (tracker/datum_holes, mm), its rows checked by
    the table's own rules and key like the CSV's: group → sensor_id, target → hole_id, X, Y, Z
    → x_mm, y_mm, z_mm and u_x, u_y, u_z → u_x_mm, u_y_mm, u_z_mm, scaled from ``units``.
    """
    scale = check_units(units)
    points = parse_sa_ascii(data, relpath).frame
    raw = points.select(
        pl.col("group").alias("sensor_id"),
        pl.col("target").alias("hole_id"),
        *(pl.col(a) * scale for a in ("x", "y", "z")),
        *(pl.col(f"u_{a}") * scale for a in ("x", "y", "z")),
        pl.col(LINE),
    ).rename({"x": "x_mm", "y": "y_mm", "z": "z_mm"})
    raw = raw.rename({"u_x": "u_x_mm", "u_y": "u_y_mm", "u_z": "u_z_mm"})
    return table_from_rows(raw, relpath, schemas.TABLES["tracker/datum_holes"], text=False)


def read_tracker_holes(path: str | Path, units: str) -> Table:
    """:func:`parse_tracker_holes` of a file."""
    file = Path(path)
    try:
        data = file.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read the file ({exc.strerror})", file=str(file)) from None
    return parse_tracker_holes(data, str(file), units)


@dataclass(frozen=True)
class SaPoint:
    """One point to write: collection, group and target name, coordinates in mm."""

    collection: str
    group: str
    target: str
    xyz_mm: tuple[float, float, float]


def _name(text: str) -> str:
    """A name SA reads back in a comma-separated file: no commas, no line breaks."""
    return " ".join(str(text).replace(",", ";").split()) or "-"


def format_sa_points(
    points: Iterable[SaPoint], units: str = "mm", *, comments: Sequence[str] = ()
) -> str:
    """SA ASCII text (Collection, Group, Target, X, Y, Z; comma separated) in ``units``.

    Parameters
    ----------
    points : iterable of SaPoint
        Coordinates in mm; written in ``units`` with :data:`DECIMALS` decimals (1 nm or finer).
    units : {"mm", "m", "in"}
        The SA job's units.
    comments : sequence of str
        Lines written first, each after ``// ``.
    """
    scale = check_units(units)
    out = [f"// {line}" for line in comments]
    out.append(f"// units: {units}; format: Collection, Group, Target, X, Y, Z")
    for point in points:
        xyz = np.asarray(point.xyz_mm, dtype=np.float64) / scale
        if not np.all(np.isfinite(xyz)):
            continue  # an undefined point (a failed fit) is not written
        coords = ",".join(f"{float(v):.{DECIMALS[units]}f}" for v in xyz)
        out.append(f"{_name(point.collection)},{_name(point.group)},{_name(point.target)},{coords}")
    return "\n".join(out) + "\n"


@dataclass(frozen=True)
class SaVector:
    """One vector to write: its name, base point in mm and unit direction."""

    collection: str
    group: str
    target: str
    xyz_mm: tuple[float, float, float]
    ijk: tuple[float, float, float]


def format_sa_vectors(
    vectors: Iterable[SaVector], units: str = "mm", *, comments: Sequence[str] = ()
) -> str:
    """SA ASCII text of vectors: Collection, Group, Target, X, Y, Z, I, J, K (comma separated);
    the base point in ``units``, the direction as a unit vector (no units)."""
    scale = check_units(units)
    out = [f"// {line}" for line in comments]
    out.append(f"// units: {units}; format: Collection, Group, Target, X, Y, Z, I, J, K")
    for vector in vectors:
        xyz = np.asarray(vector.xyz_mm, dtype=np.float64) / scale
        ijk = np.asarray(vector.ijk, dtype=np.float64)
        if not (np.all(np.isfinite(xyz)) and np.all(np.isfinite(ijk))):
            continue
        ijk = ijk / np.linalg.norm(ijk)
        values = ",".join(
            [f"{float(v):.{DECIMALS[units]}f}" for v in xyz]
            + [f"{float(v):.{DIRECTION_DECIMALS}f}" for v in ijk]
        )
        out.append(
            f"{_name(vector.collection)},{_name(vector.group)},{_name(vector.target)},{values}"
        )
    return "\n".join(out) + "\n"


def write_text_files(folder: Path, files: dict[str, str]) -> None:
    """Write each relative path → text under ``folder`` (UTF-8, LF), making its folders."""
    for relative, text in files.items():
        path = folder / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8", newline="\n")
