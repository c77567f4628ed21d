"""One module per table of dataset.md: columns, dtypes, units and row rules (dataframely).

Each module exposes ``SPEC`` (a :class:`schemas._spec.TableSpec`), its dataframely schema class and
``UNITS``. :data:`TABLES` maps a table's stem (``calibration/poses``) to its spec.
"""

from schemas import (
    datum_holes,
    linearity,
    monitoring_distances,
    plane,
    plane_points,
    poses,
    positioners,
    sensors,
    stages,
    temperatures,
    tracker_holes,
    validation_planes,
    validation_readings,
)
from schemas._spec import ID_PATTERN, ID_PATTERN_TEXT, TableSpec, human_rule_name

TABLES: dict[str, TableSpec] = {
    module.SPEC.stem: module.SPEC
    for module in (
        sensors,
        poses,
        plane,
        plane_points,
        datum_holes,
        tracker_holes,
        validation_planes,
        validation_readings,
        monitoring_distances,
        stages,
        linearity,
        positioners,
        temperatures,
    )
}

__all__ = ["ID_PATTERN", "ID_PATTERN_TEXT", "TABLES", "TableSpec", "human_rule_name"]
