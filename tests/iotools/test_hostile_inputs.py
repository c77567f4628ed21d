"""Hostile and careless inputs (issue 12): links out of the dataset, formulas in cells, inexact
Parquet casts, other delimiters, dataset ids that cannot name a folder, plane-point outliers."""

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipelines.errors import InputError
from pipelines.geometry import fit_plane
from pipelines.iotools import atomic_results_dir, read_dataset, read_table, write_table
from pipelines.iotools.ids import MAX_DATASET_ID_LENGTH, check_dataset_id
from pipelines.iotools.planes import OUTLIER_RULE, screen_plane_points
from pipelines.iotools.results import neutralise_formulas, write_quarantine
from pipelines.simulation import SCENARIOS, simulate

MakeDataset = Callable[..., Path]
#: How far one gross outlier may still tilt a screened plane [µrad] (issue 12: it was 160+).
SCREENED_TILT_URAD = 5.0


# --------------------------------------------------------------------------- symlinks


def test_a_link_out_of_the_dataset_is_refused_and_never_echoed(
    make_dataset: MakeDataset, tmp_path: Path
) -> None:
    secret = tmp_path / "host_secret.csv"
    secret.write_text("sensor_id,token\nS1,hunter2-SECRET\n", encoding="utf-8")
    root = make_dataset()
    (root / "validation" / "readings.csv").unlink()
    os.symlink(secret, root / "validation" / "readings.csv")
    with pytest.raises(InputError) as caught:
        read_dataset(root)
    assert str(caught.value) == (
        "file validation/readings.csv: the file is a symbolic link that leads out of the "
        "dataset folder: refused (copy the file into the dataset instead)"
    )
    assert "SECRET" not in str(caught.value) and "token" not in str(caught.value)


def test_a_linked_folder_out_of_the_dataset_is_refused(
    make_dataset: MakeDataset, tmp_path: Path
) -> None:
    root = make_dataset()
    elsewhere = tmp_path / "elsewhere"
    (root / "monitoring").rename(elsewhere)
    os.symlink(elsewhere, root / "monitoring")
    with pytest.raises(InputError, match=r"^file monitoring/distances\.csv: the file is a symb"):
        read_dataset(root)


def test_a_link_inside_the_dataset_is_fine(make_dataset: MakeDataset) -> None:
    root = make_dataset()
    (root / "validation" / "readings.csv").rename(root / "readings_copy.csv")
    os.symlink(root / "readings_copy.csv", root / "validation" / "readings.csv")
    ds = read_dataset(root)
    assert ds.validation_readings is not None and ds.validation_readings.height == 3


# --------------------------------------------------------------------------- formulas


def test_formula_cells_are_neutralised_but_numbers_stay_numbers(tmp_path: Path) -> None:
    frame = pl.DataFrame(
        {
            "sensor_id": ["S1", "S2", "S3", "S4", "S5", "S6", "S7"],
            "positioner": [
                '=HYPERLINK("http://x")',
                "+cmd|' /C calc'!A0",
                "@SUM(A1:A9)",
                "-2+3",
                "\tTAB",
                "'=already quoted",
                "-1.5",
            ],
            "o_x_mm": [-1.5, 2.0, -0.0, 3.0, -4.0, 5.0, 6.0],
        }
    )
    write_table(frame, tmp_path / "t.csv")
    raw = pl.read_csv(tmp_path / "t.csv", infer_schema=False)
    assert raw["positioner"].to_list() == [
        '\'=HYPERLINK("http://x")',
        "'+cmd|' /C calc'!A0",
        "'@SUM(A1:A9)",
        "'-2+3",
        "'\tTAB",
        "''=already quoted",
        "-1.5",  # a number written as text is no formula
    ]
    assert raw["o_x_mm"].to_list()[0] == "-1.5"  # a number column is never touched
    assert read_table(tmp_path / "t.csv").equals(frame)  # the reader restores the text exactly


