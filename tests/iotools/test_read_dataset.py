"""read_dataset on small hand-made datasets: the happy path, InputError texts, quarantine counts."""

import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest

from pipelines.errors import InputError
from pipelines.geometry import rotation_matrices, transport_plane
from pipelines.iotools import dataset_content_hash, read_dataset

MakeDataset = Callable[..., Path]
Kit = Any
ATOL_MM = 1e-9  # readings are written with 9 decimals: 1 pm


def test_happy_path_reads_every_table(make_dataset: MakeDataset) -> None:
    ds = read_dataset(make_dataset())
    assert ds.manifest.dataset_id == "tiny"
    assert ds.manifest.bins == 5
    assert ds.manifest.epsilon_mm is None
    assert list(ds.sensors) == ["S1", "S2"]
    assert ds.sensors["S1"].positioner == "SP 1"
    assert ds.sensors["S1"].range_mm == (0.5, 4.5)
    assert ds.sensors["S1"].nominal_origin_mm is None
    assert ds.poses.height == 36
    assert ds.poses.schema["repeat"] == pl.Int64
    assert ds.poses.schema["delta_mm"] == pl.Float64
    assert ds.poses["line"].to_list() == list(range(2, 38))
    assert ds.quarantine == ()
    assert ds.warnings == ()
    # plane.csv "0,0,2,-56" is normalised to z = 28 mm
    np.testing.assert_allclose(ds.plane_for("S1").normal, [0.0, 0.0, 1.0])
    assert ds.plane_for("S2").offset_mm == pytest.approx(-28.0)
    assert ds.holes_cpcs is not None and ds.holes_cpcs.height == 4
    assert ds.holes_wcs is not None and ds.holes_wcs.height == 8
    assert ds.validation_readings is not None and ds.validation_readings.height == 3
    assert ds.monitoring_distances is not None
    assert ds.monitoring_distances["time_s"].to_list()[:2] == [0.0, 1.0]
    assert ds.time_kind == "seconds"
    assert ds.stages is not None
    assert [(s.name, s.start_s, s.end_s) for s in ds.stages] == [
        ("Prewrite", 0.0, 1.5),
        ("Join", 1.5, 3.0),
    ]


def test_poses_reproduce_the_forward_model(kit: Kit, make_dataset: MakeDataset) -> None:
    """Known truth: the readings satisfy Eq. 15 for the true (O, t) of each sensor."""
    ds = read_dataset(make_dataset())
    for sid, (origin, direction) in kit.TRUTH.items():
        run = ds.poses.filter(pl.col("sensor_id") == sid)
        angles = np.deg2rad(run.select("alpha_deg", "beta_deg", "gamma_deg").to_numpy())
        normals, offsets = transport_plane(
            ds.plane_for(sid),
            rotation_matrices(angles),
            run.select("l_mm", "m_mm", "n_mm").to_numpy(),
        )
        t = direction / np.linalg.norm(direction)
        points = origin + run["delta_mm"].to_numpy()[:, None] * t
        residual = np.einsum("ij,ij->i", normals, points) + offsets
        np.testing.assert_allclose(residual, 0.0, atol=ATOL_MM)


def test_content_hash_matches_the_cheap_function(kit: Kit, make_dataset: MakeDataset) -> None:
    root = make_dataset()
    ds = read_dataset(root)
    assert ds.content_hash == dataset_content_hash(root)
    assert ds.content_hash.startswith("sha256:") and len(ds.content_hash) == 7 + 64
    assert set(ds.files) == set(kit.base_files())


def test_missing_sensors_csv(make_dataset: MakeDataset) -> None:
    with pytest.raises(InputError, match=r"^file sensors\.csv: required file is missing"):
        read_dataset(make_dataset(**{"sensors.csv": None}))


def test_missing_manifest(make_dataset: MakeDataset) -> None:
    with pytest.raises(InputError, match=r"^file dataset\.toml: required file is missing"):
        read_dataset(make_dataset(**{"dataset.toml": None}))


