"""positioners.csv (optional, dataset root): the WCS point whose motion each positioner reports.

One row per positioner (the names of sensors.csv ``positioner``); a positioner without a row
reports the motion of the centroid of its sensors' measured points (docs/method.md §9).
"""

import dataframely as dy

from schemas._spec import MAX_TEXT_LENGTH, TableSpec, finite_float

UNITS = {"positioner": "-", "ref_x_mm": "mm", "ref_y_mm": "mm", "ref_z_mm": "mm"}


class PositionersSchema(dy.Schema):
    """Columns after ingest."""

    positioner = dy.String(nullable=False, min_length=1, max_length=MAX_TEXT_LENGTH)
    ref_x_mm = finite_float()
    ref_y_mm = finite_float()
    ref_z_mm = finite_float()


SPEC = TableSpec(
    stem="positioners",
    schema=PositionersSchema,
    units=UNITS,
    key=("positioner",),
    rule_names={
        "positioner|max_length": f"positioner is longer than {MAX_TEXT_LENGTH} characters",
        "positioner|min_length": "positioner is empty",
    },
)
