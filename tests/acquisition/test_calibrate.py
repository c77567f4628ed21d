"""``microdisp calibrate``: two stages through PIPython against the twin controller."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipelines.acquisition.gcs_server import TwinController
from pipelines.cli import main
from pipelines.iotools.plans import read_nominal_calibration


@pytest.mark.slow
def test_two_stages_end_to_end_against_the_twin_controller(
    request_dir: Path, controller: TwinController, tmp_path: Path
) -> None:
    out = tmp_path / "cal"
    argv = [
        "calibrate", str(request_dir), "--hexapod", f"127.0.0.1:{controller.port}",
        "--daq", "twin", "--out", str(out), "--settle-ms", "0", "--link-timeout-ms", "1000",
    ]  # fmt: skip
    assert main(argv) == 0
    document = json.loads((out / "calibrate.json").read_text())
    _stage1, stage2 = document["stages"]
    plan2 = json.loads((out / "stage2/plan/plan.json").read_text())
    assert plan2["request"]["nominal_source"].endswith("stage1/results/planning/calibration.csv")
    nominals = read_nominal_calibration(out / "stage1/results/planning/calibration.csv")
    for sid, entry in stage2["sensors"].items():
        # stage 2 is robust to 3 × stage 1's stated u (of the method with the smallest u of O,
        # whose O and t are the nominal), not to the CAD tolerance
        ball = plan2["sensors"][sid]["error_ball"]
        assert ball["origin_error_mm"] == pytest.approx(3 * nominals[sid].u_origin_mm, rel=1e-6)
        assert nominals[sid].u_origin_mm < 1.0  # mm: never a fit whose budget ran away
        assert {"error_across_um", "error_t_deg"} <= set(entry)  # the twin's truth is known
    # the summary reports each sensor's recommended method of the run (calibration.csv
    # `recommended`), not a fixed one
    import polars as pl

    cal = pl.read_csv(out / "stage2/results/planning/calibration.csv")
    recommended = dict(
        cal.filter(pl.col("recommended") & (pl.col("frame") == "cpcs"))
        .select("sensor_id", "method")
        .unique()
        .iter_rows()
    )
    assert {sid: e["method"] for sid, e in stage2["sensors"].items()} == {
        str(k): v for k, v in recommended.items()
    }
    assert document["truth"].endswith("request.truth.json")
    assert main(argv) == 0  # a rerun resumes: everything is done, nothing is moved again
    assert controller.mnemonics().count("MOV") == 2 * (6 * 12 + 1)  # 2 stages, home once each