def test_missing_column_names_file_and_column(kit: Kit, make_dataset: MakeDataset) -> None:
    text = kit.base_files()["calibration/poses.csv"]
    lines = [",".join(line.split(",")[:-1]) for line in text.splitlines()]
    root = make_dataset(**{"calibration/poses.csv": "\n".join(lines) + "\n"})
    with pytest.raises(
        InputError,
        match=r"^file calibration/poses\.csv, column 'delta_mm': required column is missing "
        r"\(the file has: sensor_id, repeat, sample, alpha_deg",
    ):
        read_dataset(root)


def test_text_in_float_column_names_the_first_offending_line(
    kit: Kit, make_dataset: MakeDataset
) -> None:
    rows = kit.pose_rows("S1")
    rows[4] = rows[4].rsplit(",", 1)[0] + ",2.1x"
    rows[7] = rows[7].rsplit(",", 1)[0] + ",abc"
    root = make_dataset(**{"calibration/poses.csv": "\n".join([kit.POSE_HEADER, *rows]) + "\n"})
    with pytest.raises(InputError) as info:
        read_dataset(root)
    # header = line 1, rows[0] = line 2, rows[4] = line 6
    assert str(info.value) == (
        "file calibration/poses.csv, column 'delta_mm', line 6: '2.1x' is not a number"
    )
    assert (info.value.file, info.value.column, info.value.line) == (
        "calibration/poses.csv",
        "delta_mm",
        6,
    )


def test_text_in_integer_column(kit: Kit, make_dataset: MakeDataset) -> None:
    rows = kit.pose_rows("S1")
    rows[0] = rows[0].replace("S1,0,0,", "S1,0,1.5,", 1)
    root = make_dataset(**{"calibration/poses.csv": "\n".join([kit.POSE_HEADER, *rows]) + "\n"})
    with pytest.raises(
        InputError,
        match=r"^file calibration/poses\.csv, column 'sample', line 2: "
        r"'1\.5' is not a whole number$",
    ):
        read_dataset(root)


@pytest.mark.parametrize("content", ["", b"", "\n\n"])
def test_empty_file(make_dataset: MakeDataset, content: str | bytes) -> None:
    with pytest.raises(
        InputError,
        match=r"^file calibration/poses\.csv: the file is empty: expected a header row",
    ):
        read_dataset(make_dataset(**{"calibration/poses.csv": content}))


def test_header_only_poses_ingest_with_no_samples(kit: Kit, make_dataset: MakeDataset) -> None:
    ds = read_dataset(make_dataset(**{"calibration/poses.csv": kit.POSE_HEADER + "\n"}))
    assert ds.poses.height == 0
    assert list(ds.sensors) == ["S1", "S2"]


def test_ragged_row_names_its_line(make_dataset: MakeDataset) -> None:
    text = "sensor_id,positioner,range_min_mm,range_max_mm\nS1,SP 1,0.5,4.5\nS2,SP 2,0.5,4.5,9\n"
    with pytest.raises(
        InputError, match=r"^file sensors\.csv, line 3: row has 5 fields, the header has 4$"
    ):
        read_dataset(make_dataset(**{"sensors.csv": text}))


def test_duplicate_header_column(make_dataset: MakeDataset) -> None:
    text = "sensor_id,positioner,range_min_mm,range_min_mm\nS1,SP 1,0.5,4.5\n"
    with pytest.raises(
        InputError,
        match=r"^file sensors\.csv, column 'range_min_mm', line 1: column appears twice",
    ):
        read_dataset(make_dataset(**{"sensors.csv": text}))


def test_not_utf8(make_dataset: MakeDataset) -> None:
    data = b"sensor_id,positioner,range_min_mm,range_max_mm\nS1,SP \xe91,0.5,4.5\n"
    with pytest.raises(InputError, match=r"^file sensors\.csv, line 2: not UTF-8 text"):
        read_dataset(make_dataset(**{"sensors.csv": data}))


