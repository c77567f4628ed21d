"""The table specs of schemas/: every dataset.md table, units on every column, rules that bite."""

import dataframely as dy
import polars as pl
import pytest

import schemas
from schemas import TABLES, human_rule_name
from schemas.poses import PosesSchema
from schemas.sensors import SensorsSchema

DATASET_TABLES = {
    "calibration/linearity",
    "sensors",
    "calibration/poses",
    "calibration/plane",
    "calibration/plane_points",
    "calibration/datum_holes",
    "tracker/datum_holes",
    "validation/planes",
    "validation/readings",
    "monitoring/distances",
    "monitoring/stages",
    "monitoring/temperatures",
    "positioners",
}
KNOWN_UNITS = {"mm", "deg", "s", "-", "id", "µm", "rad", "1/K", "µm/K", "°C"}


def test_every_dataset_table_has_a_spec() -> None:
    assert set(TABLES) == DATASET_TABLES


@pytest.mark.parametrize("stem", sorted(DATASET_TABLES))
def test_units_keys_and_optionals_name_real_columns(stem: str) -> None:
    spec = TABLES[stem]
    assert set(spec.units) == set(spec.columns)
    assert set(spec.units.values()) <= KNOWN_UNITS
    for column, unit in spec.units.items():
        suffix = {"mm": "_mm", "deg": "_deg", "s": "_s"}.get(unit)
        if suffix:
            assert column.endswith(suffix), f"{stem}.{column} is in {unit} but its name says not"
    assert set(spec.key) <= set(spec.columns)
    file_columns = {spec.time_columns.get(c, c) for c in spec.optional}
    assert set(spec.optional) <= set(spec.columns) | file_columns


def test_poses_columns_and_dtypes() -> None:
    spec = TABLES["calibration/poses"]
    assert spec.columns == [
        "sensor_id", "repeat", "sample", "alpha_deg", "beta_deg", "gamma_deg",
        "l_mm", "m_mm", "n_mm", "delta_mm",
    ]  # fmt: skip
    assert spec.dtypes["sample"] == pl.Int64 and spec.dtypes["delta_mm"] == pl.Float64
    assert spec.key == ("sensor_id", "repeat", "sample")
    assert spec.required_file_columns == [c for c in spec.columns if c != "repeat"]


def test_distances_read_time_as_time_s() -> None:
    spec = TABLES["monitoring/distances"]
    assert spec.required_file_columns == ["sensor_id", "time", "delta_mm"]
    assert spec.units["time_s"] == "s"


def _failures(schema: type[dy.Schema], frame: pl.DataFrame) -> dict[str, int]:
    _, failure = schema.filter(frame, cast=True)
    return failure.counts()


def test_pose_rules() -> None:
    frame = pl.DataFrame(
        {
            "sensor_id": ["S1", "S 1", "S1", "S1"],
            "repeat": [0, 0, -1, 0],
            "sample": [0, 1, 2, 3],
            **{
                c: [0.0] * 4 for c in ("alpha_deg", "beta_deg", "gamma_deg", "l_mm", "m_mm", "n_mm")
            },
            "delta_mm": [1.0, 1.0, 1.0, float("nan")],
        }
    )
    assert _failures(PosesSchema, frame) == {
        "sensor_id|regex": 1,
        "repeat|min": 1,
        "delta_mm|nan": 1,
    }


def test_sensor_rules() -> None:
    frame = pl.DataFrame(
        {
            "sensor_id": ["A", "B", "C", "D", "E", "F"],
            "positioner": ["p", None, "p", "p", "p", "p"],
            "range_min_mm": [0.5, 4.0, 0.5, 0.5, 0.5, 0.5],
            "range_max_mm": [4.5, 1.0, 4.5, 4.5, 4.5, 4.5],
            "o_x_mm": [None, None, 1.0, None, None, None],
            "o_y_mm": [None] * 6,
            "o_z_mm": [None] * 6,
            "t_x": [None] * 6,
            "t_y": [None] * 6,
            "t_z": [None] * 6,
            "target_nx": [None, None, None, 1.0, None, None],
            "target_ny": [None] * 6,
            "target_nz": [None] * 6,
            "target_u_rad": [None] * 6,
            "temp_probe": [None, None, None, None, "T1", None],
            "cte_per_k": [None, None, None, None, 23e-6, None],
            "working_delta_mm": [2.0, None, None, None, None, 5.0],
            "lever_mm": [None] * 6,
            "zero_drift_um_per_k": [None] * 6,
        },
        schema_overrides={
            c: pl.Float64
            for c in (
                *schemas.sensors.NOMINAL_COLUMNS,
                *schemas.sensors.TARGET_COLUMNS,
                "target_u_rad",
                "cte_per_k",
                "lever_mm",
                "zero_drift_um_per_k",
                "working_delta_mm",
            )
        }
        | {"temp_probe": pl.String},
    )
    assert _failures(SensorsSchema, frame) == {
        "range_order": 1,
        "nominal_complete": 1,
        "target_complete": 1,
        "thermal_complete": 1,
        "working_delta_in_window": 1,
    }


@pytest.mark.parametrize(
    ("stem", "rule", "name"),
    [
        ("calibration/poses", "delta_mm|nan", "delta_mm is NaN"),
        ("calibration/poses", "delta_mm|nullability", "delta_mm is missing"),
        ("calibration/poses", "l_mm|inf", "l_mm is infinite"),
        ("calibration/poses", "sample|min", "sample is negative"),
        (
            "calibration/poses",
            "sensor_id|regex",
            "sensor_id is not of the form [A-Za-z0-9._-]+ not starting with '-'",
        ),
        ("sensors", "range_order", "range_min_mm >= range_max_mm"),
        ("tracker/datum_holes", "u_mm|min_exclusive", "u_mm is not positive"),
        ("monitoring/distances", "time_s|nullability", "time is missing"),
        ("monitoring/stages", "ends_after_start", "end is not after start"),
    ],
)
def test_rule_names_are_human(stem: str, rule: str, name: str) -> None:
    assert TABLES[stem].rule_name(rule) == name


def test_generic_bound_name() -> None:
    class Bounded(dy.Schema):
        x_mm = dy.Float64(nullable=False, max=3.0)

    assert human_rule_name(Bounded, "x_mm|max") == "x_mm > 3.0"
    assert TABLES["calibration/poses"].name == "poses"
