"""calibration/plane.csv: the calibration plane at pose 0 in CPCS (dataset.md, method.md §2).

n · p + d = 0 at any non-zero scale (ingest divides by ‖n‖). One row, or one row per station with
a ``sensor_id`` column.
"""

import dataframely as dy
import polars as pl

from schemas._spec import ID_PATTERN, TableSpec, finite_float, normal_is_nonzero

UNITS = {"sensor_id": "id", "nx": "-", "ny": "-", "nz": "-", "d_mm": "mm"}


class PlaneSchema(dy.Schema):
    """Columns after ingest; ``sensor_id`` is null for a plane shared by all stations."""

    sensor_id = dy.String(nullable=True, regex=ID_PATTERN)
    nx = finite_float()
    ny = finite_float()
    nz = finite_float()
    d_mm = finite_float()

    @dy.rule()
    def normal_nonzero(cls) -> pl.Expr:
        """(nx, ny, nz) is not the zero vector."""
        return normal_is_nonzero()


SPEC = TableSpec(
    stem="calibration/plane",
    schema=PlaneSchema,
    units=UNITS,
    optional={"sensor_id": None},
    key=("sensor_id",),
    rule_names={"normal_nonzero": "normal (nx, ny, nz) is zero"},
)
