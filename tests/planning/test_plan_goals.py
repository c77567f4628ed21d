"""The robustness ball from the nominal's stated uncertainty (k = 3) and the plan's goals."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import polars as pl
import pytest

from pipelines.cli import main
from pipelines.iotools.plans import NOMINAL_BALL_K, read_nominal_calibration
from pipelines.simulation import SCENARIOS, simulate, write_dataset

BALL_TOL = 1e-12


@pytest.fixture(scope="module")
def request_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("goals") / "request"
    write_dataset(simulate(SCENARIOS["planning"], 5), folder)
    with (folder / "dataset.toml").open("a") as handle:
        handle.write("\n[plan]\nposes = 40\nmax_tilt_deg = 3.0\nvalidation_poses = 0\n")
    return folder


def nominal_csv(request_dir: Path, path: Path, *, with_u: bool = True) -> Path:
    """calibration.csv rows at the nominal: robust with u (3, 4, 0) µm and 0.01°, weighted
    with ten times that (the robust rows must be the ones used)."""
    sensors = pl.read_csv(request_dir / "sensors.csv")
    rows = []
    for method, scale in (("robust", 1.0), ("weighted", 10.0)):
        for row in sensors.iter_rows(named=True):
            entry = {
                "sensor_id": row["sensor_id"], "repeat": 0, "method": method, "frame": "cpcs",
                **{k: row[k] for k in ("o_x_mm", "o_y_mm", "o_z_mm", "t_x", "t_y", "t_z")},
            }  # fmt: skip
            if with_u:
                entry |= {"u_o_x_um": 3.0 * scale, "u_o_y_um": 4.0 * scale, "u_o_z_um": 0.0}
                entry["u_t_deg"] = 0.01 * scale
            rows.append(entry)
    pl.DataFrame(rows).write_csv(path)
    return path


def test_the_ball_is_k_times_the_stated_uncertainty_of_the_robust_rows(
    request_dir: Path, tmp_path: Path
) -> None:
    nominals = read_nominal_calibration(nominal_csv(request_dir, tmp_path / "c.csv"))
    for nominal in nominals.values():
        assert nominal.method == "robust"
        ball = nominal.error_ball()
        assert ball is not None
        assert ball[0] == pytest.approx(NOMINAL_BALL_K * 0.005, abs=BALL_TOL)  # ‖(3, 4, 0)‖ µm
        assert ball[1] == pytest.approx(NOMINAL_BALL_K * 0.01, abs=BALL_TOL)


def test_plan_with_nominal_is_robust_to_its_stated_uncertainty(
    request_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    csv = nominal_csv(request_dir, tmp_path / "c.csv")
    out = tmp_path / "plan"
    assert (
        main(["plan", str(request_dir), "--out", str(out), "--no-curve", "--nominal", str(csv)])
        == 0
    )
    document = json.loads((out / "plan.json").read_text())
    for entry in document["sensors"].values():
        ball = entry["error_ball"]
        assert ball["origin_error_mm"] == pytest.approx(0.015, abs=BALL_TOL)
        assert ball["direction_error_deg"] == pytest.approx(0.03, abs=BALL_TOL)
        assert ball["source"] == (
            "the nominal's stated uncertainty, k = 3, at most the CAD tolerance's bound"
        )
        low, high = entry["range_mm"]
        span = entry["expected_delta_mm"]
        assert span[1] - span[0] > 0.8 * (high - low - 2 * 0.05 - 2 * 0.015 * 1.1)


def _plan_from_a_wide_nominal(request_dir: Path, tmp_path: Path, *moved: pl.Expr) -> Path:
    """`microdisp plan --nominal` from a stage-1 result that states u of O (300, 400) µm and of
    t 8° (3 × that exceeds the default ball of 1 mm and 2°), its O changed by ``moved``; the
    plan's folder."""
    csv = nominal_csv(request_dir, tmp_path / "c.csv")
    frame = pl.read_csv(csv).with_columns(
        *moved,
        pl.lit(300.0).alias("u_o_x_um"),
        pl.lit(400.0).alias("u_o_y_um"),
        pl.lit(8.0).alias("u_t_deg"),
    )
    frame.write_csv(csv)
    out = tmp_path / "plan"
    assert (
        main(["plan", str(request_dir), "--out", str(out), "--no-curve", "--nominal", str(csv)])
        == 0
    )
    return out


