"""calibration/linearity.csv (optional): each sensor's linearity error from its calibration sheet.

Rows (sensor_id, delta_mm, error_um): the vendor's reading error e = reading − true distance [µm]
at reading δ [mm]. Before every method the readings of that sensor are corrected by the
piecewise-linear interpolation of the table, δ_true = δ − e(δ) (constant beyond its ends), and
run.json records which sensors were corrected. A sensor needs at least two distinct δ (checked
in iotools).
"""

import dataframely as dy

from schemas._spec import TableSpec, finite_float, identifier

UNITS = {"sensor_id": "id", "delta_mm": "mm", "error_um": "µm"}


class LinearitySchema(dy.Schema):
    """Columns after ingest."""

    sensor_id = identifier()
    delta_mm = finite_float()
    error_um = finite_float()


SPEC = TableSpec(
    stem="calibration/linearity",
    schema=LinearitySchema,
    units=UNITS,
    key=("sensor_id", "delta_mm"),
)
