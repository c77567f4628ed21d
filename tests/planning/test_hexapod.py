"""Strut lengths by inverse kinematics: known truths, the H-811-class default, the plan's use."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from pipelines.cli import main
from pipelines.errors import InputError
from pipelines.iotools.plans import read_plan_request
from pipelines.planning.hexapod import (
    H811_TILT_DEG,
    H811_TRAVEL_MM,
    HexapodGeometry,
    check_geometry,
    h811_geometry,
    strut_lengths_mm,
    strut_margin_mm,
)
from pipelines.planning.limits import PlanError, PlanLimits, check_struts
from pipelines.simulation import SCENARIOS, simulate, write_dataset

LENGTH_TOL_MM = 1e-9


def test_a_vertical_move_lengthens_every_strut_by_pythagoras() -> None:
    geometry = h811_geometry()
    home = strut_lengths_mm(geometry, np.zeros((1, 6)), np.zeros(3))[0]
    horizontal = np.linalg.norm(
        geometry.platform_joints_mm[:, :2] - geometry.base_joints_mm[:, :2], axis=1
    )
    height = geometry.platform_joints_mm[:, 2] - geometry.base_joints_mm[:, 2]
    np.testing.assert_allclose(home, np.hypot(horizontal, height), atol=LENGTH_TOL_MM)
    raised = strut_lengths_mm(geometry, np.array([[0, 0, 0, 0, 0, 3.0]]), np.zeros(3))[0]
    np.testing.assert_allclose(raised, np.hypot(horizontal, height + 3.0), atol=LENGTH_TOL_MM)


def test_a_rotation_about_the_pivot_moves_the_joints_by_eq_6() -> None:
    geometry = h811_geometry()
    pivot = np.array([0.0, 0.0, 30.0])
    pose = np.array([[2.0, -1.0, 5.0, 0.5, 0.2, -0.3]])
    angle = np.radians(pose[0, :3])
    rx = np.array(
        [
            [1, 0, 0],
            [0, np.cos(angle[0]), -np.sin(angle[0])],
            [0, np.sin(angle[0]), np.cos(angle[0])],
        ]
    )
    ry = np.array(
        [
            [np.cos(angle[1]), 0, np.sin(angle[1])],
            [0, 1, 0],
            [-np.sin(angle[1]), 0, np.cos(angle[1])],
        ]
    )
    rz = np.array(
        [
            [np.cos(angle[2]), -np.sin(angle[2]), 0],
            [np.sin(angle[2]), np.cos(angle[2]), 0],
            [0, 0, 1],
        ]
    )
    moved = (rx @ ry @ rz @ (geometry.platform_joints_mm - pivot).T).T + pivot + pose[0, 3:]
    expected = np.linalg.norm(moved - geometry.base_joints_mm, axis=1)
    np.testing.assert_allclose(strut_lengths_mm(geometry, pose, pivot)[0], expected, atol=1e-9)


def test_the_h811_default_reaches_each_datasheet_limit_alone_but_not_together() -> None:
    geometry = h811_geometry()
    margins = []
    for axis, limit in enumerate((*H811_TILT_DEG, *H811_TRAVEL_MM)):
        for sign in (-1.0, 1.0):
            pose = np.zeros((1, 6))
            pose[0, axis] = sign * limit
            margins.append(strut_margin_mm(geometry, pose, np.zeros(3))[0])
    assert min(margins) == pytest.approx(0.0, abs=1e-9)  # the stroke is set by one of them
    corner = np.array([[0.0, 0.0, 0.0, *H811_TRAVEL_MM]])
    assert strut_margin_mm(geometry, corner, np.zeros(3))[0] < -5.0
    limits = PlanLimits(geometry=geometry)
    with pytest.raises(PlanError, match=r"pose 0: a strut would leave its range .* by \d"):
        check_struts(corner, limits, np.zeros(3))


def test_a_geometry_whose_pose_0_breaks_the_struts_is_refused() -> None:
    geometry = h811_geometry()
    with pytest.raises(ValueError, match="pose 0 is outside strut_mm"):
        check_geometry(
            HexapodGeometry(geometry.base_joints_mm, geometry.platform_joints_mm, (1.0, 2.0))
        )


@pytest.fixture(scope="module")
def request_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("hexapod") / "request"
    write_dataset(simulate(SCENARIOS["planning"], 5), folder)
    with (folder / "dataset.toml").open("a") as handle:
        handle.write("\n[plan]\nposes = 40\nmax_tilt_deg = 3.0\nvalidation_poses = 4\n")
    return folder


def test_every_planned_pose_is_inside_the_declared_struts_and_the_margin_is_reported(
    request_dir: Path, tmp_path: Path
) -> None:
    geometry = h811_geometry()
    low, high = geometry.strut_mm
    tight = (low + 2.0, high - 2.0)  # a hexapod with 2 mm less stroke each way
    declared = tmp_path / "request"
    shutil.copytree(request_dir, declared)
    text = (declared / "dataset.toml").read_text()
    text = text.replace(
        "[hexapod]\n",
        "[hexapod]\n"
        f"base_joints_mm = {geometry.base_joints_mm.tolist()}\n"
        f"platform_joints_mm = {geometry.platform_joints_mm.tolist()}\n"
        f"strut_mm = {list(tight)}\n",
    )
    (declared / "dataset.toml").write_text(text)
    out = tmp_path / "plan"
    assert main(["plan", str(declared), "--out", str(out), "--no-curve"]) == 0
    document = json.loads((out / "plan.json").read_text())
    assert document["settings"]["hexapod_geometry"]["strut_mm"] == list(tight)
    assert document["settings"]["hexapod_geometry"]["source"] == "dataset.toml"
    for entry in document["sensors"].values():
        assert entry["strut_margin_mm"] >= 0.0


def test_partial_geometry_is_refused(request_dir: Path, tmp_path: Path) -> None:
    declared = tmp_path / "request"
    shutil.copytree(request_dir, declared)
    text = (
        (declared / "dataset.toml")
        .read_text()
        .replace("[hexapod]\n", "[hexapod]\nstrut_mm = [80.0, 98.0]\n")
    )
    (declared / "dataset.toml").write_text(text)
    with pytest.raises(
        InputError, match=r"\['strut_mm'\] given without \['base_joints_mm', 'platform_joints_mm'\]"
    ):
        read_plan_request(declared)
