"""One module per table of dataset.md: columns, dtypes, units and row rules (dataframely).

Each module exposes ``SPEC`` (a :class:`schemas._spec.TableSpec`), its dataframely schema class and
``UNITS``. :data:`TABLES` maps a table's stem (``calibration/poses``) to its spec.

The table modules (and dataframely, which imports sqlalchemy) are imported on the first use of
:data:`TABLES`, :class:`TableSpec` or :func:`human_rule_name`, that is where a table is validated:
importing ``schemas`` (for :mod:`schemas.results` or the identifier pattern) does not pay for them.
"""

from typing import TYPE_CHECKING

from schemas._ids import ID_PATTERN, ID_PATTERN_TEXT, MAX_TEXT_LENGTH

if TYPE_CHECKING:
    from schemas._spec import TableSpec, human_rule_name

    TABLES: dict[str, TableSpec]

#: The table modules of :data:`TABLES`, in the order of dataset.md.
_TABLE_MODULES = (
    "sensors",
    "poses",
    "plane",
    "plane_points",
    "datum_holes",
    "tracker_holes",
    "validation_planes",
    "validation_readings",
    "monitoring_distances",
    "stages",
    "linearity",
    "positioners",
    "temperatures",
)


def _tables() -> "dict[str, TableSpec]":
    import importlib

    specs = [importlib.import_module(f"schemas.{name}").SPEC for name in _TABLE_MODULES]
    return {spec.stem: spec for spec in specs}


def __getattr__(name: str) -> object:
    """The lazy names of the module docstring (PEP 562)."""
    if name == "TABLES":
        tables = _tables()
        globals()["TABLES"] = tables  # later look-ups are plain attribute reads
        return tables
    if name in ("TableSpec", "human_rule_name"):
        from schemas import _spec

        return getattr(_spec, name)
    raise AttributeError(f"module 'schemas' has no attribute {name!r}")


__all__ = [
    "ID_PATTERN",
    "ID_PATTERN_TEXT",
    "MAX_TEXT_LENGTH",
    "TABLES",
    "TableSpec",
    "human_rule_name",
]
