"""The broken-dataset corpus (tests/data/broken/): each case's ingest outcome is pinned."""

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipelines.calibration import check_observability
from pipelines.errors import InputError, ObservabilityError
from pipelines.geometry import rotation_matrices, transport_plane
from pipelines.iotools import Dataset, dataset_content_hash, read_dataset

CORPUS = Path(__file__).parents[1] / "data" / "broken"
NOISE_BOUND_MM = 0.006  # the corpus adds 1 µm noise; 6 SD


def _read(case: str) -> Dataset:
    return read_dataset(CORPUS / case)


@pytest.mark.parametrize(
    ("case", "message"),
    [
        (
            "missing_sensors_csv",
            r"file sensors\.csv: required file is missing \(the sensor registry\)$",
        ),
        (
            "missing_column",
            r"file calibration/poses\.csv, column 'delta_mm': required column is missing "
            r"\(the file has: sensor_id, repeat, sample, alpha_deg, beta_deg, gamma_deg, "
            r"l_mm, m_mm, n_mm\)$",
        ),
        (
            "text_in_float_column",
            r"file calibration/poses\.csv, column 'delta_mm', line 8: '2\.51O3' is not a number$",
        ),
        (
            "empty_poses_zero_bytes",
            r"file calibration/poses\.csv: the file is empty: "
            r"expected a header row of column names$",
        ),
        ("unparsable_toml", r"file dataset\.toml, line 3: not valid TOML: Invalid value$"),
    ],
)
def test_structural_cases_raise(case: str, message: str) -> None:
    with pytest.raises(InputError, match="^" + message):
        _read(case)


def test_valid_reads_cleanly_and_matches_truth() -> None:
    ds = _read("valid")
    assert (ds.quarantine, ds.warnings) == ((), ())
    assert ds.poses.group_by("sensor_id").len().sort("sensor_id")["len"].to_list() == [125, 125]
    assert ds.content_hash == dataset_content_hash(CORPUS / "valid")
    assert ds.stages is not None and [s.name for s in ds.stages] == ["Prewrite", "Join"]
    truth = json.loads((CORPUS / "valid.truth.json").read_text())
    for sid, t in truth.items():
        run = ds.poses.filter(pl.col("sensor_id") == sid)
        angles = np.deg2rad(run.select("alpha_deg", "beta_deg", "gamma_deg").to_numpy())
        normals, offsets = transport_plane(
            ds.plane_for(sid),
            rotation_matrices(angles),
            run.select("l_mm", "m_mm", "n_mm").to_numpy(),
        )
        points = np.array(t["origin_cpcs_mm"]) + run["delta_mm"].to_numpy()[:, None] * np.array(
            t["direction_cpcs"]
        )
        residual = np.einsum("ij,ij->i", normals, points) + offsets
        assert np.max(np.abs(residual)) < NOISE_BOUND_MM
        check_observability(normals, run["delta_mm"].to_numpy())


def _rows(ds: Dataset, sid: str) -> pl.DataFrame:
    return ds.poses.filter(pl.col("sensor_id") == sid)


def test_nan_readings() -> None:
    ds, valid = _read("nan_readings"), _read("valid")
    assert ds.quarantined() == {"delta_mm is NaN": 3}
    (entry,) = ds.quarantine
    assert entry.rows["line"].to_list() == [130, 167, 204]
    assert set(entry.rows["sensor_id"]) == {"S2"}
    assert _rows(ds, "S1").drop("line").equals(_rows(valid, "S1").drop("line"))
    assert _rows(ds, "S2").height == 122


def test_duplicate_samples() -> None:
    ds, valid = _read("duplicate_samples"), _read("valid")
    assert ds.quarantined() == {"duplicate (sensor_id, repeat, sample)": 2}
    assert ds.quarantine[0].rows["line"].to_list() == [12, 13]
    assert ds.poses.drop("line").equals(valid.poses.drop("line"))


def test_unknown_sensor_id() -> None:
    ds, valid = _read("unknown_sensor_id"), _read("valid")
    assert ds.quarantined() == {"unknown sensor_id": 5}
    assert set(ds.quarantine[0].rows["sensor_id"]) == {"S9"}
    assert ds.poses.equals(valid.poses)
    assert list(ds.sensors) == ["S1", "S2"]


def test_empty_poses_keep_the_sensors() -> None:
    ds = _read("empty_poses")
    assert ds.poses.height == 0 and ds.quarantine == ()
    assert list(ds.sensors) == ["S1", "S2"]


@pytest.mark.parametrize("case", ["two_datum_holes", "collinear_holes", "translation_only_poses"])
def test_cases_decided_later_ingest_cleanly(case: str) -> None:
    ds = _read(case)
    assert (ds.quarantine, ds.warnings) == ((), ())
    assert list(ds.sensors) == ["S1", "S2"]


def test_two_datum_holes_content() -> None:
    holes = _read("two_datum_holes").holes_wcs
    assert holes is not None
    assert holes.filter(pl.col("sensor_id") == "S2")["hole_id"].to_list() == ["H1", "H2"]


def test_collinear_holes_content() -> None:
    ds = _read("collinear_holes")
    assert ds.holes_wcs is not None and ds.holes_cpcs is not None
    ids = ds.holes_wcs.filter(pl.col("sensor_id") == "S1")["hole_id"].to_list()
    cpcs = ds.holes_cpcs.filter(pl.col("hole_id").is_in(ids)).select("x_mm", "y_mm", "z_mm")
    assert cpcs.select(pl.col("y_mm").abs().max(), pl.col("z_mm").abs().max()).row(0) == (0.0, 0.0)


def test_translation_only_poses_leave_t_unobservable_for_s2_only() -> None:
    ds = _read("translation_only_poses")
    for sid in ("S1", "S2"):
        run = _rows(ds, sid)
        angles = np.deg2rad(run.select("alpha_deg", "beta_deg", "gamma_deg").to_numpy())
        normals, _ = transport_plane(
            ds.plane_for(sid),
            rotation_matrices(angles),
            run.select("l_mm", "m_mm", "n_mm").to_numpy(),
        )
        if sid == "S1":
            check_observability(normals, run["delta_mm"].to_numpy())
        else:
            with pytest.raises(ObservabilityError):
                check_observability(normals, run["delta_mm"].to_numpy())
