"""calibration/poses.csv: the pose–distance log (dataset.md, method.md §2).

One row per sample: the hexapod pose (α, β, γ [deg] applied before l, m, n [mm]) and the sensor's
reading δ [mm] at that pose. ``repeat`` is optional (default 0); (sensor_id, repeat, sample) is
unique.
"""

import dataframely as dy

from schemas._spec import TableSpec, finite_float, identifier

UNITS = {
    "sensor_id": "id",
    "repeat": "-",
    "sample": "-",
    "alpha_deg": "deg",
    "beta_deg": "deg",
    "gamma_deg": "deg",
    "l_mm": "mm",
    "m_mm": "mm",
    "n_mm": "mm",
    "delta_mm": "mm",
}

ANGLE_COLUMNS = ("alpha_deg", "beta_deg", "gamma_deg")
TRANSLATION_COLUMNS = ("l_mm", "m_mm", "n_mm")


class PosesSchema(dy.Schema):
    """Columns after ingest (``repeat`` filled with 0 when the file has none)."""

    sensor_id = identifier()
    repeat = dy.Int64(nullable=False, min=0)
    # "sample" would shadow dy.Schema.sample(); the alias keeps the file's column name.
    sample_index = dy.Int64(nullable=False, min=0, alias="sample")
    alpha_deg = finite_float()
    beta_deg = finite_float()
    gamma_deg = finite_float()
    l_mm = finite_float()
    m_mm = finite_float()
    n_mm = finite_float()
    delta_mm = finite_float()


SPEC = TableSpec(
    stem="calibration/poses",
    schema=PosesSchema,
    units=UNITS,
    optional={"repeat": 0},
    key=("sensor_id", "repeat", "sample"),
    rule_names={"repeat|min": "repeat is negative", "sample|min": "sample is negative"},
)
