"""validation/planes.csv: CMM-measured planes of the accuracy test, CPCS (dataset.md, method.md §7).

n · p + d = 0 at any non-zero scale; ingest divides by ‖n‖. (sensor_id, pose_id) is unique.
"""

import dataframely as dy
import polars as pl

from schemas._spec import TableSpec, finite_float, identifier, normal_is_nonzero

UNITS = {"sensor_id": "id", "pose_id": "id", "nx": "-", "ny": "-", "nz": "-", "d_mm": "mm"}


class ValidationPlanesSchema(dy.Schema):
    """Columns after ingest (normalised: ‖n‖ = 1)."""

    sensor_id = identifier()
    pose_id = identifier()
    nx = finite_float()
    ny = finite_float()
    nz = finite_float()
    d_mm = finite_float()

    @dy.rule()
    def normal_nonzero(cls) -> pl.Expr:
        """(nx, ny, nz) is not the zero vector."""
        return normal_is_nonzero()


SPEC = TableSpec(
    stem="validation/planes",
    schema=ValidationPlanesSchema,
    units=UNITS,
    key=("sensor_id", "pose_id"),
    rule_names={"normal_nonzero": "normal (nx, ny, nz) is zero"},
)
