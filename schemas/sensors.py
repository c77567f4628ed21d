"""sensors.csv: the sensor registry (dataset.md).

One row per sensor. ``range_min_mm``/``range_max_mm`` are the measurable window [mm] (method.md §4:
readings outside it are excluded); the nominal O/t columns are an optional starting guess in CPCS;
``working_delta_mm`` (optional) the reading at which the sensor works, where its monitored point
P = O + δ_w t is judged.
"""

import dataframely as dy
import polars as pl

from schemas._spec import ID_PATTERN, MAX_TEXT_LENGTH, TableSpec, finite_float, identifier

UNITS = {
    "sensor_id": "id",
    "positioner": "-",
    "range_min_mm": "mm",
    "range_max_mm": "mm",
    "o_x_mm": "mm",
    "o_y_mm": "mm",
    "o_z_mm": "mm",
    "t_x": "-",
    "t_y": "-",
    "t_z": "-",
    "target_nx": "-",
    "target_ny": "-",
    "target_nz": "-",
    "target_u_rad": "rad",
    "temp_probe": "id",
    "cte_per_k": "1/K",
    "lever_mm": "mm",
    "zero_drift_um_per_k": "µm/K",
    "working_delta_mm": "mm",
}

NOMINAL_COLUMNS = ("o_x_mm", "o_y_mm", "o_z_mm", "t_x", "t_y", "t_z")
#: The target face's WCS normal (docs/method.md §9; default −t).
TARGET_COLUMNS = ("target_nx", "target_ny", "target_nz")
#: The thermal model of the sensor's bracket and probe (docs/method.md §9).
THERMAL_COLUMNS = ("temp_probe", "cte_per_k", "lever_mm", "zero_drift_um_per_k")


class SensorsSchema(dy.Schema):
    """Columns after ingest; the nominal O/t columns are null where not given."""

    sensor_id = identifier()
    positioner = dy.String(nullable=True, max_length=MAX_TEXT_LENGTH)
    range_min_mm = finite_float()
    range_max_mm = finite_float()
    o_x_mm = dy.Float64(nullable=True)
    o_y_mm = dy.Float64(nullable=True)
    o_z_mm = dy.Float64(nullable=True)
    t_x = dy.Float64(nullable=True)
    t_y = dy.Float64(nullable=True)
    t_z = dy.Float64(nullable=True)
    target_nx = dy.Float64(nullable=True)
    target_ny = dy.Float64(nullable=True)
    target_nz = dy.Float64(nullable=True)
    target_u_rad = dy.Float64(nullable=True, min=0.0, allow_inf=False)
    temp_probe = dy.String(nullable=True, regex=ID_PATTERN)
    cte_per_k = dy.Float64(nullable=True, allow_nan=False, allow_inf=False)
    lever_mm = dy.Float64(nullable=True, allow_nan=False, allow_inf=False)
    zero_drift_um_per_k = dy.Float64(nullable=True, allow_nan=False, allow_inf=False)
    working_delta_mm = dy.Float64(nullable=True)

    @dy.rule()
    def range_order(cls) -> pl.Expr:
        """The window is not empty."""
        return pl.col("range_min_mm") < pl.col("range_max_mm")

    @dy.rule()
    def nominal_complete(cls) -> pl.Expr:
        """Nominal O/t are given for all six columns or for none, and are finite."""
        given = pl.sum_horizontal(pl.col(c).is_not_null().cast(pl.Int32) for c in NOMINAL_COLUMNS)
        finite = pl.all_horizontal(pl.col(c).is_finite().fill_null(True) for c in NOMINAL_COLUMNS)
        return ((given == 0) | (given == len(NOMINAL_COLUMNS))) & finite

    @dy.rule()
    def nominal_direction_nonzero(cls) -> pl.Expr:
        """A nominal t, when given, is not the zero vector."""
        norm2 = pl.col("t_x") ** 2 + pl.col("t_y") ** 2 + pl.col("t_z") ** 2
        return norm2.is_null() | (norm2 > 0)

    @dy.rule()
    def target_complete(cls) -> pl.Expr:
        """A target normal is given with all three components or none, finite and not zero."""
        given = pl.sum_horizontal(pl.col(c).is_not_null().cast(pl.Int32) for c in TARGET_COLUMNS)
        norm2 = sum((pl.col(c) ** 2 for c in TARGET_COLUMNS), pl.lit(0.0))
        return (given == 0) | ((given == len(TARGET_COLUMNS)) & norm2.is_finite() & (norm2 > 0))

    @dy.rule()
    def thermal_complete(cls) -> pl.Expr:
        """A temperature probe needs cte_per_k and lever_mm."""
        return pl.col("temp_probe").is_null() | (
            pl.col("cte_per_k").is_not_null() & pl.col("lever_mm").is_not_null()
        )

    @dy.rule()
    def working_delta_in_window(cls) -> pl.Expr:
        """The working reading, when given, is finite and inside the measurable window."""
        value = pl.col("working_delta_mm")
        inside = (
            value.is_finite()
            & (value >= pl.col("range_min_mm"))
            & (value <= pl.col("range_max_mm"))
        )
        return value.is_null() | inside


SPEC = TableSpec(
    stem="sensors",
    schema=SensorsSchema,
    units=UNITS,
    optional={
        "positioner": "",
        **dict.fromkeys(NOMINAL_COLUMNS),
        **dict.fromkeys(TARGET_COLUMNS),
        "target_u_rad": None,
        **dict.fromkeys(THERMAL_COLUMNS),
        "working_delta_mm": None,
    },
    key=("sensor_id",),
    rule_names={
        "range_order": "range_min_mm >= range_max_mm",
        "nominal_complete": "nominal o_*/t_* incomplete or not finite",
        "nominal_direction_nonzero": "nominal t is zero",
        "target_complete": "target_n* incomplete, not finite or zero",
        "thermal_complete": "temp_probe without cte_per_k and lever_mm",
        "working_delta_in_window": "working_delta_mm outside [range_min_mm, range_max_mm]",
        "positioner|max_length": f"positioner is longer than {MAX_TEXT_LENGTH} characters",
    },
)
