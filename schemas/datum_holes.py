"""calibration/datum_holes.csv: datum holes on the end effector, CPCS (method.md §5)."""

import dataframely as dy

from schemas._spec import TableSpec, finite_float, identifier

UNITS = {"hole_id": "id", "x_mm": "mm", "y_mm": "mm", "z_mm": "mm"}


class DatumHolesSchema(dy.Schema):
    """One row per hole, hole_id unique."""

    hole_id = identifier()
    x_mm = finite_float()
    y_mm = finite_float()
    z_mm = finite_float()


SPEC = TableSpec(
    stem="calibration/datum_holes",
    schema=DatumHolesSchema,
    units=UNITS,
    key=("hole_id",),
)
