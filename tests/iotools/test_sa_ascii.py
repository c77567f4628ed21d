"""SpatialAnalyzer ASCII tracker exports: the parser's layout rules, and a pivot-style twin whose
tracker file is an SA export in inches with per-axis u gives the WCS results of the same points
as tracker/datum_holes.csv in mm."""

import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipelines.errors import InputError
from pipelines.iotools import read_dataset
from pipelines.iotools.sa_ascii import parse_sa_ascii, parse_tracker_holes
from pipelines.run import EXIT_OK, run_dataset
from pipelines.simulation import SCENARIOS, simulate
from pipelines.simulation.writer import write_dataset

MM_PER_IN = 25.4
# Same points, other units and layout: equal up to float rounding of the unit conversion.
ATOL_WCS_UM = 0.01
ATOL_DIRECTION = 1e-9

SA_EXPORT = """// SA Version 2023.2.0809.8
// Working Frame: A::WORLD
Collection,Group,Target,X,Y,Z,uX,uY,uZ
A,SP1,H1,10.5,-2.25,3.0,0.001,0.002,0.003
A,SP1,H2,11.5,-2.25,3.0,,,
"""


def test_comma_tab_and_space_separated_exports_read_alike() -> None:
    comma = parse_sa_ascii(SA_EXPORT).frame
    tab = parse_sa_ascii(SA_EXPORT.replace(",", "\t")).frame
    assert comma.equals(tab)
    spaces = parse_sa_ascii("// c\nA SP1 H1 10.5 -2.25 3.0\nA SP1 H2 11.5 -2.25 3.0\n")
    assert not spaces.has_u
    assert spaces.frame["target"].to_list() == ["H1", "H2"]
    assert spaces.frame["line"].to_list() == [2, 3]  # the file's own lines
    assert comma["u_x"].to_list() == [0.001, None]  # empty fields: not given


def test_the_tracker_table_comes_in_mm_with_group_as_station_and_target_as_hole() -> None:
    table = parse_tracker_holes(SA_EXPORT.encode(), "tracker/job.txt", "in")
    frame = table.frame
    assert frame["sensor_id"].to_list() == ["SP1", "SP1"]
    assert frame["hole_id"].to_list() == ["H1", "H2"]
    np.testing.assert_allclose(frame["x_mm"].to_numpy(), [10.5 * MM_PER_IN, 11.5 * MM_PER_IN])
    assert frame["u_z_mm"][0] == pytest.approx(0.003 * MM_PER_IN)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("A,SP1,H1,1.0,2.0\n", r"^file t\.txt, line 1: 5 fields: expected collection, group"),
        (
            "A,SP1,H1,1,2,3\nA,SP1,H2,1,2,3,0.1,0.1,0.1\n",
            r"^file t\.txt, line 2: 9 fields, but the first point line has 6",
        ),
        ("A,SP1,H1,1,2,3\nA,SP1,H2,1,2O,3\n", r"^file t\.txt, line 2: Y '2O' is not a number$"),
        ("// only comments\n", r"^file t\.txt: no points"),
    ],
)
def test_malformed_exports_name_file_line_and_field(text: str, message: str) -> None:
    with pytest.raises(InputError, match=message):
        parse_sa_ascii(text, "t.txt")


def test_a_negative_uncertainty_is_quarantined_by_the_tables_rule() -> None:
    table = parse_tracker_holes(
        b"A,SP1,H1,1,2,3,0.1,-0.1,0.1\nA,SP1,H2,1,2,3\n"[:27] + b"\n", "t", "mm"
    )
    assert table.frame.is_empty()
    assert [q.rule for q in table.quarantine] == ["u_y_mm is not positive"]


def _with_per_axis_u(folder: Path) -> pl.DataFrame:
    """The twin's tracker table with anisotropic per-axis u (x: u, y: 3u, z: u/2)."""
    tracker = pl.read_csv(folder / "tracker" / "datum_holes.csv")
    u = tracker["u_mm"]
    tracker = tracker.with_columns(u_x_mm=u, u_y_mm=u * 3.0, u_z_mm=u * 0.5).drop("u_mm")
    tracker.write_csv(folder / "tracker" / "datum_holes.csv", float_precision=None)
    return tracker


def _sa_copy(folder: Path, tracker: pl.DataFrame, target: Path) -> Path:
    shutil.copytree(folder, target)
    (target / "tracker" / "datum_holes.csv").unlink()
    lines = ["// SA Version 2023.2", "// Working Frame: A::WORLD  units: inches"]
    for row in tracker.iter_rows(named=True):
        values = [
            row[c] / MM_PER_IN for c in ("x_mm", "y_mm", "z_mm", "u_x_mm", "u_y_mm", "u_z_mm")
        ]
        lines.append(
            f"Job\t{row['sensor_id']}\t{row['hole_id']}\t" + "\t".join(repr(v) for v in values)
        )
    (target / "tracker" / "job export.txt").write_text("\n".join(lines) + "\n", encoding="utf-8")
    manifest = (target / "dataset.toml").read_text(encoding="utf-8")
    manifest += '\n[tracker]\nfile = "tracker/job export.txt"\nformat = "sa-ascii"\nunits = "in"\n'
    (target / "dataset.toml").write_text(manifest, encoding="utf-8")
    return target


def _wcs(results: Path) -> pl.DataFrame:
    return (
        pl.read_csv(results / "calibration.csv")
        .filter(pl.col("frame") == "wcs")
        .sort("sensor_id", "repeat", "method")
    )


