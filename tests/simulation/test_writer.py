"""The writer produces exactly the dataset.md layout, reproducibly, with the truth outside."""

import json
import math
import re
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipelines.simulation import SCENARIOS, SimulatedDataset, simulate, truth_path, write_dataset
from pipelines.simulation.__main__ import DEMO_FOLDER, DEMO_SCENARIO, DEMO_SEED, main
from pipelines.simulation.writer import toml_text

# The column names of dataset.md, copied from the contract (not from the code).
DATASET_COLUMNS = {
    "sensors.csv": [
        "sensor_id", "positioner", "range_min_mm", "range_max_mm",
        "o_x_mm", "o_y_mm", "o_z_mm", "t_x", "t_y", "t_z",
    ],
    "calibration/poses.csv": [
        "sensor_id", "repeat", "sample", "alpha_deg", "beta_deg", "gamma_deg",
        "l_mm", "m_mm", "n_mm", "delta_mm",
    ],
    "calibration/plane.csv": ["sensor_id", "nx", "ny", "nz", "d_mm"],
    "calibration/datum_holes.csv": ["hole_id", "x_mm", "y_mm", "z_mm"],
    "tracker/datum_holes.csv": ["sensor_id", "hole_id", "x_mm", "y_mm", "z_mm", "u_mm"],
    "validation/planes.csv": ["sensor_id", "pose_id", "nx", "ny", "nz", "d_mm"],
    "validation/readings.csv": ["sensor_id", "pose_id", "delta_mm"],
    "monitoring/distances.csv": ["sensor_id", "time", "delta_mm"],
    "monitoring/stages.csv": ["stage", "start", "end"],
}  # fmt: skip