def test_nan_readings_are_quarantined_and_the_other_sensor_is_intact(
    kit: Kit,
    make_dataset: MakeDataset,
) -> None:
    s1, s2 = kit.pose_rows("S1"), kit.pose_rows("S2")
    for i in (2, 5, 9):
        s1[i] = s1[i].rsplit(",", 1)[0] + ",NaN"
    root = make_dataset(**{"calibration/poses.csv": "\n".join([kit.POSE_HEADER, *s1, *s2]) + "\n"})
    ds = read_dataset(root)
    assert ds.quarantined() == {"delta_mm is NaN": 3}
    (entry,) = ds.quarantine
    assert entry.table == "calibration/poses.csv"
    assert entry.rows["line"].to_list() == [4, 7, 11]
    assert entry.rows["sample"].to_list() == [2, 5, 9]
    assert entry.file_name == "poses__delta_mm_is_nan.csv"
    assert ds.poses.filter(pl.col("sensor_id") == "S1").height == 15
    clean = read_dataset(make_dataset()).poses.filter(pl.col("sensor_id") == "S2")
    assert ds.poses.filter(pl.col("sensor_id") == "S2").equals(clean)


def test_empty_field_is_missing_not_nan(kit: Kit, make_dataset: MakeDataset) -> None:
    s1 = kit.pose_rows("S1")
    s1[0] = s1[0].rsplit(",", 1)[0] + ","
    root = make_dataset(**{"calibration/poses.csv": "\n".join([kit.POSE_HEADER, *s1]) + "\n"})
    assert read_dataset(root).quarantined() == {"delta_mm is missing": 1}


def test_infinite_value(kit: Kit, make_dataset: MakeDataset) -> None:
    s1 = kit.pose_rows("S1")
    fields = s1[3].split(",")
    fields[3] = "inf"  # alpha_deg
    s1[3] = ",".join(fields)
    root = make_dataset(**{"calibration/poses.csv": "\n".join([kit.POSE_HEADER, *s1]) + "\n"})
    ds = read_dataset(root)
    assert ds.quarantined() == {"alpha_deg is infinite": 1}
    assert ds.quarantine[0].rows["line"].to_list() == [5]


def test_exact_duplicates_keep_the_first(kit: Kit, make_dataset: MakeDataset) -> None:
    s1 = kit.pose_rows("S1")
    rows = [*s1[:6], s1[4], s1[4], *s1[6:], *kit.pose_rows("S2")]
    ds = read_dataset(
        make_dataset(**{"calibration/poses.csv": "\n".join([kit.POSE_HEADER, *rows]) + "\n"})
    )
    assert ds.quarantined() == {"duplicate (sensor_id, repeat, sample)": 2}
    assert ds.quarantine[0].rows["line"].to_list() == [8, 9]
    kept = ds.poses.filter((pl.col("sensor_id") == "S1") & (pl.col("sample") == 4))
    assert kept["line"].to_list() == [6]
    assert kept["delta_mm"].item() == pytest.approx(float(s1[4].rsplit(",", 1)[1]))


def test_conflicting_rows_refuse_the_key(kit: Kit, make_dataset: MakeDataset) -> None:
    """Two different rows for one key: which is right cannot be told, so every row of it goes."""
    s1 = kit.pose_rows("S1")
    dup = s1[4].rsplit(",", 1)[0] + ",3.999"
    rows = [*s1[:6], dup, dup, *s1[6:], *kit.pose_rows("S2")]
    ds = read_dataset(
        make_dataset(**{"calibration/poses.csv": "\n".join([kit.POSE_HEADER, *rows]) + "\n"})
    )
    assert ds.quarantined() == {"conflicting rows for (sensor_id, repeat, sample)": 3}
    assert ds.quarantine[0].rows["line"].to_list() == [6, 8, 9]
    assert ds.poses.filter((pl.col("sensor_id") == "S1") & (pl.col("sample") == 4)).is_empty()
    assert ds.warnings == (
        "calibration/poses.csv: 1 key(s) refused, their rows differ (S1/0/4); "
        "see quarantine 'conflicting rows for (sensor_id, repeat, sample)'",
    )


def test_conflicting_sensor_rows_fail_the_sensor(make_dataset: MakeDataset) -> None:
    sensors = (
        "sensor_id,positioner,range_min_mm,range_max_mm\n"
        "S1,SP 1,0.5,4.5\nS2,SP 2,0.5,4.5\nS2,SP 2,0.5,3.5\n"
    )
    ds = read_dataset(make_dataset(**{"sensors.csv": sensors}))
    assert list(ds.sensors) == ["S1"]
    assert ds.invalid_sensors == {
        "S2": "no valid row in sensors.csv (lines 3, 4: conflicting rows for sensor_id)"
    }


