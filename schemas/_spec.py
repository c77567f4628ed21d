"""What every table module of ``schemas`` declares: a :class:`TableSpec`.

A table module describes one table of dataset.md: where it lives, its columns with dtypes and units
(a dataframely schema plus a ``UNITS`` mapping), which columns are optional (and their defaults),
its key (unique; the first occurrence is kept), and short human names for each row rule, which
become the quarantine rule names. Cross-table rules (a pose's sensor_id must exist in sensors.csv,
...) need two tables and are applied in ``pipelines.iotools``.
"""

from collections.abc import Mapping
from dataclasses import dataclass, field

import dataframely as dy
import polars as pl

from schemas._ids import ID_PATTERN, ID_PATTERN_TEXT, MAX_TEXT_LENGTH

__all__ = [
    "ID_PATTERN",
    "ID_PATTERN_TEXT",
    "MAX_TEXT_LENGTH",
    "TableSpec",
    "finite_float",
    "human_rule_name",
    "identifier",
    "normal_is_nonzero",
]


@dataclass(frozen=True)
class TableSpec:
    """One table of the dataset contract.

    Attributes
    ----------
    stem : str
        Path of the table inside the dataset, without extension (``calibration/poses``); the file
        is ``<stem>.csv`` or ``<stem>.parquet`` (Parquet wins when both exist).
    schema : type[dy.Schema]
        Columns, dtypes and row rules of the table *after* ingest normalisation.
    units : Mapping[str, str]
        Column → unit (``mm``, ``deg``, ``s``, ``-`` for dimensionless, ``id`` for identifiers).
    optional : Mapping[str, int | float | str | None]
        Optional file columns and the value they take when absent (``None`` = null).
    key : tuple[str, ...]
        Columns whose combination must be unique; duplicates after the first are quarantined.
    rule_names : Mapping[str, str]
        dataframely rule name (``delta_mm|nan``) → human rule name; rules not listed get a name
        built by :func:`human_rule_name`.
    time_columns : Mapping[str, str]
        Time columns: file column (ISO-8601 or seconds) → normalised seconds column
        (``time`` → ``time_s``) [s].
    """

    stem: str
    schema: type[dy.Schema]
    units: Mapping[str, str]
    optional: Mapping[str, int | float | str | None] = field(default_factory=dict)
    key: tuple[str, ...] = ()
    rule_names: Mapping[str, str] = field(default_factory=dict)
    time_columns: Mapping[str, str] = field(default_factory=dict)

    @property
    def name(self) -> str:
        """The table's file stem (``poses`` for ``calibration/poses``), used in quarantine files."""
        return self.stem.rsplit("/", 1)[-1]

    @property
    def columns(self) -> list[str]:
        """Normalised column names in schema order."""
        return list(self.schema.column_names())

    @property
    def dtypes(self) -> dict[str, pl.DataType]:
        """Normalised column → polars dtype."""
        return {name: col.dtype for name, col in self.schema.columns().items()}

    @property
    def required_file_columns(self) -> list[str]:
        """File columns that must be present (names as in the file)."""
        inverse = {v: k for k, v in self.time_columns.items()}
        return [inverse.get(c, c) for c in self.columns if inverse.get(c, c) not in self.optional]

    def rule_name(self, rule: str) -> str:
        """The human name of a dataframely rule of this table."""
        return self.rule_names.get(rule) or human_rule_name(self.schema, rule)


_KIND_TEXT = {
    "nullability": "is missing",
    "nan": "is NaN",
    "inf": "is infinite",
    "regex": f"is not of the form {ID_PATTERN_TEXT}",
}


def human_rule_name(schema: type[dy.Schema], rule: str) -> str:
    """A short readable name for a dataframely rule (``delta_mm|nan`` → ``delta_mm is NaN``)."""
    if "|" not in rule:
        return rule.replace("_", " ")
    column, kind = rule.split("|", 1)
    if kind in _KIND_TEXT:
        return f"{column} {_KIND_TEXT[kind]}"
    col = schema.columns().get(column)
    bounds = {
        "min": ("<", getattr(col, "min", None)),
        "min_exclusive": ("<=", getattr(col, "min_exclusive", None)),
        "max": (">", getattr(col, "max", None)),
        "max_exclusive": (">=", getattr(col, "max_exclusive", None)),
    }
    if kind in bounds and bounds[kind][1] is not None:
        op, value = bounds[kind]
        return f"{column} {op} {value}"
    return f"{column} fails {kind.replace('_', ' ')}"


# Rules shared by many tables: finite floats are enforced by allow_nan/allow_inf = False.
def finite_float(**kwargs: object) -> dy.Float64:
    """A required, finite float column (no null, NaN or ±inf)."""
    return dy.Float64(nullable=False, allow_nan=False, allow_inf=False, **kwargs)  # type: ignore[arg-type]


def identifier(**kwargs: object) -> dy.String:
    """A required identifier column matching :data:`ID_PATTERN`."""
    return dy.String(nullable=False, regex=ID_PATTERN, **kwargs)  # type: ignore[arg-type]


def normal_is_nonzero() -> pl.Expr:
    """(nx, ny, nz) is not the zero vector: the rule of every plane table."""
    return (pl.col("nx") ** 2 + pl.col("ny") ** 2 + pl.col("nz") ** 2) > 0
