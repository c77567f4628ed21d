"""validation/readings.csv: readings taken at the validation planes (dataset.md, method.md §7).

One or more readings δ [mm] per (sensor_id, pose_id); the pair must exist in validation/planes.csv
and δ must lie in the sensor's window (checked in iotools).
"""

import dataframely as dy

from schemas._spec import TableSpec, finite_float, identifier

UNITS = {"sensor_id": "id", "pose_id": "id", "delta_mm": "mm"}


class ValidationReadingsSchema(dy.Schema):
    """Columns after ingest."""

    sensor_id = identifier()
    pose_id = identifier()
    delta_mm = finite_float()


SPEC = TableSpec(stem="validation/readings", schema=ValidationReadingsSchema, units=UNITS)
