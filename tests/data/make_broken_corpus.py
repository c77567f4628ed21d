"""Generate tests/data/broken/: a small valid dataset and copies of it with ONE defect each.

Run from the repository root: ``python tests/data/make_broken_corpus.py``. The output is committed;
rerunning reproduces it byte for byte (seeded). See tests/data/broken/README.md for the cases.
"""

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from pipelines.geometry import Plane, rotation_matrices, transport_plane
from pipelines.simulation.forward import exact_readings_mm
from pipelines.simulation.poses import paper_pose_grid

OUT = Path(__file__).parent / "broken"
SEED = 20261201
NOISE_MM = 0.001  # 1 µm reading noise
TRACKER_NOISE_MM = 0.005
PLANE0 = Plane.from_coefficients([0.0, 0.0, 1.0], -30.0)  # z = 30 mm in CPCS
TRUTH = {
    "S1": (np.array([1.5, -2.0, 32.5]), np.array([0.01, 0.02, -1.0])),
    "S2": (np.array([-3.0, 1.0, 32.0]), np.array([-0.03, 0.01, -1.0])),
}
POSITIONER = {"S1": "SP 1", "S2": "SP 2"}
HOLES_CPCS = {
    "H1": (0.0, 0.0, 0.0),
    "H2": (100.0, 0.0, 0.0),
    "H3": (0.0, 100.0, 0.0),
    "H4": (100.0, 100.0, 5.0),
    "H5": (200.0, 0.0, 0.0),
    "H6": (300.0, 0.0, 0.0),
}
STATION_HOLES = ("H1", "H2", "H3", "H4")
#: CPCS → WCS per station: rotation angles [deg] and translation [mm].
STATIONS = {
    "S1": ((0.0, 0.0, 30.0), (5000.0, 200.0, 1500.0)),
    "S2": ((0.0, 0.0, -60.0), (5800.0, -300.0, 1500.0)),
}
POSE_HEADER = "sensor_id,repeat,sample,alpha_deg,beta_deg,gamma_deg,l_mm,m_mm,n_mm,delta_mm"


def _unit(v: np.ndarray) -> np.ndarray:
    return np.asarray(v / np.linalg.norm(v), dtype=np.float64)


