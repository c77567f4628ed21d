"""`microdisp plan` and `simulate --plan` end to end on a small twin request, and plan.gcs
parsed line by line as PI GCS 2.0 commands and replayed to the same poses."""

import json
import re
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from pipelines.calibration import pose_planes
from pipelines.cli import main
from pipelines.errors import InputError
from pipelines.geometry.planes import Plane
from pipelines.geometry.rotation import rotation_matrices
from pipelines.iotools import read_dataset
from pipelines.iotools.manifest import KNOWN_KEYS
from pipelines.iotools.plans import GCS_KEYS, PLAN_KEYS, POSE_COLUMNS, read_plan_request
from pipelines.simulation import SCENARIOS, simulate, write_dataset

REPLAY_TOL = 5e-7  # plan.gcs carries 6 decimals (mm, °)
WINDOW_TOL_MM = 1e-9

# --- a small GCS 2.0 parser: <MNEMONIC>[?] {<axis> <value>} per line --------------------------

_MNEMONIC = re.compile(r"^[A-Z]{3}\??$")
_NUMBER = re.compile(r"^-?\d+(\.\d+)?$")
_AXES_MOV = {"X", "Y", "Z", "U", "V", "W"}
_AXES_SPI = {"R", "S", "T"}


def parse_gcs(text: str) -> list[tuple[str, list[str]]]:
    """Every line as (mnemonic, arguments); raises on anything that is not GCS 2.0 syntax."""
    commands = []
    for number, line in enumerate(text.splitlines(), start=1):
        assert line == line.strip() and line, f"line {number}: blank or padded: {line!r}"
        mnemonic, *args = line.split(" ")
        assert _MNEMONIC.match(mnemonic), f"line {number}: not a GCS mnemonic: {mnemonic!r}"
        if mnemonic in ("MOV", "SPI", "VMO?"):
            axes = _AXES_SPI if mnemonic == "SPI" else _AXES_MOV
            assert len(args) % 2 == 0 and args, f"line {number}: axis–value pairs expected"
            names = args[0::2]
            assert set(names) <= axes and len(set(names)) == len(names), f"line {number}: axes"
            assert all(_NUMBER.match(v) for v in args[1::2]), f"line {number}: values"
        elif mnemonic == "WAC":
            assert len(args) == 4 and args[2] == "=" and args[3] == "1", f"line {number}: WAC"
            assert (args[0] == "ONT?" and args[1] in _AXES_MOV) or (
                args[0] == "DIO?" and args[1].isdigit()
            ), f"line {number}: WAC ONT? <axis> = 1 or WAC DIO? <line> = 1"
        elif mnemonic == "DEL":
            assert len(args) == 1 and args[0].isdigit(), f"line {number}: DEL <ms>"
        elif mnemonic == "DIO":
            assert len(args) == 2 and args[0].isdigit() and args[1] in "01", f"line {number}"
        elif mnemonic == "VLS":
            assert len(args) == 1 and _NUMBER.match(args[0]), f"line {number}: VLS <v>"
        elif mnemonic == "MAC":
            assert (args[0] == "BEG" and len(args) == 2) or args == ["END"], f"line {number}"
        elif mnemonic in ("ERR?", "SVO?", "FRF?", "SPI?"):
            assert set(args) <= _AXES_MOV | _AXES_SPI, f"line {number}: axes"
        else:
            raise AssertionError(f"line {number}: unexpected command {mnemonic}")
        commands.append((mnemonic, args))
    return commands


