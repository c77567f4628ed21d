"""The datum-hole blunder test: a known answer on the twin's holes, and no alarm without one."""

from dataclasses import replace

import numpy as np
import polars as pl
import pytest

from pipelines.errors import MicrodispError
from pipelines.registration.blunder import check_holes
from pipelines.simulation import NO_ERRORS, SCENARIOS, simulate

BLUNDER_MM = 0.5  # the blunder: one hole 0.5 mm off, tracker ±(15 µm + 6 µm/m)
SEEDS = range(5)


def _holes(blunder_mm: float, seed: int) -> tuple[pl.DataFrame, pl.DataFrame]:
    errors = replace(SCENARIOS["demo"].errors, blunder_hole_mm=blunder_mm, blunder_hole_id="H2")
    sim = simulate(replace(SCENARIOS["demo"], errors=errors, monitoring=False), seed)
    return sim.tables["calibration/datum_holes.csv"], sim.tables["tracker/datum_holes.csv"]


@pytest.mark.parametrize("seed", SEEDS)
def test_a_blunder_hole_is_flagged_by_name(seed: int) -> None:
    cpcs, tracker = _holes(BLUNDER_MM, seed)
    for (sensor_id,), rows in tracker.group_by("sensor_id"):
        joined = rows.join(cpcs, on="hole_id", suffix="_cpcs")
        check = check_holes(
            joined.select("x_mm_cpcs", "y_mm_cpcs", "z_mm_cpcs").to_numpy(),
            joined.select("x_mm", "y_mm", "z_mm").to_numpy(),
            hole_ids=list(joined["hole_id"]),
            u_mm=joined["u_mm"].to_numpy(),
        )
        assert check.blunder == "H2", (sensor_id, check.message())
        assert "H2 is a blunder" in check.message()


@pytest.mark.parametrize("seed", SEEDS)
def test_good_holes_raise_no_alarm(seed: int) -> None:
    cpcs, tracker = _holes(0.0, seed)
    for _, rows in tracker.group_by("sensor_id"):
        joined = rows.join(cpcs, on="hole_id", suffix="_cpcs")
        check = check_holes(
            joined.select("x_mm_cpcs", "y_mm_cpcs", "z_mm_cpcs").to_numpy(),
            joined.select("x_mm", "y_mm", "z_mm").to_numpy(),
            hole_ids=list(joined["hole_id"]),
            u_mm=joined["u_mm"].to_numpy(),
        )
        assert check.blunder is None, check.message()


def test_exact_holes_without_u_and_too_few_holes() -> None:
    sim = simulate(
        replace(
            SCENARIOS["noise-free"],
            errors=replace(NO_ERRORS, blunder_hole_mm=BLUNDER_MM),
            monitoring=False,
        ),
        1,
    )
    cpcs, tracker = sim.tables["calibration/datum_holes.csv"], sim.tables["tracker/datum_holes.csv"]
    rows = tracker.filter(pl.col("sensor_id") == "SP1").join(cpcs, on="hole_id", suffix="_cpcs")
    a = rows.select("x_mm_cpcs", "y_mm_cpcs", "z_mm_cpcs").to_numpy()
    b = rows.select("x_mm", "y_mm", "z_mm").to_numpy()
    check = check_holes(a, b, hole_ids=list(rows["hole_id"]))  # u estimated from the residuals
    assert check.blunder == "H2"
    np.testing.assert_allclose(np.linalg.norm(check.loo_residuals_um[1]), 500.0, rtol=0.5)
    with pytest.raises(MicrodispError, match="needs at least 4 holes, got 3"):
        check_holes(a[:3], b[:3], hole_ids=["H1", "H2", "H3"])


def test_the_statistic_is_the_residual_against_its_stated_covariance() -> None:
    # T_i = r_iᵀ C_i⁻¹ r_i (Eq. B1) with the C_i the check reports; C_i ≥ v I (the other holes'
    # fit only adds to the hole's own variance)
    cpcs, tracker = _holes(0.0, 1)
    rows = tracker.filter(pl.col("sensor_id") == tracker["sensor_id"][0])
    joined = rows.join(cpcs, on="hole_id", suffix="_cpcs")
    u_mm = joined["u_mm"].to_numpy()
    check = check_holes(
        joined.select("x_mm_cpcs", "y_mm_cpcs", "z_mm_cpcs").to_numpy(),
        joined.select("x_mm", "y_mm", "z_mm").to_numpy(),
        hole_ids=list(joined["hole_id"]),
        u_mm=u_mm,
    )
    r, c = check.loo_residuals_um, check.loo_covariance_um2
    np.testing.assert_allclose(
        np.einsum("ni,ni->n", r, np.linalg.solve(c, r[..., None])[..., 0]), check.statistic
    )
    own = (u_mm * 1e3) ** 2
    assert np.all(np.linalg.eigvalsh(c - own[:, None, None] * np.eye(3)) > -1e-9 * own.max())
