"""calibration/plane_points.csv: raw CMM points on the calibration plane at pose 0, CPCS.

The plane is fitted by least squares (``pipelines.geometry.fit_plane``), per station when a
``sensor_id`` column is given. Point clouds (``plane_points.ply|pcd|xyz``) carry the same content.
"""

import dataframely as dy

from schemas._spec import ID_PATTERN, TableSpec, finite_float

UNITS = {"sensor_id": "id", "x_mm": "mm", "y_mm": "mm", "z_mm": "mm"}


class PlanePointsSchema(dy.Schema):
    """Columns after ingest; ``sensor_id`` is null for points shared by all stations."""

    sensor_id = dy.String(nullable=True, regex=ID_PATTERN)
    x_mm = finite_float()
    y_mm = finite_float()
    z_mm = finite_float()


SPEC = TableSpec(
    stem="calibration/plane_points",
    schema=PlanePointsSchema,
    units=UNITS,
    optional={"sensor_id": None},
)