def test_quarantine_files_neutralise_raw_rows(make_dataset: MakeDataset, tmp_path: Path) -> None:
    sensors = (
        "sensor_id,positioner,range_min_mm,range_max_mm,comment\n"
        'S1,SP 1,0.5,4.5,ok\nS2,SP 2,4.5,0.5,=HYPERLINK("http://evil")\n'
    )
    ds = read_dataset(make_dataset(**{"sensors.csv": sensors}))
    entries = write_quarantine(ds, tmp_path / "out")
    sensors_file = next(e["file"] for e in entries if e["table"] == "sensors.csv")
    text = (tmp_path / "out" / sensors_file).read_text(encoding="utf-8")
    assert "'=HYPERLINK" in text
    assert ",=" not in text


def test_neutralise_leaves_a_frame_without_text_alone() -> None:
    frame = pl.DataFrame({"a": [-1.0, 2.0]})
    assert neutralise_formulas(frame) is frame


# --------------------------------------------------------------------------- strict casts


@pytest.mark.parametrize("column", ["sample", "repeat"])
def test_parquet_half_sample_is_refused_like_csv(
    kit: object, make_dataset: MakeDataset, column: str
) -> None:
    root = make_dataset()
    poses = pl.read_csv(root / "calibration" / "poses.csv").with_columns(
        pl.col(column).cast(pl.Float64)
    )
    poses = poses.with_columns(
        pl.when(pl.int_range(pl.len()) == 3).then(0.5).otherwise(pl.col(column)).alias(column)
    )
    poses.write_parquet(root / "calibration" / "poses.parquet")
    with pytest.raises(
        InputError,
        match=rf"^file calibration/poses\.parquet, column '{column}', line 5: '0\.5' is not a "
        r"whole number$",
    ):
        read_dataset(root)


def test_parquet_whole_floats_are_exact_and_accepted(make_dataset: MakeDataset) -> None:
    root = make_dataset()
    poses = pl.read_csv(root / "calibration" / "poses.csv").with_columns(
        pl.col("sample").cast(pl.Float64)
    )
    poses.write_parquet(root / "calibration" / "poses.parquet")
    ds = read_dataset(root)
    assert ds.poses.schema["sample"] == pl.Int64
    assert ds.poses.height == 36


def test_parquet_booleans_are_not_numbers(make_dataset: MakeDataset) -> None:
    root = make_dataset()
    poses = pl.read_csv(root / "calibration" / "poses.csv").with_columns(
        (pl.col("delta_mm") > 2).alias("delta_mm")
    )
    poses.write_parquet(root / "calibration" / "poses.parquet")
    with pytest.raises(
        InputError,
        match=r"^file calibration/poses\.parquet, column 'delta_mm': expected a number, got "
        r"values of type Boolean$",
    ):
        read_dataset(root)


# --------------------------------------------------------------------------- delimiters


@pytest.mark.parametrize(
    ("delimiter", "named"),
    [(";", "';' \\(semicolon\\)"), ("\t", "a tab"), ("|", "'\\|' \\(pipe\\)")],
)
def test_another_delimiter_is_named(make_dataset: MakeDataset, delimiter: str, named: str) -> None:
    sensors = delimiter.join(["sensor_id", "positioner", "range_min_mm", "range_max_mm"]) + "\n"
    sensors += delimiter.join(["S1", "SP 1", "0,5", "4,5"]) + "\n"
    with pytest.raises(
        InputError,
        match=rf"^file sensors\.csv, line 1: the header is separated by {named}, not by commas: "
        r"microdisp reads comma-separated files",
    ):
        read_dataset(make_dataset(**{"sensors.csv": sensors}))


# --------------------------------------------------------------------------- dataset ids


@pytest.mark.parametrize(
    "bad", [".", "..", "../x", "a/b", "a\\b", "a\x00b", "a\nb", " a", "a ", ".a", "a.", ""]
)
def test_dataset_id_rule_refuses(bad: str) -> None:
    with pytest.raises(InputError, match=r"^\[dataset\] id .* \(rule: 1–237 characters"):
        check_dataset_id(bad)


def test_the_longest_legal_id_names_its_temporary_folder(tmp_path: Path) -> None:
    longest = "a" * MAX_DATASET_ID_LENGTH
    assert check_dataset_id(longest) == longest
    with atomic_results_dir(tmp_path, longest) as folder:
        assert len(folder.name) <= 255
        (folder / "x").write_text("x")
    assert (tmp_path / longest / "x").is_file()
    with pytest.raises(InputError, match=r"is 238 characters long"):
        check_dataset_id(longest + "a")