def test_a_ball_wider_than_the_request_is_capped_at_it_and_warned(
    request_dir: Path, tmp_path: Path
) -> None:
    """A stage-1 result that knows a sensor less well than the CAD tolerance (u of O 0.5 mm,
    of t 8°: 3 × that is 1.5 mm and 24°) does not widen the ball beyond the request's (here
    the defaults 1 mm and 2°), and plan.json and plan.html say so."""
    out = _plan_from_a_wide_nominal(request_dir, tmp_path)
    document = json.loads((out / "plan.json").read_text())
    for sid, entry in document["sensors"].items():
        assert entry["error_ball"]["origin_error_mm"] == pytest.approx(1.0)
        assert entry["error_ball"]["direction_error_deg"] == pytest.approx(2.0)
        assert any(
            w.startswith(f"sensor {sid}: the nominal's stated uncertainty (k = 3: 1.5 mm, 24°)")
            for w in entry["warnings"]
        )
    assert len(document["warnings"]) == len(document["sensors"])
    assert "its error ball is capped" in (out / "plan.html").read_text()


def test_the_cap_is_the_tolerance_plus_the_nominals_distance_from_cad(
    request_dir: Path, tmp_path: Path
) -> None:
    """The sensor lies within the CAD tolerance of its CAD nominal, so within the tolerance plus
    the calibration's distance from it of the calibration: 0.3 mm away, the cap of O is 1.3 mm."""
    out = _plan_from_a_wide_nominal(request_dir, tmp_path, pl.col("o_x_mm") + 0.3)
    for entry in json.loads((out / "plan.json").read_text())["sensors"].values():
        assert entry["error_ball"]["origin_error_mm"] == pytest.approx(1.3)
        assert entry["error_ball"]["direction_error_deg"] == pytest.approx(2.0)


def test_without_stated_uncertainty_the_fixed_ball_is_used_and_said(
    request_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    csv = nominal_csv(request_dir, tmp_path / "c.csv", with_u=False)
    out = tmp_path / "plan"
    assert (
        main(["plan", str(request_dir), "--out", str(out), "--no-curve", "--nominal", str(csv)])
        == 0
    )
    assert "states no uncertainty, robust to 0.1 mm and 2.0°" in capsys.readouterr().err
    entry = next(iter(json.loads((out / "plan.json").read_text())["sensors"].values()))
    assert entry["error_ball"]["origin_error_mm"] == pytest.approx(0.1)


def test_a_missed_goal_is_a_warning_in_plan_json_html_and_stderr(
    request_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    request = tmp_path / "request"
    shutil.copytree(request_dir, request)
    text = (
        (request / "dataset.toml")
        .read_text()
        .replace("[plan]\n", "[plan]\ntarget_sd_um = 0.01\ntarget_t_deg = 50.0\n")
    )
    (request / "dataset.toml").write_text(text)
    out = tmp_path / "plan"
    assert main(["plan", str(request), "--out", str(out), "--no-curve"]) == 0
    document = json.loads((out / "plan.json").read_text())
    assert document["settings"]["target_sd_um"] == 0.01
    assert len(document["warnings"]) == len(document["sensors"])  # only the SD goal is missed
    assert "misses the target 0.01 µm ([plan] target_sd_um)" in document["warnings"][0]
    assert "misses the target 0.01 µm" in capsys.readouterr().err
    assert "The prediction misses a stated goal" in (out / "plan.html").read_text()
    assert document["recommended_method"] == "robust"