def replay(commands: list[tuple[str, list[str]]]) -> dict[str, tuple[list[float] | None, list]]:
    """Run the macros on a model controller: the pivot each macro sets, its measured poses.

    The controller holds absolute targets per axis; a MOV sets the named axes; SPI is only
    accepted with U = V = W = 0 (as PI's C-887 requires). A pose is a MOV followed by its settle
    DEL (the DAQ reads there); the home MOV at the end is not. Returns macro → (pivot or None,
    poses as X Y Z U V W) and checks every macro ends at home.
    """
    state = dict.fromkeys("XYZUVW", 0.0)
    out: dict[str, tuple[list[float] | None, list]] = {}
    name, pivot, targets, moved = None, None, [], False
    for mnemonic, args in commands:
        if mnemonic == "MAC" and args[0] == "BEG":
            name, pivot, targets, moved = args[1], None, [], False
        elif mnemonic == "MAC":
            assert name is not None
            out[name] = (pivot, targets)
            name = None
        elif mnemonic == "SPI":
            assert state["U"] == state["V"] == state["W"] == 0.0, "SPI with rotations set"
            values = dict(zip(args[0::2], map(float, args[1::2]), strict=True))
            pivot = [values[a] for a in args[0::2]]
        elif mnemonic == "MOV":
            state.update(zip(args[0::2], map(float, args[1::2]), strict=True))
            moved = True
        elif mnemonic == "DEL" and moved:
            targets.append([state[a] for a in "XYZUVW"])
            moved = False
    assert all(v == 0.0 for v in state.values()), "the last macro does not return home"
    return out


@pytest.fixture(scope="module")
def request_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("plan") / "request"
    write_dataset(simulate(SCENARIOS["pivot"], 11), folder)
    manifest = (folder / "dataset.toml").read_text()
    manifest = manifest.replace(
        "[hexapod]\n", "[hexapod]\ntravel_mm = [17.0, 17.0, 6.5]\ntilt_deg = [10.0, 10.0, 20.0]\n"
    )
    manifest += "\n[plan]\nposes = 120\nrepeats = 2\nmax_tilt_deg = 1.5\nvalidation_poses = 6\n"
    manifest += '\n[gcs]\nmacro_poses = 50\ntrigger = "dio"\ntrigger_line = 3\nvelocity = 2.5\n'
    (folder / "dataset.toml").write_text(manifest)
    return folder


@pytest.fixture(scope="module")
def plan_dir(request_dir: Path) -> Path:
    out = request_dir.parent / "plan"
    assert main(["plan", str(request_dir), "--out", str(out), "--seed", "3", "--no-curve"]) == 0
    return out


def test_plan_folder_holds_the_documented_files(plan_dir: Path) -> None:
    for name in ("poses.csv", "validation_poses.csv", "plan.gcs", "plan.json", "plan.html"):
        assert (plan_dir / name).is_file(), name
    poses = pl.read_csv(plan_dir / "poses.csv")
    assert poses.columns == ["sensor_id", "repeat", "sample", *POSE_COLUMNS, "expected_delta_mm"]
    assert poses.height == 6 * 2 * 120
    document = json.loads((plan_dir / "plan.json").read_text())
    assert document["settings"]["poses"] == 120 and document["settings"]["repeats"] == 2
    assert document["settings"]["max_tilt_deg"] == 1.5
    for entry in document["sensors"].values():
        for key in ("plan", "paper_grid", "worst_nominal"):
            assert set(entry[key]) >= {"sd_o_x_um", "sd_o_y_um", "sd_o_z_um", "sd_t_deg"}
        assert entry["plan"]["n_samples"] == entry["paper_grid"]["n_samples"] == 120
        assert entry["validation"]["mde_o_x_um"] > 0
    html = (plan_dir / "plan.html").read_text()
    assert "Predicted SD" in html and "MAC START C1P1 … C1P3" in html


def test_macros_are_split_and_carry_the_bench_settings(plan_dir: Path) -> None:
    text = (plan_dir / "plan.gcs").read_text(encoding="ascii")
    macros = replay(parse_gcs(text))
    document = json.loads((plan_dir / "plan.json").read_text())
    assert document["gcs"]["settings"]["macro_poses"] == 50
    for entry in document["sensors"].values():
        assert [len(macros[name][1]) for name in entry["gcs_macros"]] == [50, 50, 20]
    poses = sum(len(targets) for _, targets in macros.values())
    assert text.count("DIO 3 1\n") == text.count("DIO 3 0\n") == poses  # one pulse per pose
    assert text.count("VLS 2.500000\n") == len(document["sensors"])  # once per sensor