def test_dot_dot_id_is_refused_when_the_manifest_is_read(make_dataset: MakeDataset) -> None:
    with pytest.raises(
        InputError, match=r"^file dataset\.toml: \[dataset\] id names the folder itself or its"
    ):
        read_dataset(make_dataset(**{"dataset.toml": '[dataset]\nid = ".."\n'}))


# --------------------------------------------------------------------------- plane points


def _station_points(seed: int = 2021) -> np.ndarray:
    sim = simulate(SCENARIOS["plane-points"], seed)
    frame = sim.tables["calibration/plane_points.csv"]
    first = frame["sensor_id"][0]
    return frame.filter(pl.col("sensor_id") == first).select("x_mm", "y_mm", "z_mm").to_numpy()


def _tilt_urad(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.arctan2(np.linalg.norm(np.cross(a, b)), abs(float(a @ b))) * 1e6)


@pytest.mark.parametrize("index", [0, 7, 24])  # a corner, an inner point, the other corner
def test_one_point_1mm_off_no_longer_tilts_the_plane(index: int) -> None:
    points = _station_points()  # the twin's 5 × 5 CMM grid over 100 mm, σ = 1 µm
    clean = fit_plane(points)
    moved = points.copy()
    moved[index] += clean.normal * 1.0  # 1 mm off the plane
    assert _tilt_urad(clean.normal, fit_plane(moved).normal) > 160.0  # the defect, unscreened
    screened = screen_plane_points(moved)
    assert np.flatnonzero(~screened.inliers).tolist() == [index]
    # the plane kept is exactly the least-squares plane of the other points ...
    others = fit_plane(np.delete(points, index, axis=0))
    assert _tilt_urad(others.normal, screened.plane.normal) <= 1e-6
    # ... so it differs from the clean plane only by one point's share of the CMM noise
    if index == 7:
        assert _tilt_urad(clean.normal, screened.plane.normal) <= SCREENED_TILT_URAD


def test_every_station_of_a_clean_twin_keeps_every_point() -> None:
    frame = simulate(SCENARIOS["plane-points"], 7).tables["calibration/plane_points.csv"]
    for _, group in frame.group_by("sensor_id"):
        assert screen_plane_points(group.select("x_mm", "y_mm", "z_mm").to_numpy()).n_outliers == 0


def test_rejected_plane_points_go_to_the_quarantine(make_dataset: MakeDataset) -> None:
    points = _station_points()
    rows = [f"{x:.6f},{y:.6f},{z:.6f}" for x, y, z in points]
    x, y, z = points[3]
    rows[3] = f"{x:.6f},{y:.6f},{z + 1.0:.6f}"
    root = make_dataset(
        **{
            "calibration/plane.csv": None,
            "calibration/plane_points.csv": "x_mm,y_mm,z_mm\n" + "\n".join(rows) + "\n",
        }
    )
    ds = read_dataset(root)
    assert ds.quarantined("calibration/plane_points.csv") == {OUTLIER_RULE: 1}
    assert ds.quarantine[-1].rows["line"].to_list() == [5]
    source = ds.plane_sources[None]
    assert source.n_outliers == 1 and source.n_points == len(points) - 1
    assert source.screened is not None and int(source.screened.inliers.sum()) == len(points) - 1


def test_fit_plane_with_nan_raises_the_input_error() -> None:
    points = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, np.nan, 0.0], [1.0, 1.0, 0.0]])
    with pytest.raises(
        InputError,
        match=r"^plane points must be finite: 1 of 4 are not "
        r"\(first: point 2, \[0\.0, nan, 0\.0\]\)$",
    ):
        fit_plane(points)


def test_csv_bytes_with_a_bom_are_read(make_dataset: MakeDataset, kit: object) -> None:
    text = "\ufeffsensor_id,positioner,range_min_mm,range_max_mm\n"
    text += "S1,SP 1,0.5,4.5\nS2,SP 2,0.5,4.5\n"
    ds = read_dataset(make_dataset(**{"sensors.csv": text.encode("utf-8")}))
    assert list(ds.sensors) == ["S1", "S2"]
