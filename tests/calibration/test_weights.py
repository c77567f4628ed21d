"""Eq. 18 histogram weights, and what the weighted (dead-band) fit does with them."""

import numpy as np
import pytest
from calibration_twin import PAPER_BUDGET, SENSORS, simulate

from pipelines.calibration import calibrate, histogram_weights
from pipelines.calibration.solver import dead_band
from pipelines.simulation.poses import paper_pose_grid


def test_hand_computed_histogram() -> None:
    # Four bins over [0, 1] mm: edges 0, 0.25, 0.5, 0.75, 1. Bins are [a, b) except the last.
    #   [0, 0.25): 0.0 0.1 0.2 0.22 → 4     [0.25, 0.5): 0.25 0.4 → 2
    #   [0.5, 0.75): 0.5 → 1                [0.75, 1]: 1.0 → 1 (last edge is inside)
    # λ = c_k / max(c) = 4/4, 2/4, 1/4, 1/4.
    delta_mm = np.array([0.0, 0.1, 0.2, 0.22, 0.25, 0.4, 0.5, 1.0])
    result = histogram_weights(delta_mm, bins=4)
    np.testing.assert_array_equal(result.edges_mm, [0.0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_array_equal(result.counts, [4, 2, 1, 1])
    np.testing.assert_array_equal(result.weights, [1, 1, 1, 1, 0.5, 0.5, 0.25, 0.25])


def test_counts_agree_with_numpy_histogram_and_are_order_free() -> None:
    rng = np.random.default_rng(18)
    delta_mm = np.concatenate([rng.normal(2.0, 0.4, 5000), rng.uniform(0.0, 4.0, 300)])
    result = histogram_weights(delta_mm)
    counts, edges = np.histogram(delta_mm, bins=20)
    np.testing.assert_array_equal(result.counts, counts)
    np.testing.assert_array_equal(result.edges_mm, edges)
    assert result.counts.sum() == delta_mm.size
    # Every sample's weight is its bin's count over the largest count.
    index = np.clip(np.searchsorted(edges, delta_mm, side="right") - 1, 0, 19)
    np.testing.assert_array_equal(result.weights, counts[index] / counts.max())
    order = rng.permutation(delta_mm.size)
    np.testing.assert_array_equal(histogram_weights(delta_mm[order]).weights, result.weights[order])


def test_single_value_run_has_unit_weights() -> None:
    result = histogram_weights(np.full(7, 2.5), bins=3)
    np.testing.assert_array_equal(result.weights, 1.0)
    assert result.counts.sum() == 7


@pytest.mark.parametrize(
    ("delta", "bins", "message"),
    [
        (np.array([]), 20, r"delta_mm must be a non-empty 1-D array, got shape \(0,\)"),
        (np.array([1.0, np.nan]), 20, "delta_mm contains NaN or infinite readings"),
        (np.array([1.0, 2.0]), 0, "bins must be a positive integer, got 0"),
        (np.array([1.0, 2.0]), 2.5, "bins must be a positive integer, got 2.5"),
    ],
)
def test_bad_input_is_refused(delta: np.ndarray, bins: int, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        histogram_weights(delta, bins=bins)


def _crowded_run() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The paper's situation (Fig. 7): readings crowd mid-range, few near 0 and the 4 mm end.

    Poses of the grid are repeated according to how central their reading is, as an operator
    who avoids touching the probe or leaving its range would sample them.
    """
    sensor = SENSORS["table2"]
    grid = paper_pose_grid()
    _, _, delta = simulate(sensor, grid, np.random.default_rng(0))
    repeats = 1 + np.round(12 * np.exp(-(((delta - 2.0) / 0.6) ** 2))).astype(int)
    poses = np.repeat(grid, repeats, axis=0)
    return simulate(sensor, poses, np.random.default_rng(77), PAPER_BUDGET)


def test_weighted_fit_widens_the_band_where_samples_crowd() -> None:
    normals, offsets, delta = _crowded_run()
    result = calibrate(normals, offsets, delta, method="weighted", range_mm=(0.0, 4.0))
    counts = result.bin_counts
    busiest = int(np.argmax(counts))
    # λ = 1 exactly in the busiest bin, < 1 elsewhere, and far below 1 in the sparse tails.
    bins = np.clip(
        np.searchsorted(result.bin_edges_mm, result.delta_mm, side="right") - 1, 0, counts.size - 1
    )
    np.testing.assert_array_equal(result.weights[bins == busiest], 1.0)
    assert (
        result.weights[bins == 0].max() < 0.3
        and result.weights[bins == counts.size - 1].max() < 0.3
    )
    assert counts.max() > 5 * min(counts[0], counts[-1])
    # Consequence of Eq. 19: a crowded sample's residual is forgiven up to ε, a sparse sample's
    # only up to λ ε, so a larger share of the crowded samples sits inside its dead band.
    band_mm = result.weights * result.epsilon_mm
    inside = np.abs(result.residuals_um * 1e-3) <= band_mm
    crowded = result.weights >= 0.8
    sparse = result.weights <= 0.3
    assert inside[crowded].mean() > inside[sparse].mean() + 0.2


def test_weighted_solution_minimises_its_own_objective() -> None:
    # G (Eq. 21) at the weighted solution is below G at the unweighted solution, same band.
    normals, offsets, delta = _crowded_run()
    weighted = calibrate(normals, offsets, delta, method="weighted", range_mm=(0.0, 4.0))
    unweighted = calibrate(normals, offsets, delta, method="unweighted", range_mm=(0.0, 4.0))
    band_mm = weighted.weights * weighted.epsilon_mm

    def objective_mm2(residuals_um: np.ndarray) -> float:
        signed, _ = dead_band(residuals_um * 1e-3, band_mm)
        return 0.5 * float(signed @ signed)

    assert objective_mm2(weighted.residuals_um) < objective_mm2(unweighted.residuals_um)
    # ... and the unweighted solution has the smaller plain sum of squares (it is the LS optimum).
    assert unweighted.residual_rms_um < weighted.residual_rms_um


def test_bin_index_is_the_search_in_the_edges_even_at_the_edges() -> None:
    from pipelines.calibration.weights import bin_index

    rng = np.random.default_rng(7)
    delta = rng.normal(0.0, 0.3, 20_000)
    edges = np.histogram_bin_edges(delta, bins=20, range=(delta.min(), delta.max()))
    # Every edge, and its neighbours one ulp away, inside [e_0, e_K].
    probes = np.concatenate(
        [edges, np.nextafter(edges, -np.inf), np.nextafter(edges, np.inf)]
    ).clip(edges[0], edges[-1])
    for values in (delta, probes):
        expected = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, 19)
        np.testing.assert_array_equal(bin_index(values, edges), expected)