def _readings(sid: str, design: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    origin, direction = TRUTH[sid]
    normals, offsets = transport_plane(
        PLANE0, rotation_matrices(np.deg2rad(design[:, :3])), design[:, 3:]
    )
    exact = exact_readings_mm(origin, _unit(direction), normals, offsets)
    return exact + rng.normal(0.0, NOISE_MM, size=exact.shape)


def _pose_lines(sid: str, design: np.ndarray, rng: np.random.Generator) -> list[str]:
    delta = _readings(sid, design, rng)
    return [
        f"{sid},0,{i}," + ",".join(f"{v:.4f}" for v in pose) + f",{d:.6f}"
        for i, (pose, d) in enumerate(zip(design, delta, strict=True))
    ]


def _design() -> np.ndarray:
    """Tilts about X and Y (±0.6° in 0.3° steps) and moves along the normal (±1 mm, 0.5 mm)."""
    return paper_pose_grid(translation_step_mm=0.5)


def _translation_only() -> np.ndarray:
    design = _design().copy()
    design[:, :3] = 0.0
    return design


def valid_files(rng: np.random.Generator, translation_only: str | None = None) -> dict[str, str]:
    """relpath → text of the valid base dataset (or with one sensor's poses translation-only)."""
    poses = [POSE_HEADER]
    for sid in TRUTH:
        design = _translation_only() if sid == translation_only else _design()
        poses += _pose_lines(sid, design, rng)
    tracker = ["sensor_id,hole_id,x_mm,y_mm,z_mm,u_mm"]
    for sid, (angles, shift) in STATIONS.items():
        rotation = rotation_matrices(np.deg2rad(np.array([angles])))[0]
        for hid in STATION_HOLES:
            p = rotation @ np.array(HOLES_CPCS[hid]) + np.array(shift)
            p += rng.normal(0.0, TRACKER_NOISE_MM, size=3)
            tracker.append(f"{sid},{hid},{p[0]:.4f},{p[1]:.4f},{p[2]:.4f},{TRACKER_NOISE_MM}")
    vplanes = ["sensor_id,pose_id,nx,ny,nz,d_mm"]
    vreadings = ["sensor_id,pose_id,delta_mm"]
    validation_design = np.array(
        [
            [0.2, -0.1, 0.0, 0.0, 0.0, 0.3],
            [-0.4, 0.3, 0.0, 0.0, 0.0, -0.5],
            [0.1, 0.5, 0.0, 0.0, 0.0, 0.8],
        ]
    )
    normals, offsets = transport_plane(
        PLANE0, rotation_matrices(np.deg2rad(validation_design[:, :3])), validation_design[:, 3:]
    )
    for sid in TRUTH:
        for k in range(len(validation_design)):
            n, d = normals[k], offsets[k]
            vplanes.append(f"{sid},V{k + 1},{n[0]:.9f},{n[1]:.9f},{n[2]:.9f},{d:.6f}")
            for delta in _readings(sid, validation_design[k : k + 1].repeat(2, axis=0), rng):
                vreadings.append(f"{sid},V{k + 1},{delta:.6f}")
    distances = ["sensor_id,time,delta_mm"]
    time_s = np.arange(0.0, 40.0, 2.0)
    for sid in TRUTH:
        base = 2.5 if sid == "S1" else 2.4
        drift = np.where(time_s < 20.0, 0.0, 0.012)  # 12 µm step in the second stage
        for t, delta in zip(
            time_s, base + drift + rng.normal(0, NOISE_MM, time_s.size), strict=True
        ):
            distances.append(f"{sid},{t:.1f},{delta:.6f}")
    sensors = ["sensor_id,positioner,range_min_mm,range_max_mm"]
    sensors += [f"{sid},{POSITIONER[sid]},0.5,4.5" for sid in TRUTH]
    holes = ["hole_id,x_mm,y_mm,z_mm"] + [f"{h},{x},{y},{z}" for h, (x, y, z) in HOLES_CPCS.items()]
    return {
        "dataset.toml": '[dataset]\nid = "valid"\ndescription = "broken-corpus base: 2 sensors"\n\n'
        '[calibration]\nbins = 20\n\n[monitoring]\nbaseline_stage = "Prewrite"\n',
        "sensors.csv": "\n".join(sensors) + "\n",
        "calibration/poses.csv": "\n".join(poses) + "\n",
        "calibration/plane.csv": "nx,ny,nz,d_mm\n0,0,1,-30\n",
        "calibration/datum_holes.csv": "\n".join(holes) + "\n",
        "tracker/datum_holes.csv": "\n".join(tracker) + "\n",
        "validation/planes.csv": "\n".join(vplanes) + "\n",
        "validation/readings.csv": "\n".join(vreadings) + "\n",
        "monitoring/distances.csv": "\n".join(distances) + "\n",
        "monitoring/stages.csv": "stage,start,end\nPrewrite,0.0,20.0\nJoin,20.0,40.0\n",
    }


Edit = Callable[[dict[str, str | None]], None]


def _replace_lines(relpath: str, change: Callable[[list[str]], list[str]]) -> Edit:
    def edit(files: dict[str, str | None]) -> None:
        text = files[relpath]
        assert text is not None
        files[relpath] = "\n".join(change(text.splitlines())) + "\n"

    return edit


def _set_field(line: str, index: int, value: str) -> str:
    fields = line.split(",")
    fields[index] = value
    return ",".join(fields)


def _s2_rows(lines: list[str]) -> list[int]:
    return [i for i, line in enumerate(lines) if line.startswith("S2,")]


def _nan_for_s2(lines: list[str]) -> list[str]:
    rows = _s2_rows(lines)
    for i in (rows[3], rows[40], rows[77]):
        lines[i] = _set_field(lines[i], 9, "NaN")
    return lines


def _duplicates(lines: list[str]) -> list[str]:
    return [*lines[:11], lines[10], lines[10], *lines[11:]]  # sample 9 of S1 twice more


def _unknown_sensor(lines: list[str]) -> list[str]:
    return [*lines, *(line.replace("S1,", "S9,", 1) for line in lines[1:6])]


def _tracker_two_holes(lines: list[str]) -> list[str]:
    return [line for line in lines if not line.startswith(("S2,H3,", "S2,H4,"))]


def _tracker_collinear(lines: list[str]) -> list[str]:
    """S1's station measures H1, H2, H5, H6: all on the CPCS x axis."""
    angles, shift = STATIONS["S1"]
    rotation = rotation_matrices(np.deg2rad(np.array([angles])))[0]
    rows = []
    for hid in ("H1", "H2", "H5", "H6"):
        p = rotation @ np.array(HOLES_CPCS[hid]) + np.array(shift)
        rows.append(f"S1,{hid},{p[0]:.4f},{p[1]:.4f},{p[2]:.4f},{TRACKER_NOISE_MM}")
    return [lines[0], *rows, *(line for line in lines[1:] if not line.startswith("S1,"))]


def _drop(relpath: str) -> Edit:
    def edit(files: dict[str, str | None]) -> None:
        files[relpath] = None

    return edit


def _set(relpath: str, text: str) -> Edit:
    def edit(files: dict[str, str | None]) -> None:
        files[relpath] = text

    return edit


def _sensor_row(row: str) -> Edit:
    """sensors.csv with S2's row replaced by ``row``."""
    return _replace_lines(
        "sensors.csv", lambda lines: [row if line.startswith("S2,") else line for line in lines]
    )


def _plane_points_one_off(files: dict[str, str | None]) -> None:
    """plane.csv → a 5 × 5 grid of exact CMM points on z = 30 mm; point 8 is 1 mm off."""
    files["calibration/plane.csv"] = None
    rows = ["x_mm,y_mm,z_mm"]
    for k, (x, y) in enumerate((x, y) for x in range(-40, 41, 20) for y in range(-40, 41, 20)):
        rows.append(f"{x}.0,{y}.0,{31.0 if k == 7 else 30.0}")
    files["calibration/plane_points.csv"] = "\n".join(rows) + "\n"


def _toml(text: str) -> Edit:
    def edit(files: dict[str, str | None]) -> None:
        toml = files["dataset.toml"]
        assert toml is not None
        files["dataset.toml"] = toml.replace("[calibration]\nbins = 20\n", text)

    return edit


#: Cases whose folder is written by hand after the files (a link cannot be a text file).
LINK_CASES = {"symlink_out_of_dataset": ("validation/readings.csv", "../../valid.truth.json")}

CASES: dict[str, Edit] = {
    "missing_sensors_csv": _drop("sensors.csv"),
    "missing_column": _replace_lines(
        "calibration/poses.csv", lambda lines: [line.rsplit(",", 1)[0] for line in lines]
    ),
    "text_in_float_column": _replace_lines(
        "calibration/poses.csv",
        lambda lines: [*lines[:7], _set_field(lines[7], 9, "2.51O3"), *lines[8:]],
    ),
    "nan_readings": _replace_lines("calibration/poses.csv", _nan_for_s2),
    "duplicate_samples": _replace_lines("calibration/poses.csv", _duplicates),
    "unknown_sensor_id": _replace_lines("calibration/poses.csv", _unknown_sensor),
    "two_datum_holes": _replace_lines("tracker/datum_holes.csv", _tracker_two_holes),
    "collinear_holes": _replace_lines("tracker/datum_holes.csv", _tracker_collinear),
    "empty_poses": _set("calibration/poses.csv", POSE_HEADER + "\n"),
    "empty_poses_zero_bytes": _set("calibration/poses.csv", ""),
    "unparsable_toml": _set("dataset.toml", '[dataset]\nid = "unparsable_toml"\nbins = = 20\n'),
    # issue 12: nothing vanishes, nothing leaks, nothing is silently wrong
    "sensor_inverted_range": _sensor_row("S2,SP 2,4.5,0.5"),
    "sensor_nan_range": _sensor_row("S2,SP 2,NaN,4.5"),
    "sensor_id_with_slash": _sensor_row("S/2,SP 2,0.5,4.5"),
    "sensor_id_formula": _sensor_row("=S2,SP 2,0.5,4.5"),
    "sensor_conflicting_rows": _replace_lines(
        "sensors.csv", lambda lines: [*lines, "S2,SP 2,0.5,3.5"]
    ),
    "sensors_header_only": _replace_lines("sensors.csv", lambda lines: lines[:1]),
    "semicolon_sensors": _replace_lines(
        "sensors.csv", lambda lines: [line.replace(",", ";") for line in lines]
    ),
    "dataset_id_dot_dot": _set("dataset.toml", '[dataset]\nid = ".."\n'),
    "bins_too_many": _toml("[calibration]\nbins = 1000000000\n"),
    "overlapping_stages": _set(
        "monitoring/stages.csv", "stage,start,end\nPrewrite,0.0,25.0\nJoin,20.0,40.0\n"
    ),
    "unknown_baseline_stage": lambda files: files.update(
        {"dataset.toml": str(files["dataset.toml"]).replace('"Prewrite"', '"Nope"')}
    ),
    "formula_positioner": _replace_lines(
        "sensors.csv",
        lambda lines: [
            line.replace("SP 2", '"=HYPERLINK(""http://evil"",""x"")"') for line in lines
        ],
    ),
    "plane_points_outlier": _plane_points_one_off,
}


def _write(folder: Path, files: dict[str, str | None]) -> None:
    if folder.exists():
        shutil.rmtree(folder)
    for relpath, text in files.items():
        if text is None:
            continue
        path = folder / relpath
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")


def _with_id(files: dict[str, str | None], case: str) -> dict[str, str | None]:
    toml = files["dataset.toml"]
    if toml is not None and 'id = "valid"' in toml:
        files["dataset.toml"] = toml.replace('id = "valid"', f'id = "{case}"')
    return files


def main() -> None:
    """Write valid/, every broken case, and valid.truth.json beside them."""
    base = valid_files(np.random.default_rng(SEED))
    _write(OUT / "valid", dict(base))
    for case, edit in CASES.items():
        files: dict[str, str | None] = dict(base)
        edit(files)
        _write(OUT / case, _with_id(files, case))
    for case, (relpath, target) in LINK_CASES.items():
        files = _with_id(dict(base), case)
        files[relpath] = None
        _write(OUT / case, files)
        (OUT / case / relpath).symlink_to(target)
    shifted = valid_files(np.random.default_rng(SEED), translation_only="S2")
    _write(OUT / "translation_only_poses", _with_id(dict(shifted), "translation_only_poses"))
    truth = {
        sid: {"origin_cpcs_mm": o.tolist(), "direction_cpcs": _unit(t).tolist()}
        for sid, (o, t) in TRUTH.items()
    }
    (OUT / "valid.truth.json").write_text(json.dumps(truth, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
