"""monitoring/temperatures.csv (optional): bracket temperatures during the monitoring
(docs/method.md §9).

``time`` has the same conventions as monitoring/distances.csv (ISO-8601 or seconds; ingest turns
it into ``time_s`` [s]). A sensor names its probe in sensors.csv ``temp_probe``. (probe_id, time)
is unique.
"""

import dataframely as dy

from schemas._spec import TableSpec, finite_float, identifier

UNITS = {"probe_id": "id", "time_s": "s", "temp_c": "°C"}


class TemperaturesSchema(dy.Schema):
    """Columns after ingest."""

    probe_id = identifier()
    time_s = finite_float()
    temp_c = finite_float(min=-273.15)


SPEC = TableSpec(
    stem="monitoring/temperatures",
    schema=TemperaturesSchema,
    units=UNITS,
    key=("probe_id", "time_s"),
    time_columns={"time": "time_s"},
    rule_names={"time_s|nullability": "time is missing"},
)