def test_conflicting_hole_rows_refuse_the_hole(make_dataset: MakeDataset) -> None:
    holes = "hole_id,x_mm,y_mm,z_mm\nH1,0,0,0\nH2,100,0,0\nH3,0,100,0\nH4,100,100,5\nH2,101,0,0\n"
    ds = read_dataset(make_dataset(**{"calibration/datum_holes.csv": holes}))
    assert ds.holes_cpcs is not None
    assert sorted(ds.holes_cpcs["hole_id"]) == ["H1", "H3", "H4"]
    assert ds.quarantined("calibration/datum_holes.csv") == {"conflicting rows for hole_id": 2}
    assert ds.quarantined("tracker/datum_holes.csv") == {
        "hole_id refused in calibration/datum_holes.csv (conflicting rows)": 2
    }


def test_unknown_sensor_id(kit: Kit, make_dataset: MakeDataset) -> None:
    s3 = [row.replace("S2,", "S3,", 1) for row in kit.pose_rows("S2")]
    rows = [*kit.pose_rows("S1"), *s3]
    ds = read_dataset(
        make_dataset(**{"calibration/poses.csv": "\n".join([kit.POSE_HEADER, *rows]) + "\n"})
    )
    assert ds.quarantined("calibration/poses.csv") == {"unknown sensor_id": 18}
    assert list(ds.sensors) == ["S1", "S2"]  # S2 has no data but is still listed
    assert ds.poses.filter(pl.col("sensor_id") == "S2").height == 0
    # S3 never vanishes: it is named, but not registered
    assert ds.invalid_sensors == {"S3": "not in sensors.csv, but named in calibration/poses.csv"}


def test_sensor_named_only_in_monitoring_is_invalid(make_dataset: MakeDataset) -> None:
    distances = "sensor_id,time,delta_mm\nS1,0.0,2.0\nS7,0.0,2.0\n"
    ds = read_dataset(make_dataset(**{"monitoring/distances.csv": distances}))
    assert ds.invalid_sensors == {"S7": "not in sensors.csv, but named in monitoring/distances.csv"}


def test_header_only_sensors_is_nothing_to_do(make_dataset: MakeDataset) -> None:
    sensors = "sensor_id,positioner,range_min_mm,range_max_mm\n"
    with pytest.raises(InputError, match=r"^nothing to do: sensors\.csv has no sensors$"):
        read_dataset(make_dataset(**{"sensors.csv": sensors}))


@pytest.mark.parametrize(
    ("row", "sensor_id", "reason"),
    [
        ("S2,SP 2,4.5,0.5", "S2", "line 3: range_min_mm >= range_max_mm"),
        ("S2,SP 2,NaN,4.5", "S2", "line 3: range_min_mm is NaN"),
        ("S/2,SP 2,0.5,4.5", "S/2", "line 3: sensor_id is not of the form"),
        ("S\\2,SP 2,0.5,4.5", "S\\2", "line 3: sensor_id is not of the form"),
        ("S\x002,SP 2,0.5,4.5", "S\x002", "line 3: sensor_id is not of the form"),
        ("Sü2,SP 2,0.5,4.5", "Sü2", "line 3: sensor_id is not of the form"),
        (" S2,SP 2,0.5,4.5", " S2", "line 3: sensor_id is not of the form"),
        ("=S2,SP 2,0.5,4.5", "=S2", "line 3: sensor_id is not of the form"),
        ("-S2,SP 2,0.5,4.5", "-S2", "line 3: sensor_id is not of the form"),
        (f"S2,{'p' * 10_001},0.5,4.5", "S2", "line 3: positioner is longer than 10000 characters"),
    ],
)
def test_a_sensor_row_that_breaks_a_rule_is_reported_not_dropped(
    make_dataset: MakeDataset, row: str, sensor_id: str, reason: str
) -> None:
    sensors = f"sensor_id,positioner,range_min_mm,range_max_mm\nS1,SP 1,0.5,4.5\n{row}\n"
    ds = read_dataset(make_dataset(**{"sensors.csv": sensors}))
    assert list(ds.sensors) == ["S1"]
    assert ds.invalid_sensors[sensor_id].startswith(f"no valid row in sensors.csv ({reason}")
    if sensor_id != "S2":  # the poses of S2 name a sensor without a registry row as well
        assert ds.invalid_sensors["S2"] == "not in sensors.csv, but named in calibration/poses.csv"