def test_sa_export_in_inches_with_per_axis_u_gives_the_csv_results(tmp_path: Path) -> None:
    folder = write_dataset(simulate(SCENARIOS["pivot"], 7), tmp_path / "csv" / "pivot")
    tracker = _with_per_axis_u(folder)
    sa = _sa_copy(folder, tracker, tmp_path / "sa" / "pivot")
    dataset = read_dataset(sa)
    assert "tracker/job export.txt" in dataset.files
    assert dataset.holes_wcs is not None and dataset.holes_wcs["u_y_mm"].null_count() == 0

    from_csv = run_dataset(folder, tmp_path / "out-csv")
    from_sa = run_dataset(sa, tmp_path / "out-sa")
    assert from_csv.exit_code == from_sa.exit_code == EXIT_OK, (from_csv.message, from_sa.message)
    assert from_csv.results_dir is not None and from_sa.results_dir is not None
    a, b = _wcs(from_csv.results_dir), _wcs(from_sa.results_dir)
    assert a.height == b.height > 0
    for axis in "xyz":
        error_um = np.abs(a[f"o_{axis}_mm"].to_numpy() - b[f"o_{axis}_mm"].to_numpy()) * 1e3
        assert error_um.max() <= ATOL_WCS_UM, (axis, error_um.max())
        np.testing.assert_allclose(a[f"t_{axis}"], b[f"t_{axis}"], atol=ATOL_DIRECTION)

    # sa/ holds every sensor's WCS O (mean over the repeats of its recommended method) in the
    # input's units, P and t
    exported = parse_sa_ascii((from_sa.results_dir / "sa" / "points.txt").read_text()).frame
    assert b.filter(pl.col("recommended"))["method"].n_unique() >= 1
    means = (
        b.filter(pl.col("recommended"))
        .group_by("sensor_id")
        .agg(pl.col("o_x_mm", "o_y_mm", "o_z_mm").mean())
    )
    origins = exported.filter(pl.col("target") == "O").sort("group")
    assert origins["group"].to_list() == sorted(means["sensor_id"].to_list())
    means = means.sort("sensor_id")
    for axis in "xyz":
        error_um = np.abs(origins[axis].to_numpy() * MM_PER_IN - means[f"o_{axis}_mm"].to_numpy())
        assert error_um.max() * 1e3 <= ATOL_WCS_UM, axis
    assert set(exported.filter(pl.col("target") == "P")["group"]) == set(origins["group"])
    for name in ("vectors", "vectors_weighted", "vectors_unweighted", "vectors_robust"):
        vectors = (from_sa.results_dir / "sa" / f"{name}.txt").read_text()
        assert vectors.count(",t,") == origins.height, name

    # the per-axis u weights the registration: isotropic u gives other WCS results
    iso = tmp_path / "iso" / "pivot"
    shutil.copytree(folder, iso)
    tracker.with_columns(u_mm=tracker["u_x_mm"]).drop("u_x_mm", "u_y_mm", "u_z_mm").write_csv(
        iso / "tracker" / "datum_holes.csv", float_precision=None
    )
    isotropic = run_dataset(iso, tmp_path / "out-iso")
    assert isotropic.results_dir is not None
    c = _wcs(isotropic.results_dir)
    shift_um = np.abs(a["o_x_mm"].to_numpy() - c["o_x_mm"].to_numpy()).max() * 1e3
    assert shift_um > 10 * ATOL_WCS_UM, shift_um


@pytest.mark.parametrize(
    ("section", "message"),
    [
        ('format = "sa"', r"\[tracker\] format must be one of csv, sa-ascii, got 'sa'"),
        ('format = "sa-ascii"', r'\[tracker\] format = "sa-ascii" needs file'),
        ('format = "sa-ascii"\nfile = "../x.txt"', r"\[tracker\] file must be a relative path"),
        ('units = "in"', r"\[tracker\] units = 'in' is for format = \"sa-ascii\""),
        ('format = "sa-ascii"\nfile = "t.txt"\nunits = "ft"', r"units must be one of mm, m, in"),
    ],
)
def test_a_wrong_tracker_section_is_refused_naming_the_key(section: str, message: str) -> None:
    from pipelines.iotools.manifest import parse_manifest

    with pytest.raises(InputError, match=message):
        parse_manifest(f'[dataset]\nid = "d"\n[tracker]\n{section}\n'.encode())


def test_correlations_make_a_full_covariance_per_hole() -> None:
    from pipelines.run.stages import tracker_u_mm

    holes = pl.DataFrame(
        {
            "u_mm": [0.01, 0.02],
            "u_x_mm": [0.01, None],
            "u_y_mm": [0.02, None],
            "u_z_mm": [0.03, None],
            "corr_xy": [0.5, None],
            "corr_xz": [None, None],
            "corr_yz": [-0.25, None],
        }
    )
    cov = tracker_u_mm(holes)
    assert cov is not None and cov.shape == (2, 3, 3)
    np.testing.assert_allclose(cov[0], [[1e-4, 1e-4, 0], [1e-4, 4e-4, -1.5e-4], [0, -1.5e-4, 9e-4]])
    np.testing.assert_allclose(cov[1], 4e-4 * np.eye(3))  # u_mm only: isotropic
    assert tracker_u_mm(holes.drop("corr_xy", "corr_xz", "corr_yz")).shape == (2, 3)  # type: ignore[union-attr]