def test_plan_check_script_lists_the_preamble_and_every_distinct_pose(plan_dir: Path) -> None:
    commands = parse_gcs((plan_dir / "plan_check.gcs").read_text(encoding="ascii"))
    assert [m for m, _ in commands[:4]] == ["ERR?", "SVO?", "FRF?", "SPI?"]
    assert commands[3][1] == ["R", "S", "T"]
    vmo = [args for m, args in commands if m == "VMO?"]
    poses = pl.read_csv(plan_dir / "poses.csv").filter(pl.col("repeat") == 0)
    distinct = poses.select(*POSE_COLUMNS).unique().height
    assert len(vmo) == len({tuple(a) for a in vmo}) <= distinct
    assert len(vmo) >= distinct - 5  # only poses equal to 6 decimals fold together


def test_bad_gcs_settings_are_refused_naming_the_key(request_dir: Path, tmp_path: Path) -> None:
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(request_dir, bad)
    manifest = (bad / "dataset.toml").read_text().replace('trigger = "dio"', 'trigger = "ttl"')
    (bad / "dataset.toml").write_text(manifest)
    with pytest.raises(InputError, match=r"\[gcs\] trigger must be one of .*got 'ttl'"):
        read_plan_request(bad)
    manifest = manifest.replace("[hexapod]\n", '[hexapod]\npivot_axes = "UVW"\n')
    (bad / "dataset.toml").write_text(manifest)
    with pytest.raises(InputError, match='pivot_axes must be "RST" or "XYZ", got \'UVW\''):
        read_plan_request(bad)


def test_plan_gcs_parses_as_gcs_and_replays_to_the_planned_poses(
    plan_dir: Path, request_dir: Path
) -> None:
    commands = parse_gcs((plan_dir / "plan.gcs").read_text(encoding="ascii"))
    macros = replay(commands)
    document = json.loads((plan_dir / "plan.json").read_text())
    poses = pl.read_csv(plan_dir / "poses.csv").filter(pl.col("repeat") == 0)
    pivot = read_dataset_pivot(request_dir)
    for sid, entry in document["sensors"].items():
        names = entry["gcs_macros"]
        got_pivot = macros[names[0]][0]
        targets = np.array([pose for name in names for pose in macros[name][1]])
        assert all(macros[name][0] is None for name in names[1:])  # the pivot is set once
        np.testing.assert_allclose(got_pivot, pivot, atol=REPLAY_TOL)
        expected = poses.filter(pl.col("sensor_id") == sid).sort("sample")
        xyzuvw = expected.select("l_mm", "m_mm", "n_mm", "alpha_deg", "beta_deg", "gamma_deg")
        np.testing.assert_allclose(targets, xyzuvw.to_numpy(), atol=REPLAY_TOL)


def read_dataset_pivot(folder: Path) -> list[float]:
    import tomllib

    return list(tomllib.loads((folder / "dataset.toml").read_text())["hexapod"]["pivot_mm"])


