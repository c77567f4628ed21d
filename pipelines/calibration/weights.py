"""Histogram weights λ_i of Eq. 18 (method.md §4)."""

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.settings import DEFAULT_BINS


@dataclass(frozen=True)
class HistogramWeights:
    """The sample distribution of one calibration run and the weight of every sample.

    Attributes
    ----------
    weights : array, shape (n,)
        λ_i = c_k / max(c) for the bin k holding sample i [-], in (0, 1].
    edges_mm : array, shape (K + 1,)
        Bin edges over [min δ, max δ] [mm] (numpy.histogram; the last bin is closed).
    counts : array of int, shape (K,)
        c_k, the number of samples per bin.
    """

    weights: NDArray[np.float64]
    edges_mm: NDArray[np.float64]
    counts: NDArray[np.int64]


def histogram_counts(
    delta_mm: NDArray[np.float64], bins: int = DEFAULT_BINS
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Edges (K + 1,) [mm] and counts (K,) of Eq. 18's histogram, without per-sample weights.

    numpy.histogram's equal-width path: the same bins (half-open, the last closed) as
    :func:`histogram_weights`, for the methods that only report the distribution. delta_mm
    must already be checked (finite, non-empty, 1-D).
    """
    _check_bins(bins)
    counts, edges = np.histogram(delta_mm, bins=int(bins), range=(delta_mm.min(), delta_mm.max()))
    return edges, counts.astype(np.int64)


def histogram_weights(delta_mm: ArrayLike, bins: int = DEFAULT_BINS) -> HistogramWeights:
    """Eq. 18: K equal-width bins over [min δ, max δ], λ_i = c_k / max(c).

    Parameters
    ----------
    delta_mm : array, shape (n,)
        Readings δ_i of one run [mm], finite, n ≥ 1.
    bins : int
        K, the number of bins (20 as in the paper's Fig. 7).

    Returns
    -------
    HistogramWeights
        Bins are half-open [e_k, e_k+1) except the last, exactly as numpy.histogram counts them.
    """
    delta = np.asarray(delta_mm, dtype=np.float64)
    if delta.ndim != 1 or delta.size == 0:
        raise ValueError(f"delta_mm must be a non-empty 1-D array, got shape {delta.shape}")
    if not np.all(np.isfinite(delta)):
        raise ValueError("delta_mm contains NaN or infinite readings")
    _check_bins(bins)
    edges = np.histogram_bin_edges(delta, bins=int(bins), range=(delta.min(), delta.max()))
    index = bin_index(delta, edges)
    counts = np.bincount(index, minlength=int(bins)).astype(np.int64)
    weights = counts[index] / counts.max()  # Eq. 18: λ_i = c_k / max(c)
    return HistogramWeights(weights=weights, edges_mm=edges, counts=counts)


def bin_index(delta_mm: NDArray[np.float64], edges_mm: NDArray[np.float64]) -> NDArray[np.intp]:
    """The bin of every sample, shape (n,): k with e_k ≤ δ < e_k+1, the last edge in the last
    bin (the numpy.histogram rule; δ within [e_0, e_K]).

    The equal-width guess ⌊(δ − e_0) K / (e_K − e_0)⌋ is off by at most one bin near an edge
    (rounding), and is corrected against the edges themselves, so the result is that of a
    search in the edges (searchsorted) at a fraction of its cost.
    """
    last = edges_mm.size - 2
    scaled = delta_mm - edges_mm[0]
    scaled *= (last + 1) / (edges_mm[-1] - edges_mm[0]) if edges_mm[-1] > edges_mm[0] else 0.0
    index: NDArray[np.intp] = scaled.astype(np.intp)
    np.clip(index, 0, last, out=index)
    index -= delta_mm < edges_mm[index]
    index += (delta_mm >= edges_mm[index + 1]) & (index < last)
    return index


def _check_bins(bins: int) -> None:
    given: object = bins  # checked as whatever a caller passed at run time
    if isinstance(given, bool) or not isinstance(given, int | np.integer) or bins < 1:
        raise ValueError(f"bins must be a positive integer, got {bins!r}")
