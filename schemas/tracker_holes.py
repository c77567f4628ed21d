"""tracker/datum_holes.csv: the datum holes measured by the laser tracker in WCS, per station.

(dataset.md, method.md §5.) ``u_mm`` is the optional standard uncertainty of a point [mm]; the
registration weights each hole by 1/u². ``u_x_mm, u_y_mm, u_z_mm`` are optional per-axis standard
uncertainties (WCS axes, e.g. from USMN or SpatialAnalyzer) [mm]; given for a hole (all three)
they win over ``u_mm`` and weight each residual component by 1/u_a² (generalised least squares);
``corr_xy, corr_xz, corr_yz`` (optional, in (−1, 1)) correlate the axes: Σ = D C D.
(sensor_id, hole_id) is unique; every hole_id must also be in calibration/datum_holes.csv and
every sensor_id in sensors.csv (checked in iotools). The same table may come from a
SpatialAnalyzer ASCII export (dataset.toml ``[tracker] format = "sa-ascii"``,
pipelines.iotools.sa_ascii).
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
    "u_x_mm": "mm",
    "u_y_mm": "mm",
    "u_z_mm": "mm",
    "corr_xy": "-",
    "corr_xz": "-",
    "corr_yz": "-",
}

PER_AXIS_U = ("u_x_mm", "u_y_mm", "u_z_mm")


def _correlation() -> dy.Float64:
    return dy.Float64(
        nullable=True, allow_nan=False, allow_inf=False, min_exclusive=-1.0, max_exclusive=1.0
    )


def _positive_u() -> dy.Float64:
    return dy.Float64(nullable=True, allow_nan=False, allow_inf=False, min_exclusive=0.0)


class TrackerHolesSchema(dy.Schema):
    """Columns after ingest; ``u_mm`` is null where not given."""

    sensor_id = identifier()
    hole_id = identifier()
    x_mm = finite_float()
    y_mm = finite_float()
    z_mm = finite_float()
    u_mm = _positive_u()
    u_x_mm = _positive_u()
    u_y_mm = _positive_u()
    u_z_mm = _positive_u()
    corr_xy = _correlation()
    corr_xz = _correlation()
    corr_yz = _correlation()


SPEC = TableSpec(
    stem="tracker/datum_holes",
    schema=TrackerHolesSchema,
    units=UNITS,
    optional={
        "u_mm": None,
        "u_x_mm": None,
        "u_y_mm": None,
        "u_z_mm": None,
        "corr_xy": None,
        "corr_xz": None,
        "corr_yz": None,
    },
    key=("sensor_id", "hole_id"),
    rule_names={
        "u_mm|min_exclusive": "u_mm is not positive",
        "u_x_mm|min_exclusive": "u_x_mm is not positive",
        "u_y_mm|min_exclusive": "u_y_mm is not positive",
        "u_z_mm|min_exclusive": "u_z_mm is not positive",
        **{
            f"corr_{axes}|{bound}": f"corr_{axes} is not between -1 and 1"
            for axes in ("xy", "xz", "yz")
            for bound in ("min_exclusive", "max_exclusive")
        },
    },
)