def test_pi_mapping_u_v_w_is_eq6_about_the_pivot(plan_dir: Path, request_dir: Path) -> None:
    # PI: rotations about axes through the pivot that move with the platform, U then V then W,
    # translations along fixed axes: p' = Rx(U) Ry(V) Rz(W) (p − c) + c + (X, Y, Z). Built here
    # from elementary rotations composed intrinsically, against the dataset's Eq. 13 planes.
    def elementary(axis: int, angle_deg: float) -> np.ndarray:
        c, s = np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))
        i, j = [(1, 2), (0, 2), (0, 1)][axis]
        m = np.eye(3)
        m[i, i], m[j, j] = c, c
        m[i, j], m[j, i] = (-s, s) if axis != 1 else (s, -s)
        return m

    _, targets = next(iter(replay(parse_gcs((plan_dir / "plan.gcs").read_text())).values()))
    pivot = np.array(read_dataset_pivot(request_dir))
    for x, y, z, u, v, w in targets[:20]:
        moving = elementary(0, u) @ elementary(1, v) @ elementary(2, w)  # intrinsic U → V → W
        np.testing.assert_allclose(
            moving, rotation_matrices(np.radians([[u, v, w]]))[0], atol=1e-12
        )
        plane0 = Plane.from_coefficients([0.01, -0.02, 1.0], -130.0)
        point0 = np.array([10.0, 20.0, 130.0 - 0.01 * 10.0 + 0.02 * 20.0])
        moved = moving @ (point0 - pivot) + pivot + np.array([x, y, z])
        normals, offsets = pose_planes(plane0, [[u, v, w]], [[x, y, z]], pivot)
        assert abs(normals[0] @ moved + offsets[0]) < 1e-9


def test_simulate_plan_reads_exactly_the_planned_poses_within_range(
    plan_dir: Path, request_dir: Path
) -> None:
    acquired = request_dir.parent / "acquired"
    assert (
        main(
            [
                "simulate",
                str(acquired),
                "--scenario",
                "pivot",
                "--seed",
                "11",
                "--plan",
                str(plan_dir),
            ]
        )
        == 0
    )
    dataset = read_dataset(acquired)
    assert not dataset.quarantined("calibration/poses.csv")  # no reading left the range
    planned = pl.read_csv(plan_dir / "poses.csv").sort("sensor_id", "repeat", "sample")
    got = dataset.poses.sort("sensor_id", "repeat", "sample")
    assert got.height == planned.height
    np.testing.assert_allclose(
        got.select(POSE_COLUMNS).to_numpy(), planned.select(POSE_COLUMNS).to_numpy()
    )
    # Readings land where the plan expects them, up to the nominal's error (twin jitter ≈ 0.5 mm).
    offset = got["delta_mm"].to_numpy() - planned["expected_delta_mm"].to_numpy()
    assert np.abs(offset).max() < 2.5
    assert dataset.manifest.pivot_mm == tuple(read_dataset_pivot(request_dir))
    validation = pl.read_csv(plan_dir / "validation_poses.csv")
    assert dataset.validation_planes is not None
    assert dataset.validation_planes.height == validation.height


def test_plan_refuses_a_sensor_without_a_nominal(tmp_path: Path, request_dir: Path) -> None:
    folder = tmp_path / "req"
    folder.mkdir()
    (folder / "calibration").mkdir()
    (folder / "dataset.toml").write_text((request_dir / "dataset.toml").read_text())
    (folder / "calibration" / "plane.csv").write_text("nx,ny,nz,d_mm\n0,0,1,-130\n")
    (folder / "sensors.csv").write_text(
        "sensor_id,positioner,range_min_mm,range_max_mm\nS1,SP 1,0.4,3.6\n"
    )
    assert main(["plan", str(folder), "--out", str(tmp_path / "p")]) == 1
    with pytest.raises(Exception, match="sensor S1 has no nominal o_x_mm … t_z"):
        read_plan_request(folder)


def test_plan_keys_are_known_manifest_keys() -> None:
    assert set(PLAN_KEYS) == set(KNOWN_KEYS["plan"])
    assert {"travel_mm", "tilt_deg", "pivot_axes"} <= set(KNOWN_KEYS["hexapod"])
    assert set(GCS_KEYS) == set(KNOWN_KEYS["gcs"])


def test_plan_help_shows_an_example(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["plan", "--help"])
    out = capsys.readouterr().out
    assert "example" in out and "--nominal" in out and "--max-tilt-deg" in out
