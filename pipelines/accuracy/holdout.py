"""k-fold hold-out accuracy when there are no validation planes (method.md §7)."""

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.accuracy.projection import projection_errors_um
from pipelines.calibration import Method, calibrate
from pipelines.calibration.robust import (
    Geometry,
    RobustSettings,
    calibrate_robust,
    geometry_subset,
    robust_residuals_mm,
)
from pipelines.settings import DEFAULT_BINS, DEFAULT_HOLDOUT_FOLDS


def holdout_errors_um(
    normals: ArrayLike,
    offsets_mm: ArrayLike,
    delta_mm: ArrayLike,
    *,
    method: Method,
    folds: int = DEFAULT_HOLDOUT_FOLDS,
    seed: int = 0,
    calibration_start: tuple[ArrayLike, ArrayLike] | None = None,
    **calibrate_kwargs: Any,
) -> NDArray[np.float64]:
    """Projection error of every calibration sample from a fit that did not see it.

    The samples inside ``range_mm`` are shuffled with ``numpy.random.default_rng(seed)`` and
    dealt into ``folds`` folds (sizes differ by at most one). For each fold, ``calibrate`` is
    run on the other folds and the held-out samples' errors e = n · (O + δ t) + d are computed
    with its O and t.

    Parameters
    ----------
    normals : array, shape (n, 3)
        Plane normals per sample, CPCS [-].
    offsets_mm : array, shape (n,)
        Plane offsets per sample [mm].
    delta_mm : array, shape (n,)
        Readings [mm].
    method : {"weighted", "unweighted"}
        Passed to ``calibrate``.
    folds : int
        k ≥ 2.
    seed : int
        Seed of the fold shuffle (not calibrate's ``seed``, which is a starting point).
    calibration_start : (origin_mm (3,), direction (3,)), optional
        Passed to ``calibrate`` as its ``seed`` (nominal start of the fit).
    **calibrate_kwargs
        Further keywords of ``calibrate`` (``range_mm``, ``bins``, ``epsilon_mm``, ``settings``).

    Returns
    -------
    array, shape (n,)
        Hold-out errors [µm] in the original sample order; NaN for samples outside
        ``range_mm`` (the bounds included, as in ``calibrate``), which enter no fold.

    Raises
    ------
    ValueError
        folds < 2, or fewer in-range samples than folds.
    CalibrationError, ObservabilityError
        From ``calibrate`` when a training set cannot be fitted (propagated, not hidden).
    """
    given: object = folds  # checked as whatever a caller passed at run time
    if isinstance(given, bool) or not isinstance(given, int | np.integer) or folds < 2:
        raise ValueError(f"folds must be an integer ≥ 2, got {folds!r}")
    normal_array = np.asarray(normals, dtype=np.float64)
    offsets = np.asarray(offsets_mm, dtype=np.float64)
    delta = np.asarray(delta_mm, dtype=np.float64)
    if delta.ndim != 1 or normal_array.shape != (delta.size, 3) or offsets.shape != delta.shape:
        raise ValueError(
            "normals, offsets_mm and delta_mm must have shapes (n, 3), (n,), (n,), got "
            f"{normal_array.shape}, {offsets.shape}, {delta.shape}"
        )
    fold_of = fold_labels(
        delta, calibrate_kwargs.get("range_mm", (-math.inf, math.inf)), folds, seed
    )

    errors_um = np.full(delta.size, math.nan)
    for fold in range(folds):  # one fit per fold; the samples themselves are vectorised
        test = fold_of == fold
        train = (fold_of >= 0) & ~test
        result = calibrate(
            normal_array[train],
            offsets[train],
            delta[train],
            method=method,
            seed=calibration_start,
            **calibrate_kwargs,
        )
        errors_um[test] = projection_errors_um(
            result.origin_mm, result.direction, delta[test], normal_array[test], offsets[test]
        )
    return errors_um


def fold_labels(
    delta_mm: NDArray[np.float64], range_mm: tuple[float, float], folds: int, seed: int
) -> NDArray[np.int64]:
    """Fold of each sample, shape (n,): the in-range samples shuffled by ``default_rng(seed)``
    and dealt round-robin into ``folds`` folds; −1 for samples outside ``range_mm`` (bounds
    included, as in ``calibrate``).

    Raises
    ------
    ValueError
        Fewer in-range samples than folds.
    """
    low_mm, high_mm = range_mm
    inside = np.flatnonzero((delta_mm >= low_mm) & (delta_mm <= high_mm))
    if inside.size < folds:
        raise ValueError(
            f"{folds}-fold hold-out needs at least {folds} samples inside the range, "
            f"got {inside.size}"
        )
    fold_of = np.full(delta_mm.size, -1, dtype=np.int64)
    fold_of[np.random.default_rng(seed).permutation(inside)] = np.arange(inside.size) % folds
    return fold_of


def robust_holdout_errors_um(
    normals: NDArray[np.float64],
    offsets_mm: NDArray[np.float64],
    delta_mm: NDArray[np.float64],
    geometry: Geometry | None,
    *,
    folds: int = DEFAULT_HOLDOUT_FOLDS,
    seed: int = 0,
    range_mm: tuple[float, float] = (-math.inf, math.inf),
    bins: int = DEFAULT_BINS,
    settings: RobustSettings | None = None,
) -> NDArray[np.float64]:
    """:func:`holdout_errors_um` for method robust: the same folds; each held-out sample's error
    is its residual of the robust model (characteristic-corrected reading, measured surface) [µm].
    """
    if folds < 2:
        raise ValueError(f"{folds}-fold hold-out needs at least {folds} samples inside the range")
    fold_of = fold_labels(delta_mm, range_mm, folds, seed)
    errors_um = np.full(delta_mm.size, math.nan)
    for fold in range(folds):
        test = fold_of == fold
        train = (fold_of >= 0) & ~test
        result = calibrate_robust(
            normals[train],
            offsets_mm[train],
            delta_mm[train],
            range_mm=range_mm,
            bins=bins,
            geometry=geometry_subset(geometry, train),
            settings=settings,
        )
        errors_um[test] = 1e3 * robust_residuals_mm(
            result, normals[test], offsets_mm[test], delta_mm[test], geometry_subset(geometry, test)
        )
    return errors_um
