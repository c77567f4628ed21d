"""tracker/datum_holes.csv: the datum holes measured by the laser tracker in WCS, per station.

(dataset.md, method.md §5.) ``u_mm`` is the optional standard uncertainty of a point [mm]; the
registration weights each hole by 1/u². (sensor_id, hole_id) is unique; every hole_id must also be
in calibration/datum_holes.csv and every sensor_id in sensors.csv (checked in iotools).
"""

import dataframely as dy

from schemas._spec import TableSpec, finite_float, identifier

UNITS = {
    "sensor_id": "id",
    "hole_id": "id",
    "x_mm": "mm",
    "y_mm": "mm",
    "z_mm": "mm",
    "u_mm": "mm",
}


class TrackerHolesSchema(dy.Schema):
    """Columns after ingest; ``u_mm`` is null where not given."""

    sensor_id = identifier()
    hole_id = identifier()
    x_mm = finite_float()
    y_mm = finite_float()
    z_mm = finite_float()
    u_mm = dy.Float64(nullable=True, allow_nan=False, allow_inf=False, min_exclusive=0.0)


SPEC = TableSpec(
    stem="tracker/datum_holes",
    schema=TrackerHolesSchema,
    units=UNITS,
    optional={"u_mm": None},
    key=("sensor_id", "hole_id"),
    rule_names={"u_mm|min_exclusive": "u_mm is not positive"},
)