def test_readings_outside_the_range(kit: Kit, make_dataset: MakeDataset) -> None:
    sensors = "sensor_id,positioner,range_min_mm,range_max_mm\nS1,SP 1,0.5,2.0\nS2,SP 2,0.5,4.5\n"
    ds = read_dataset(make_dataset(**{"sensors.csv": sensors}))
    delta = np.array([float(r.rsplit(",", 1)[1]) for r in kit.pose_rows("S1")])
    expected = int(np.sum((delta < 0.5) | (delta > 2.0)))
    assert expected > 0
    assert ds.quarantined("calibration/poses.csv") == {
        "delta_mm outside the sensor's range": expected
    }
    # monitoring readings of S1 are all near 2.0 mm, 3 of them above 2.0
    assert ds.quarantined("monitoring/distances.csv") == {"delta_mm outside the sensor's range": 3}


def test_bad_sensor_row_quarantines_its_rows_elsewhere(make_dataset: MakeDataset) -> None:
    sensors = "sensor_id,positioner,range_min_mm,range_max_mm\nS1,SP 1,0.5,4.5\nS2,SP 2,4.5,0.5\n"
    ds = read_dataset(make_dataset(**{"sensors.csv": sensors}))
    assert list(ds.sensors) == ["S1"]
    assert ds.quarantined("sensors.csv") == {"range_min_mm >= range_max_mm": 1}
    assert ds.quarantined("calibration/poses.csv") == {"sensor_id quarantined in sensors.csv": 18}


def test_bad_sensor_id_pattern(make_dataset: MakeDataset) -> None:
    sensors = "sensor_id,positioner,range_min_mm,range_max_mm\nS1,SP 1,0.5,4.5\nS 2,SP 2,0.5,4.5\n"
    ds = read_dataset(make_dataset(**{"sensors.csv": sensors}))
    assert ds.quarantined("sensors.csv") == {
        "sensor_id is not of the form [A-Za-z0-9._-]+ not starting with '-'": 1
    }


def test_nominal_seed_is_normalised(make_dataset: MakeDataset) -> None:
    sensors = (
        "sensor_id,positioner,range_min_mm,range_max_mm,o_x_mm,o_y_mm,o_z_mm,t_x,t_y,t_z\n"
        "S1,SP 1,0.5,4.5,1,2,30,0,0,-2\nS2,SP 2,0.5,4.5,,,,,,\n"
    )
    ds = read_dataset(make_dataset(**{"sensors.csv": sensors}))
    np.testing.assert_allclose(ds.sensors["S1"].nominal_direction, [0.0, 0.0, -1.0])  # type: ignore[arg-type]
    np.testing.assert_allclose(ds.sensors["S1"].nominal_origin_mm, [1.0, 2.0, 30.0])  # type: ignore[arg-type]
    assert ds.sensors["S2"].nominal_direction is None


def test_repeat_is_optional_and_extra_columns_are_kept(kit: Kit, make_dataset: MakeDataset) -> None:
    text = kit.base_files()["calibration/poses.csv"]
    rows = []
    for line in text.splitlines():
        fields = line.split(",")
        del fields[1]
        rows.append(",".join([*fields, "note" if line.startswith("sensor_id") else "x"]))
    ds = read_dataset(make_dataset(**{"calibration/poses.csv": "\n".join(rows) + "\n"}))
    assert set(ds.poses["repeat"].to_list()) == {0}
    assert ds.poses["note"].to_list() == ["x"] * 36


def test_parquet_wins_over_csv(make_dataset: MakeDataset) -> None:
    root = make_dataset()
    sensors = pl.DataFrame(
        {
            "sensor_id": ["S1", "S2"],
            "positioner": ["P", "Q"],
            "range_min_mm": [0.0, 0.0],
            "range_max_mm": [9.0, 9.0],
        }
    )
    sensors.write_parquet(root / "sensors.parquet")
    ds = read_dataset(root)
    assert ds.sensors["S1"].positioner == "P"
    assert "sensors.parquet" in ds.files and "sensors.csv" not in ds.files
    assert ds.warnings == ("sensors.csv ignored: sensors.parquet beside it wins",)
    assert ds.content_hash == dataset_content_hash(root)


