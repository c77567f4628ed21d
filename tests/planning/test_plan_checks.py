"""`microdisp plan` checks its request as `run` checks a dataset (pipelines.planning.checks):
every refused sensor named with its reason, options bounded, errors naming key or file, and a
plan folder that appears whole or not at all. Each case is a small request with ONE defect."""

import re
from pathlib import Path

import pytest

from pipelines.cli import main

MANIFEST = """[dataset]
id = "req"
description = "plan request"

[hexapod]
pivot_mm = [0.0, 0.0, 0.0]
travel_mm = [17.0, 17.0, 6.5]
tilt_deg = [10.0, 10.0, 20.0]

[plan]
poses = 60
validation_poses = 4
"""
HEADER = "sensor_id,positioner,range_min_mm,range_max_mm,o_x_mm,o_y_mm,o_z_mm,t_x,t_y,t_z"
S1 = "S1,SP 1,0.5,4.5,1.5,-2.0,32.5,0.01,0.02,-1.0"
S2 = "S2,SP 2,0.5,4.5,-3.0,1.0,32.0,-0.03,0.01,-1.0"


def request(tmp_path: Path, s2: str = S2, manifest: str = MANIFEST) -> Path:
    """Two sensors 2.5 and 2 mm above the plane z = 30 mm (CPCS), beams pointing down."""
    folder = tmp_path / "request"
    (folder / "calibration").mkdir(parents=True)
    (folder / "dataset.toml").write_text(manifest)
    (folder / "calibration" / "plane.csv").write_text("nx,ny,nz,d_mm\n0,0,1,-30\n")
    (folder / "sensors.csv").write_text("\n".join([HEADER, S1, s2]) + "\n")
    return folder


def plan(folder: Path, out: Path, *options: str) -> int:
    return main(["plan", str(folder), "--out", str(out), "--no-curve", *options])


def last_error(capsys: pytest.CaptureFixture[str]) -> str:
    return [x for x in capsys.readouterr().err.splitlines() if x.startswith("microdisp: ")][-1]


def test_a_valid_request_is_planned_whole(tmp_path: Path) -> None:
    out = tmp_path / "plan"
    assert plan(request(tmp_path), out) == 0
    names = {"poses.csv", "validation_poses.csv", "plan.gcs", "plan_check.gcs", "plan.json"}
    names |= {"plan.html"}
    assert {p.name for p in out.iterdir()} == names
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


@pytest.mark.parametrize(
    ("s2", "reason"),
    [
        (S2.replace("-3.0,", "nan,", 1), "sensors.csv line 3: o_x_mm is NaN"),
        (S2.replace("-0.03,0.01,-1.0", "0,0,0"), "sensors.csv line 3: nominal t is zero"),
        (
            S2.replace("-0.03,0.01,-1.0", "0.03,-0.01,1.0"),
            "sensors.csv: its nominal beam points away from the calibration plane (the plane "
            "is 2 mm behind O along t)",
        ),
        (
            S2.replace("-0.03,0.01,-1.0", "1.0,0.0,0.0"),
            "sensors.csv: its nominal beam runs along the calibration plane and never meets it",
        ),
        (
            S2.replace("32.0,", "80.0,"),
            "sensors.csv: the plane is 50.02 mm along its beam, and the hexapod's travel moves "
            "it by at most ±6.5 mm: it never reaches the reading window 0.55–4.45 mm",
        ),
    ],
    ids=["nan_nominal", "zero_direction", "pointing_away", "parallel", "unreachable"],
)
def test_a_sensor_that_cannot_be_planned_is_refused_by_name(
    s2: str, reason: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Never dropped, never planned silently, never a ZeroDivisionError: exit 1, S2 named with
    its reason, and no plan folder."""
    out = tmp_path / "plan"
    assert plan(request(tmp_path, s2), out) == 1
    assert last_error(capsys) == (
        f"microdisp: the request cannot be planned: sensor S2 refused: {reason}"
    )
    assert not out.exists()


def test_poses_beyond_the_bound_are_refused_at_once_with_the_bound_in_help(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as stop:
        plan(request(tmp_path), tmp_path / "plan", "--poses", "1000000000")
    assert stop.value.code == 1  # the CLI's usage errors exit 1 (EXIT_CODES_TEXT)
    assert "argument --poses: --poses must be from 12 to 20000, got 1000000000" in (
        capsys.readouterr().err
    )
    with pytest.raises(SystemExit):
        main(["plan", "--help"])
    text = re.sub(r"\s+", " ", capsys.readouterr().out)
    assert "poses per calibration run, 12 to 20000" in text
    assert "calibration runs per sensor, 1 to 100" in text


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ("repeats = 1000\n", "[plan] repeats (or --repeats) must be from 1 to 100, got 1000"),
        ("poses = 1000000000\n", "[plan] poses (or --poses) must be from 12 to 20000"),
        (
            "margin_mm = 2.5\n",
            "sensor S1 refused: sensors.csv: [plan] margin_mm = 2.5 (dataset.toml) empties its "
            "reading window 0.5–4.5 mm; sensor S2 refused: sensors.csv: [plan] margin_mm = 2.5",
        ),
    ],
)
def test_a_plan_setting_out_of_bounds_names_its_key_and_file(
    extra: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    manifest = MANIFEST.replace("poses = 60\n", "") if "poses" in extra else MANIFEST
    out = tmp_path / "plan"
    assert plan(request(tmp_path, manifest=manifest + extra), out) == 1
    assert message in last_error(capsys)
    assert not out.exists()


def test_an_interrupted_plan_leaves_nothing_that_looks_like_a_plan(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Stopped while the page is rendered (after poses.csv is written): no plan folder, no
    temporary folder left; an earlier plan in its place is kept."""
    from pipelines.reporting import plan_page

    def interrupted(document: object) -> str:
        raise KeyboardInterrupt

    monkeypatch.setattr(plan_page, "render_plan_html", interrupted)
    out = tmp_path / "plan"
    assert plan(request(tmp_path), out) == 130
    assert sorted(p.name for p in tmp_path.iterdir()) == ["request"]
