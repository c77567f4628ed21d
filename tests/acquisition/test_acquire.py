"""``microdisp acquire`` end to end through PIPython against the GCS twin controller."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pytest

from pipelines.acquisition.gcs_server import Faults, TwinController, Workspace
from pipelines.cli import main

POS_TOL = 1e-6  # POS? answers 6 decimals: the measured pose is the commanded one to 1 nm, 1 µ°
JOURNAL = Path("acquisition/journal.jsonl")


def journal_poses(out: Path) -> list[dict[str, Any]]:
    lines = (out / JOURNAL).read_text().splitlines()
    return [r for r in map(json.loads, lines) if r["event"] == "pose"]


def keys(records: list[dict[str, Any]]) -> list[tuple[str, int, int]]:
    return [(r["sensor_id"], r["repeat"], r["sample"]) for r in records]


def plan_size(plan_dir: Path) -> int:
    return pl.read_csv(plan_dir / "poses.csv").height


def test_acquire_writes_a_dataset_run_accepts(
    plan_dir: Path, controller: TwinController, argv: Callable[..., list[str]], tmp_path: Path
) -> None:
    out = tmp_path / "acquired"
    assert main(argv(plan_dir, controller.port, out, "--trigger-line", "2")) == 0
    poses = pl.read_csv(out / "calibration/poses.csv")
    plan = pl.read_csv(plan_dir / "poses.csv")
    assert poses.height == plan.height
    joined = poses.join(plan, on=["sensor_id", "repeat", "sample"])
    for column in ("alpha_deg", "beta_deg", "gamma_deg", "l_mm", "m_mm", "n_mm"):
        np.testing.assert_allclose(joined[column], joined[f"{column}_right"], atol=POS_TOL)
    assert poses["delta_mm"].is_between(0.0, 4.0).all()
    assert sorted(keys(journal_poses(out))) == sorted(set(keys(journal_poses(out))))
    assert controller.state.dio_pulses == {2: plan.height}  # one trigger pulse per reading
    mnemonics = controller.mnemonics()
    assert mnemonics.index("VMO?") < mnemonics.index("MOV")  # every pose checked first
    assert mnemonics.count("VMO?") == plan.height
    assert controller.state.bench.target.tolist() == [0.0] * 6  # home at the end
    assert main(["validate", str(out)]) == 0


def test_unreachable_poses_are_refused_before_the_first_move(
    plan_dir: Path, twin_factory: Callable[..., TwinController], argv: Callable[..., list[str]],
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    with twin_factory(workspace=Workspace(travel_mm=(17.0, 17.0, 0.5))) as twin:
        assert main(argv(plan_dir, twin.port, tmp_path / "out")) == 1
        assert "MOV" not in twin.mnemonics()
    err = capsys.readouterr().err
    assert "poses are unreachable (VMO? = 0)" in err and "nothing was moved" in err
    assert not (tmp_path / "out").exists()  # nothing left: the same --out takes a new plan


def test_pivot_axes_are_checked_with_spi_query(
    plan_dir: Path, twin_factory: Callable[..., TwinController], argv: Callable[..., list[str]],
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    with twin_factory(pivot_axes="XYZ") as twin:
        assert main(argv(plan_dir, twin.port, tmp_path / "a")) == 1
        assert "MOV" not in twin.mnemonics()
        assert "controller refused qSPI" in capsys.readouterr().err
        twin.state.bench.pivot_mm = np.array([0.0, 0.0, 5.0])  # not the plan's: acquire sets it
        assert main(argv(plan_dir, twin.port, tmp_path / "b", "--pivot-axes", "XYZ")) == 0
        assert "SPI" in twin.mnemonics()
        np.testing.assert_array_equal(twin.state.bench.pivot_mm, [0.0, 0.0, 0.0])


def test_a_dropped_link_stops_the_run_and_a_rerun_resumes_it(
    plan_dir: Path, twin_factory: Callable[..., TwinController], argv: Callable[..., list[str]],
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    out = tmp_path / "out"
    with twin_factory(faults=Faults(drop_at_move=6)) as twin:
        assert main(argv(plan_dir, twin.port, out)) == 1
        assert "link to the controller lost" in capsys.readouterr().err
        assert len(journal_poses(out)) == 5
        assert pl.read_csv(out / "calibration/poses.csv").height == 5  # consistent partial set
        assert main(["validate", str(out)]) == 2  # a dataset: its measured sensor can be run
        assert main(argv(plan_dir, twin.port, out)) == 0
    got = keys(journal_poses(out))
    assert len(got) == len(set(got)) == plan_size(plan_dir)


def test_a_controller_error_halts_and_names_the_gcs_error(
    plan_dir: Path, twin_factory: Callable[..., TwinController], argv: Callable[..., list[str]],
    tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    with twin_factory(faults=Faults(error_at_move=3, error_code=5)) as twin:
        assert main(argv(plan_dir, twin.port, tmp_path / "out")) == 1
        after = twin.mnemonics()[[i for i, m in enumerate(twin.mnemonics()) if m == "MOV"][-1] :]
        assert {"HLT", "STP"} <= set(after)
    err = capsys.readouterr().err
    assert "controller refused MOV: GCS error" in err and "5" in err
    assert len(journal_poses(tmp_path / "out")) == 2


def _spawn(args: list[str]) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    return subprocess.Popen(
        [sys.executable, "-m", "pipelines.cli", *args],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def _wait_for_poses(out: Path, n: int, process: subprocess.Popen[str]) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if (out / JOURNAL).is_file() and len(journal_poses_tolerant(out)) >= n:
            return
        assert process.poll() is None, process.communicate()
        time.sleep(0.01)
    raise AssertionError(f"fewer than {n} poses journaled in 60 s")


def journal_poses_tolerant(out: Path) -> list[str]:
    return [line for line in (out / JOURNAL).read_text().splitlines() if '"pose"' in line]


def test_resume_after_sigkill_loses_and_doubles_nothing(
    plan_dir: Path, twin_factory: Callable[..., TwinController], argv: Callable[..., list[str]],
    tmp_path: Path,
) -> None:  # fmt: skip
    out = tmp_path / "out"
    with twin_factory(move_time_s=0.02) as twin:
        process = _spawn(argv(plan_dir, twin.port, out))
        _wait_for_poses(out, 10, process)
        process.kill()  # SIGKILL: no clean-up at all
        process.communicate(timeout=30)
        before = len(journal_poses(out))
        assert 10 <= before < plan_size(plan_dir)
        assert main(argv(plan_dir, twin.port, out)) == 0
    got = keys(journal_poses(out))
    assert len(got) == len(set(got)) == plan_size(plan_dir)
    poses = pl.read_csv(out / "calibration/poses.csv")
    assert poses.height == plan_size(plan_dir)
    assert poses.select("sensor_id", "repeat", "sample").is_unique().all()


def test_sigterm_halts_the_hexapod_and_keeps_a_consistent_partial_dataset(
    plan_dir: Path, twin_factory: Callable[..., TwinController], argv: Callable[..., list[str]],
    tmp_path: Path,
) -> None:  # fmt: skip
    out = tmp_path / "out"
    with twin_factory(move_time_s=0.02) as twin:
        process = _spawn(argv(plan_dir, twin.port, out))
        _wait_for_poses(out, 5, process)
        process.send_signal(signal.SIGTERM)
        _, err = process.communicate(timeout=30)
        assert process.returncode == 128 + signal.SIGTERM, err
        assert "the hexapod was halted (HLT, STP)" in err
        mnemonics = twin.mnemonics()
        last_move = max(i for i, m in enumerate(mnemonics) if m == "MOV")
        assert {"HLT", "STP"} <= set(mnemonics[last_move:])
    records = journal_poses(out)
    poses = pl.read_csv(out / "calibration/poses.csv")
    assert poses.height == len(records) >= 5
    last = json.loads((out / JOURNAL).read_text().splitlines()[-1])
    assert last == {**last, "event": "stop", "reason": "SIGTERM"}