def test_parquet_text_in_float_column(make_dataset: MakeDataset) -> None:
    root = make_dataset()
    pl.DataFrame(
        {
            "sensor_id": ["S1", "S2"],
            "positioner": ["P", "Q"],
            "range_min_mm": ["0", "zero"],
            "range_max_mm": [9.0, 9.0],
        }
    ).write_parquet(root / "sensors.parquet")
    with pytest.raises(
        InputError,
        match=r"^file sensors\.parquet, column 'range_min_mm', line 3: 'zero' is not a number$",
    ):
        read_dataset(root)


def test_per_station_plane_and_missing_station(make_dataset: MakeDataset) -> None:
    plane = "sensor_id,nx,ny,nz,d_mm\nS1,0,0,1,-28\n"
    ds = read_dataset(make_dataset(**{"calibration/plane.csv": plane}))
    assert ds.plane_for("S1").offset_mm == pytest.approx(-28.0)
    with pytest.raises(
        InputError, match=r"^file calibration/plane\.csv: no calibration plane for sensor S2$"
    ):
        ds.plane_for("S2")


def test_plane_with_two_rows_and_no_sensor_id(make_dataset: MakeDataset) -> None:
    plane = "nx,ny,nz,d_mm\n0,0,1,-28\n0,0,1,-29\n"
    with pytest.raises(
        InputError, match=r"^file calibration/plane\.csv, line 3: expected one plane row"
    ):
        read_dataset(make_dataset(**{"calibration/plane.csv": plane}))


def test_zero_plane_normal(make_dataset: MakeDataset) -> None:
    plane = "nx,ny,nz,d_mm\n0,0,0,-28\n"
    with pytest.raises(
        InputError,
        match=r"^file calibration/plane\.csv: no valid calibration plane: every row was excluded "
        r"\(1 × normal \(nx, ny, nz\) is zero\)$",
    ):
        read_dataset(make_dataset(**{"calibration/plane.csv": plane}))


def test_plane_points_fit_per_station(make_dataset: MakeDataset) -> None:
    rng = np.random.default_rng(1)
    xy = rng.uniform(-50, 50, size=(20, 2))
    rows = [f"S1,{x:.6f},{y:.6f},28.0" for x, y in xy]
    rows += [f"S2,{x:.6f},{y:.6f},{29.0 + 0.01 * x:.9f}" for x, y in xy]
    root = make_dataset(
        **{
            "calibration/plane.csv": None,
            "calibration/plane_points.csv": "sensor_id,x_mm,y_mm,z_mm\n" + "\n".join(rows) + "\n",
        }
    )
    ds = read_dataset(root)
    np.testing.assert_allclose(ds.plane_for("S1").normal, [0, 0, 1], atol=1e-12)
    assert ds.plane_for("S1").offset_mm == pytest.approx(-28.0, abs=1e-9)
    expected = np.array([-0.01, 0.0, 1.0]) / np.hypot(0.01, 1.0)
    np.testing.assert_allclose(ds.plane_for("S2").normal, expected, atol=1e-9)
    assert ds.plane_sources["S2"].n_points == 20
    assert ds.plane_sources["S2"].rms_um == pytest.approx(0.0, abs=1e-3)


def test_collinear_plane_points_fail_only_that_station(make_dataset: MakeDataset) -> None:
    rows = ["S1,0,0,28", "S1,10,0,28", "S1,0,10,28", "S2,0,0,28", "S2,1,1,28", "S2,2,2,28"]
    root = make_dataset(
        **{
            "calibration/plane.csv": None,
            "calibration/plane_points.csv": "sensor_id,x_mm,y_mm,z_mm\n" + "\n".join(rows) + "\n",
        }
    )
    ds = read_dataset(root)
    assert ds.plane_for("S1").offset_mm == pytest.approx(-28.0)
    with pytest.raises(
        InputError,
        match=r"^file calibration/plane_points\.csv: no calibration plane for sensor S2: "
        r"calibration/plane_points\.csv: plane points are collinear",
    ):
        ds.plane_for("S2")


