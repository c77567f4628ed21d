"""D-optimal exact designs over a candidate set: multiplicative start, Fedorov exchange.

The design puts counts c_k ≥ 0 (Σ c_k = N) on candidates with scaled information rows
x_k = j_k / σ_k (pipelines.planning.information), on top of a fixed part M_0 (the poses spread
through the ranges). It maximises log det M, M = M_0 + Σ c_k x_k x_kᵀ (D-optimality: the
volume of the confidence ellipsoid of the five degrees of freedom; invariant to the units of
O and t).

1. Approximate design: the multiplicative algorithm (Silvey, Titterington & Torsney 1978),
   p_k ← p_k d_k / Σ p d, d_k = x_kᵀ M(p)⁻¹ x_k, then rounded to integers (largest remainder).
2. Fedorov's exchange (Fedorov 1972, as in Atkinson & Donev, *Optimum Experimental Designs*,
   ch. 12): move one count from a support point i to a candidate j when
   Δ(i, j) = d_j − d_i − (d_i d_j − d_ij²) > 0, which is det M'/det M − 1 for that swap; take
   the best swap each step until none gains.

Pure numpy.
"""

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

_GAIN_TOLERANCE = 1e-10


def approximate_design(
    rows: NDArray[np.float64],
    base: NDArray[np.float64],
    n_units: int,
    iterations: int = 300,
) -> NDArray[np.float64]:
    """Weights p_k (Σ = 1) of the multiplicative algorithm on M = M_0 + N Σ p_k x_k x_kᵀ."""
    k = rows.shape[0]
    weights = np.full(k, 1.0 / k)
    for _ in range(iterations):
        moment = base + n_units * (rows.T * weights) @ rows
        inverse = np.linalg.inv(moment)
        variance = np.einsum("ij,jk,ik->i", rows, inverse, rows)
        weights = weights * variance
        total = weights.sum()
        if not total > 0.0:
            break
        weights /= total
    return weights


def round_design(weights: NDArray[np.float64], n_units: int) -> NDArray[np.int64]:
    """Integer counts Σ = n_units from weights by the largest-remainder rule."""
    raw = weights * n_units
    counts = np.floor(raw).astype(np.int64)
    missing = n_units - int(counts.sum())
    if missing > 0:
        order = np.argsort(-(raw - counts), kind="stable")
        counts[order[:missing]] += 1
    return counts


def _exchange(
    rows: NDArray[np.float64],
    base: NDArray[np.float64],
    counts: NDArray[np.int64],
    gains: Callable[[NDArray[np.float64], NDArray[np.int64]], NDArray[np.float64]],
    threshold: Callable[[NDArray[np.float64]], float],
    max_swaps: int,
) -> tuple[NDArray[np.int64], int]:
    """Single-unit exchanges, the best swap each step, while it gains more than
    ``threshold(M⁻¹)``; ``gains(M⁻¹, support)`` is the (|support|, K) gain of moving one unit
    from each support point to each candidate. Returns (counts, swaps made)."""
    counts = counts.copy()
    moment = base + (rows.T * counts) @ rows
    swaps = 0
    while swaps < max_swaps:
        inverse = np.linalg.inv(moment)
        support = np.flatnonzero(counts > 0)
        gain = gains(inverse, support)
        best = int(np.argmax(gain))
        i_local, j = divmod(best, rows.shape[0])
        if not gain[i_local, j] > threshold(inverse):
            break
        i = int(support[i_local])
        counts[i] -= 1
        counts[j] += 1
        moment = moment + np.outer(rows[j], rows[j]) - np.outer(rows[i], rows[i])
        swaps += 1
    return counts, swaps


def fedorov_exchange(
    rows: NDArray[np.float64],
    base: NDArray[np.float64],
    counts: NDArray[np.int64],
    max_swaps: int = 5000,
) -> tuple[NDArray[np.int64], int]:
    """Improve integer counts by Fedorov's exchange; returns (counts, swaps made)."""

    def gains(inverse: NDArray[np.float64], support: NDArray[np.int64]) -> NDArray[np.float64]:
        projected = rows @ inverse  # (K, 5)
        variance = np.einsum("ij,ij->i", projected, rows)  # d_k
        cross = projected[support] @ rows.T  # d_ij, (|S|, K)
        d_i = variance[support][:, np.newaxis]
        d_j = variance[np.newaxis, :]
        gain: NDArray[np.float64] = d_j - d_i - (d_i * d_j - cross**2)
        return gain

    return _exchange(rows, base, counts, gains, lambda _inverse: _GAIN_TOLERANCE, max_swaps)


