"""monitoring/stages.csv: assembly stages, in order, not overlapping (dataset.md, method.md §6).

``start`` and ``end`` have the same time type as monitoring/distances.csv's ``time``; ingest turns
them into ``start_s``/``end_s`` [s]. Stages are structural: a bad stage row is an input error, not
a quarantined row.
"""

import dataframely as dy
import polars as pl

from schemas._spec import MAX_TEXT_LENGTH, TableSpec, finite_float

UNITS = {"stage": "-", "start_s": "s", "end_s": "s"}


class StagesSchema(dy.Schema):
    """Columns after ingest."""

    stage = dy.String(nullable=False, min_length=1, max_length=MAX_TEXT_LENGTH)
    start_s = finite_float()
    end_s = finite_float()

    @dy.rule()
    def ends_after_start(cls) -> pl.Expr:
        """A stage has a positive duration."""
        return pl.col("end_s") > pl.col("start_s")


SPEC = TableSpec(
    stem="monitoring/stages",
    schema=StagesSchema,
    units=UNITS,
    key=("stage",),
    time_columns={"start": "start_s", "end": "end_s"},
    rule_names={
        "ends_after_start": "end is not after start",
        "start_s|nullability": "start is missing",
        "end_s|nullability": "end is missing",
        "stage|max_length": f"stage is longer than {MAX_TEXT_LENGTH} characters",
    },
)