def test_no_plane_file(make_dataset: MakeDataset) -> None:
    with pytest.raises(InputError, match=r"^file calibration/plane\.csv: required file is missing"):
        read_dataset(make_dataset(**{"calibration/plane.csv": None}))


def test_tracker_hole_not_in_calibration_holes(kit: Kit, make_dataset: MakeDataset) -> None:
    text = kit.base_files()["tracker/datum_holes.csv"] + "S1,H9,1,2,3,0.01\n"
    ds = read_dataset(make_dataset(**{"tracker/datum_holes.csv": text}))
    assert ds.quarantined("tracker/datum_holes.csv") == {
        "hole_id not in calibration/datum_holes.csv": 1
    }
    assert ds.quarantine[0].file_name.startswith("tracker_datum_holes__")


def test_tracker_without_uncertainty(kit: Kit, make_dataset: MakeDataset) -> None:
    lines = kit.base_files()["tracker/datum_holes.csv"].splitlines()
    text = "\n".join(line.rsplit(",", 1)[0] for line in lines) + "\n"
    ds = read_dataset(make_dataset(**{"tracker/datum_holes.csv": text}))
    assert ds.holes_wcs is not None
    assert ds.holes_wcs["u_mm"].null_count() == 8


def test_tracker_without_calibration_holes_warns(make_dataset: MakeDataset) -> None:
    ds = read_dataset(make_dataset(**{"calibration/datum_holes.csv": None}))
    assert ds.holes_wcs is None and ds.holes_cpcs is None
    assert ds.warnings == (
        "tracker/datum_holes.csv is given without calibration/datum_holes.csv: "
        "results stay in CPCS",
    )


def test_validation_reading_without_plane(kit: Kit, make_dataset: MakeDataset) -> None:
    text = kit.base_files()["validation/readings.csv"] + "S2,V7,3.0\n"
    ds = read_dataset(make_dataset(**{"validation/readings.csv": text}))
    assert ds.quarantined("validation/readings.csv") == {
        "no validation plane for (sensor_id, pose_id)": 1
    }
    assert ds.quarantine[0].rows["line"].to_list() == [5]


def test_validation_planes_are_normalised(make_dataset: MakeDataset) -> None:
    text = "sensor_id,pose_id,nx,ny,nz,d_mm\nS1,V1,0,0,2,-56.2\nS2,V1,0,0,1,-27.9\n"
    ds = read_dataset(make_dataset(**{"validation/planes.csv": text}))
    assert ds.validation_planes is not None
    row = ds.validation_planes.row(0, named=True)
    assert (row["nz"], row["d_mm"]) == (pytest.approx(1.0), pytest.approx(-28.1))


def test_iso_time_and_stages(make_dataset: MakeDataset) -> None:
    distances = (
        "sensor_id,time,delta_mm\nS1,2026-12-01T10:00:00Z,2.0\nS1,2026-12-01T11:00:01.5+01:00,2.0\n"
    )
    stages = (
        "stage,start,end\nPrewrite,2026-12-01T10:00:00,2026-12-01T10:00:01\n"
        "Join,2026-12-01T10:00:01,2026-12-01T10:00:02\n"
    )
    ds = read_dataset(
        make_dataset(**{"monitoring/distances.csv": distances, "monitoring/stages.csv": stages})
    )
    assert ds.time_kind == "iso"
    t0 = 1796119200.0  # 2026-12-01T10:00:00Z
    assert ds.monitoring_distances is not None
    assert ds.monitoring_distances["time_s"].to_list() == [t0, t0 + 1.5]
    assert ds.stages is not None and ds.stages[1].end_s == t0 + 2.0