def d_optimal_counts(
    rows: NDArray[np.float64], base: NDArray[np.float64], n_units: int
) -> tuple[NDArray[np.int64], int]:
    """Exact D-optimal counts: multiplicative start, rounding, Fedorov exchange."""
    if n_units <= 0:
        return np.zeros(rows.shape[0], dtype=np.int64), 0
    start = round_design(approximate_design(rows, base, n_units), n_units)
    return fedorov_exchange(rows, base, start)


# L-optimal designs (planning/criterion.py): minimise φ(M) = tr(W M⁻¹), W ⪰ 0.


def l_approximate_design(
    rows: NDArray[np.float64],
    base: NDArray[np.float64],
    n_units: int,
    weights: NDArray[np.float64],
    iterations: int = 300,
) -> NDArray[np.float64]:
    """Weights p_k (Σ = 1) of the multiplicative algorithm for tr(W M⁻¹), M = M_0 + N Σ p x xᵀ.

    p_k ← p_k √g_k / Σ p √g, g_k = x_kᵀ M⁻¹ W M⁻¹ x_k (the directional derivative of φ;
    the square root is the power for which the algorithm is monotone for A-/L-optimality,
    Yu 2010, *Ann. Statist.* 38).
    """
    k = rows.shape[0]
    p = np.full(k, 1.0 / k)
    for _ in range(iterations):
        moment = base + n_units * (rows.T * p) @ rows
        inverse = np.linalg.inv(moment)
        projected = rows @ inverse  # (K, m)
        gradient = np.einsum("ij,jk,ik->i", projected, weights, projected)
        p = p * np.sqrt(np.maximum(gradient, 0.0))
        total = p.sum()
        if not total > 0.0:
            break
        p /= total
    return p


def l_swap_gains(
    rows: NDArray[np.float64],
    inverse: NDArray[np.float64],
    weights: NDArray[np.float64],
    support: NDArray[np.int64],
) -> NDArray[np.float64]:
    """Decrease of tr(W M⁻¹) when one unit moves from support point i to candidate j, (|S|, K).

    M' = M + U C Uᵀ, U = [x_j, x_i], C = diag(1, −1); by Woodbury
    tr(W M'⁻¹) = tr(W M⁻¹) − tr(S⁻¹ Uᵀ G U), S = C⁻¹ + Uᵀ M⁻¹ U, G = M⁻¹ W M⁻¹, so the gain is
    ((d_ii − 1) g_jj − 2 d_ij g_ij + (1 + d_jj) g_ii) / det S with
    det S = (1 + d_jj)(d_ii − 1) − d_ij². det M'/det M = −det S: swaps that leave M' singular
    (−det S ≤ 1e-9) get −inf.
    """
    g_matrix = inverse @ weights @ inverse
    projected = rows @ inverse
    d = np.einsum("ij,ij->i", projected, rows)
    gproj = rows @ g_matrix
    g = np.einsum("ij,ij->i", gproj, rows)
    d_ij = projected[support] @ rows.T  # (|S|, K)
    g_ij = gproj[support] @ rows.T
    d_i = d[support][:, np.newaxis]
    g_i = g[support][:, np.newaxis]
    det_s = (1.0 + d[np.newaxis, :]) * (d_i - 1.0) - d_ij**2
    numerator = (d_i - 1.0) * g[np.newaxis, :] - 2.0 * d_ij * g_ij + (1.0 + d[np.newaxis, :]) * g_i
    with np.errstate(divide="ignore", invalid="ignore"):
        gain: NDArray[np.float64] = numerator / det_s
    gain[~(-det_s > 1e-9)] = -np.inf
    return gain


def l_fedorov_exchange(
    rows: NDArray[np.float64],
    base: NDArray[np.float64],
    counts: NDArray[np.int64],
    weights: NDArray[np.float64],
    max_swaps: int = 5000,
) -> tuple[NDArray[np.int64], int]:
    """Improve integer counts for tr(W M⁻¹) by single-unit exchanges (best swap each step)."""
    return _exchange(
        rows,
        base,
        counts,
        lambda inverse, support: l_swap_gains(rows, inverse, weights, support),
        lambda inverse: _GAIN_TOLERANCE * float(np.trace(weights @ inverse)),
        max_swaps,
    )


def l_optimal_counts(
    rows: NDArray[np.float64],
    base: NDArray[np.float64],
    n_units: int,
    weights: NDArray[np.float64],
) -> tuple[NDArray[np.int64], int]:
    """Exact L-optimal counts: multiplicative start, rounding, exchange (min tr(W M⁻¹))."""
    if n_units <= 0:
        return np.zeros(rows.shape[0], dtype=np.int64), 0
    start = round_design(l_approximate_design(rows, base, n_units, weights), n_units)
    return l_fedorov_exchange(rows, base, start, weights)
