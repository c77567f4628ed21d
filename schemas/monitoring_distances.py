"""monitoring/distances.csv: the online monitoring stream (dataset.md, method.md §6).

The file's ``time`` column is an ISO-8601 timestamp or seconds (float); ingest turns it into
``time_s`` [s] (seconds since 1970-01-01 UTC for timestamps; naive timestamps are read as UTC).
(sensor_id, time) is unique.
"""

import dataframely as dy

from schemas._spec import TableSpec, finite_float, identifier

UNITS = {"sensor_id": "id", "time_s": "s", "delta_mm": "mm"}


class MonitoringDistancesSchema(dy.Schema):
    """Columns after ingest."""

    sensor_id = identifier()
    time_s = finite_float()
    delta_mm = finite_float()


SPEC = TableSpec(
    stem="monitoring/distances",
    schema=MonitoringDistancesSchema,
    units=UNITS,
    key=("sensor_id", "time_s"),
    time_columns={"time": "time_s"},
    rule_names={"time_s|nullability": "time is missing"},
)