@pytest.mark.parametrize(
    ("stages", "message"),
    [
        (
            "stage,start,end\nPrewrite,2026-12-01T10:00:00,2026-12-01T10:00:01\n",
            r"^file monitoring/stages\.csv, column 'start': stages use ISO-8601 timestamps but "
            r"monitoring/distances\.csv uses seconds: both must use the same time type$",
        ),
        (
            "stage,start,end\nPrewrite,0,2\nJoin,1.5,3\n",
            r"^file monitoring/stages\.csv, column 'start', line 3: stage 'Join' starts before "
            r"stage 'Prewrite' ends",
        ),
        (
            "stage,start,end\nJoin,1.5,3\nPrewrite,0,1.5\n",
            r"^file monitoring/stages\.csv, column 'start', line 3: stage 'Prewrite' starts "
            r"before stage 'Join' ends \(stages must be in assembly order and not overlap\)$",
        ),
        (
            "stage,start,end\nPrewrite,0,1.5\nJoin,3,1.5\n",
            r"^file monitoring/stages\.csv, line 3: end is not after start$",
        ),
        (
            "stage,start,end\nPrewrite,0,1.5\nPrewrite,1.5,3\n",
            r"^file monitoring/stages\.csv, line 2: conflicting rows for stage$",
        ),
        (
            "stage,start,end\nPrewrite,0,2026-12-01T10:00:01\n",
            r"^file monitoring/stages\.csv, column 'end': time columns of one file must be of "
            r"one kind",
        ),
        ("stage;start;end\nPrewrite;0;1.5\n", r"separated by ';' \(semicolon\)"),
    ],
)
def test_a_stages_fault_costs_the_monitoring_only(
    make_dataset: MakeDataset, stages: str, message: str
) -> None:
    ds = read_dataset(make_dataset(**{"monitoring/stages.csv": stages}))
    assert ds.stages is None
    assert ds.monitoring_error is not None
    assert re.search(message, ds.monitoring_error), ds.monitoring_error
    assert list(ds.sensors) == ["S1", "S2"]
    assert ds.poses.height == 36


def test_unknown_baseline_stage_is_a_monitoring_error(make_dataset: MakeDataset) -> None:
    toml = '[dataset]\nid = "tiny"\n[monitoring]\nbaseline_stage = "Nope"\n'
    ds = read_dataset(make_dataset(**{"dataset.toml": toml}))
    assert ds.stages is None
    assert ds.monitoring_error == (
        "file dataset.toml: [monitoring] baseline_stage 'Nope' is not a stage of "
        "monitoring/stages.csv (stages: Prewrite, Join)"
    )


def test_blank_lines_are_ignored_and_lines_stay_true(kit: Kit, make_dataset: MakeDataset) -> None:
    s1 = kit.pose_rows("S1")
    s1[1] = s1[1].rsplit(",", 1)[0] + ",NaN"
    text = "\n".join([kit.POSE_HEADER, s1[0], "", s1[1], *s1[2:]]) + "\n"
    ds = read_dataset(make_dataset(**{"calibration/poses.csv": text}))
    assert ds.warnings == ("calibration/poses.csv: 1 blank line(s) ignored",)
    assert ds.quarantine[0].rows["line"].to_list() == [4]


def test_not_a_folder(tmp_path: object) -> None:
    with pytest.raises(InputError, match=r"^dataset folder not found: "):
        read_dataset("/nonexistent/dataset")


def test_pose_runs_partition_equals_filtering_the_whole_table(
    kit: Kit, make_dataset: MakeDataset
) -> None:
    """The pose table is partitioned once: each (sensor, repeat) part is exactly the rows a filter
    of the whole table would give, in sample order; repeats per sensor come out in order."""
    rows = kit.pose_rows("S1")
    repeat1 = [r.replace("S1,0,", "S1,1,", 1) for r in reversed(rows)]  # a second run, shuffled
    poses = "\n".join([kit.POSE_HEADER, *repeat1, *rows, *kit.pose_rows("S2")]) + "\n"
    ds = read_dataset(make_dataset(**{"calibration/poses.csv": poses}))
    assert sorted(ds.pose_runs) == [("S1", 0), ("S1", 1), ("S2", 0)]
    assert ds.sensor_runs == {"S1": [0, 1], "S2": [0]}
    for (sid, repeat), part in ds.pose_runs.items():
        expected = ds.poses.filter(
            (pl.col("sensor_id") == sid) & (pl.col("repeat") == repeat)
        ).sort("sample")
        assert part.equals(expected)
    assert ds.pose_runs[("S1", 1)]["sample"].to_list() == list(range(18))