def _files(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


@pytest.fixture(scope="module")
def demo_sim() -> SimulatedDataset:
    return simulate(SCENARIOS["demo"], 2021)


def test_every_layout_file_exists_with_exactly_the_contract_columns(
    demo_sim: SimulatedDataset, tmp_path: Path
) -> None:
    folder = write_dataset(demo_sim, tmp_path / "lab")
    assert sorted(_files(folder)) == sorted(["dataset.toml", *DATASET_COLUMNS])
    for relpath, columns in DATASET_COLUMNS.items():
        header = (folder / relpath).read_text(encoding="utf-8").splitlines()[0]
        assert header.split(",") == columns, relpath


def test_manifest_is_valid_toml_with_the_contract_keys(
    demo_sim: SimulatedDataset, tmp_path: Path
) -> None:
    folder = write_dataset(demo_sim, tmp_path / "lab")
    manifest = tomllib.loads((folder / "dataset.toml").read_text(encoding="utf-8"))
    assert manifest["dataset"]["id"] == "demo"
    assert "seed 2021" in manifest["dataset"]["description"]
    assert manifest["hexapod"]["pivot_mm"] == [0.0, 0.0, 0.0]
    assert manifest["calibration"]["bins"] == 20
    assert manifest["monitoring"]["baseline_stage"] == "Prewrite"


def test_toml_text_escapes_strings_and_refuses_what_it_cannot_write() -> None:
    text = toml_text({"dataset": {"id": "x", "description": 'quote " and \\ and µ'}})
    assert tomllib.loads(text)["dataset"]["description"] == 'quote " and \\ and µ'
    with pytest.raises(ValueError, match="must be finite, got nan"):
        toml_text({"calibration": {"epsilon_mm": float("nan")}})
    with pytest.raises(TypeError, match="cannot write dict"):
        toml_text({"a": {"b": {"c": 1}}})


def test_truth_is_beside_the_folder_never_inside(
    demo_sim: SimulatedDataset, tmp_path: Path
) -> None:
    folder = write_dataset(demo_sim, tmp_path / "lab")
    truth_file = tmp_path / "lab.truth.json"
    assert truth_path(folder) == truth_file.resolve()
    assert truth_file.is_file()
    assert not any(p.name.endswith(".json") for p in folder.rglob("*"))
    truth = json.loads(truth_file.read_text(encoding="utf-8"))
    assert truth["scenario"] == "demo" and truth["seed"] == 2021
    assert (
        truth["sensors"]["SP1"]["origin_cpcs_mm"]
        == demo_sim.truth["sensors"]["SP1"]["origin_cpcs_mm"]
    )


def test_csv_round_trips_full_float_precision(demo_sim: SimulatedDataset, tmp_path: Path) -> None:
    folder = write_dataset(demo_sim, tmp_path / "lab")
    read = pl.read_csv(folder / "calibration/poses.csv")
    expected = demo_sim.tables["calibration/poses.csv"]["delta_mm"].to_numpy()
    assert np.array_equal(read["delta_mm"].to_numpy(), expected)


def test_same_seed_gives_byte_identical_files(tmp_path: Path) -> None:
    write_dataset(simulate(SCENARIOS["demo"], 99), tmp_path / "a")
    write_dataset(simulate(SCENARIOS["demo"], 99), tmp_path / "b")
    write_dataset(simulate(SCENARIOS["demo"], 100), tmp_path / "c")
    a, b, c = (_files(tmp_path / name) for name in "abc")
    assert a == b
    assert (tmp_path / "a.truth.json").read_bytes() == (tmp_path / "b.truth.json").read_bytes()
    assert a["calibration/poses.csv"] != c["calibration/poses.csv"]


def test_refuses_a_non_empty_folder_unless_told(demo_sim: SimulatedDataset, tmp_path: Path) -> None:
    folder = tmp_path / "lab"
    folder.mkdir()
    (folder / "notes.txt").write_text("keep me", encoding="utf-8")
    with pytest.raises(FileExistsError, match="is not empty; pass overwrite=True"):
        write_dataset(demo_sim, folder)
    write_dataset(demo_sim, folder, overwrite=True)
    assert (folder / "notes.txt").read_text(encoding="utf-8") == "keep me"


def test_overwrite_removes_stale_layout_files(demo_sim: SimulatedDataset, tmp_path: Path) -> None:
    folder = write_dataset(demo_sim, tmp_path / "lab")
    points = simulate(SCENARIOS["plane-points"], 2021)
    write_dataset(points, folder, overwrite=True)
    names = set(_files(folder))
    assert "calibration/poses.parquet" in names and "calibration/poses.csv" not in names
    assert "calibration/plane_points.csv" in names and "calibration/plane.csv" not in names


def test_parquet_poses_and_plane_points_options(tmp_path: Path) -> None:
    sim = simulate(replace(SCENARIOS["plane-points"], repeats=1), 4)
    folder = write_dataset(sim, tmp_path / "pts")
    poses = pl.read_parquet(folder / "calibration/poses.parquet")
    assert poses.columns == DATASET_COLUMNS["calibration/poses.csv"]
    assert poses.equals(sim.tables["calibration/poses.parquet"])
    points = pl.read_csv(folder / "calibration/plane_points.csv")
    assert points.columns == ["sensor_id", "x_mm", "y_mm", "z_mm"]
    assert int(points.group_by("sensor_id").len()["len"].min()) >= 3  # type: ignore[arg-type]
    again = write_dataset(
        simulate(replace(SCENARIOS["plane-points"], repeats=1), 4), tmp_path / "pts2"
    )
    assert _files(folder) == _files(again)


#: The precision that matters when the committed demo is compared with the twin's output: a
#: float may differ in its last bits between library versions (numpy, scipy, BLAS), not by more
#: than 1e-9 of its unit (1 pm in mm) plus 1e-12 of its value (about a thousand float steps).
DEMO_ATOL = 1e-9
DEMO_RTOL = 1e-12


def _same_numbers(regenerated: object, committed: object, where: str) -> None:
    """JSON values equal, floats to DEMO_ATOL / DEMO_RTOL."""
    if isinstance(committed, dict):
        assert isinstance(regenerated, dict) and sorted(regenerated) == sorted(committed), where
        for key, value in committed.items():
            _same_numbers(regenerated[key], value, f"{where}.{key}")
    elif isinstance(committed, list):
        assert isinstance(regenerated, list) and len(regenerated) == len(committed), where
        for index, (a, b) in enumerate(zip(regenerated, committed, strict=True)):
            _same_numbers(a, b, f"{where}[{index}]")
    elif isinstance(committed, float) and isinstance(regenerated, int | float):
        assert regenerated == pytest.approx(committed, rel=DEMO_RTOL, abs=DEMO_ATOL), where
    else:
        assert regenerated == committed, where


def _same_table(regenerated: bytes, committed: bytes, name: str) -> None:
    """CSV tables equal: same columns and text, floats to DEMO_ATOL / DEMO_RTOL."""
    import io

    a = pl.read_csv(io.BytesIO(regenerated), infer_schema_length=None)
    b = pl.read_csv(io.BytesIO(committed), infer_schema_length=None)
    assert a.columns == b.columns and a.height == b.height, name
    for column in b.columns:
        if b[column].dtype.is_float():
            np.testing.assert_allclose(
                a[column].to_numpy(), b[column].to_numpy(), rtol=DEMO_RTOL, atol=DEMO_ATOL,
                err_msg=f"data/demo/{name}, column {column} differs from the twin's output",
            )  # fmt: skip
        else:
            assert a[column].equals(b[column]), f"data/demo/{name}, column {column}"


def test_committed_demo_has_not_drifted_from_the_code(tmp_path: Path) -> None:
    """data/demo is what `python -m pipelines.simulation` writes (demo, seed 2021), to the
    precision that matters (DEMO_ATOL, DEMO_RTOL), not to the last bit of a float."""
    assert (
        main([str(tmp_path / "demo"), "--scenario", DEMO_SCENARIO, "--seed", str(DEMO_SEED)]) == 0
    )
    regenerated = _files(tmp_path / "demo")
    committed = _files(DEMO_FOLDER)
    assert sorted(regenerated) == sorted(committed)
    for name, content in committed.items():
        assert same_to_precision(regenerated[name], content), (
            f"data/demo/{name} differs from the twin's output beyond {RELATIVE_PRECISION:g}"
        )
    truth = (tmp_path / "demo.truth.json").read_bytes()
    assert same_to_precision(truth, truth_path(DEMO_FOLDER).read_bytes())
    assert sum(len(c) for c in committed.values()) < 3_000_000


#: How closely a regenerated number must match the committed one: far below any measurement
#: (1e-12 of 100 mm is 0.1 pm), far above the last bit that another numpy/BLAS build may flip.
RELATIVE_PRECISION = 1e-12
_TOKEN = re.compile(rb"[^,\s\[\]{}:\"]+|[,\s\[\]{}:\"]")


def same_to_precision(a: bytes, b: bytes) -> bool:
    """Two text files are the same but for numbers that agree to RELATIVE_PRECISION."""
    left, right = _TOKEN.findall(a), _TOKEN.findall(b)
    if len(left) != len(right):
        return False
    for x, y in zip(left, right, strict=True):
        if x == y:
            continue
        try:
            u, v = float(x), float(y)
        except ValueError:
            return False
        if not math.isclose(u, v, rel_tol=RELATIVE_PRECISION, abs_tol=RELATIVE_PRECISION):
            return False
    return True


def test_same_to_precision_sees_a_real_change_not_the_last_bit() -> None:
    base = b"sensor_id,d_mm\nSP1,-100.42234176616\n"
    assert same_to_precision(base, b"sensor_id,d_mm\nSP1,-100.42234176619\n")
    assert not same_to_precision(base, b"sensor_id,d_mm\nSP1,-100.42234186616\n")
    assert not same_to_precision(base, b"sensor_id,d_mm\nSP2,-100.42234176616\n")
    assert not same_to_precision(base, base + b"SP2,1.0\n")
