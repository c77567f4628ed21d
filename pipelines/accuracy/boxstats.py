"""Box-plot statistics of errors (method.md §7, the paper's Fig. 9 and Table 3)."""

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike


@dataclass(frozen=True)
class BoxStats:
    """Five-number summary and RMS of a set of errors.

    Attributes
    ----------
    n : int
        Number of errors.
    min_um, q1_um, median_um, q3_um, max_um : float
        Minimum, quartiles (numpy ``quantile``, method ``"linear"``) and maximum [µm].
    rms_um : float
        sqrt(mean(e²)) [µm].
    """

    n: int
    min_um: float
    q1_um: float
    median_um: float
    q3_um: float
    max_um: float
    rms_um: float


def box_stats(errors_um: ArrayLike) -> BoxStats:
    """Min, Q1, median, Q3, max and RMS of errors.

    Parameters
    ----------
    errors_um : array, shape (n,)
        Finite signed errors [µm]; n ≥ 1.

    Raises
    ------
    ValueError
        No errors, a non-1-D array, or non-finite values (drop NaN first, e.g. from
        holdout_errors_um, and say how many were dropped).
    """
    errors = np.asarray(errors_um, dtype=np.float64)
    if errors.ndim != 1:
        raise ValueError(f"errors_um must have shape (n,), got {errors.shape}")
    if errors.size == 0:
        raise ValueError("box statistics need at least one error, got an empty array")
    bad = ~np.isfinite(errors)
    if np.any(bad):
        raise ValueError(
            f"errors_um must be finite, got {int(bad.sum())} non-finite of {errors.size} "
            f"(first at index {int(np.flatnonzero(bad)[0])})"
        )
    q1, median, q3 = np.quantile(errors, [0.25, 0.5, 0.75], method="linear")
    return BoxStats(
        n=int(errors.size),
        min_um=float(errors.min()),
        q1_um=float(q1),
        median_um=float(median),
        q3_um=float(q3),
        max_um=float(errors.max()),
        rms_um=float(np.sqrt(np.mean(errors**2))),
    )
