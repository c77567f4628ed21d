"""Self-diagnosis of one fit: does the model explain the data?

Three figures per fit, from its residuals f_i (Eq. 15):

- scatter ratio = residual RMS / robust σ, σ = 1.4826 · MAD (about 1 for normal residuals; far
  above 1 when a few samples are far off: outliers, probe glitches);
- structure along the reading: F-test of a cubic in the model's PREDICTED reading
  δ̂_i = δ_i − f_i / (n_i · t) (where the fitted line meets the pose's plane) against a line:
  the inlier residuals regressed on (1, x, x², x³), x the scaled δ̂, against (1, x); the
  quadratic and cubic terms' share of the variance, 2 and n − 4 degrees of freedom (a smooth
  reading error such as sensor non-linearity bends the residuals along the reading beyond the
  part the fit absorbs). Binning by the measured δ_i instead would sort the samples of a
  replicated pose by their own noise (δ_i − δ̂_i = f_i / (n_i · t)) and find structure in pure
  noise; δ̂_i does not depend on the sample's noise. Where a pose is replicated (``poses``
  given), the test runs on the poses' mean residuals: the replicates of a pose share its
  plane-form error and its pose error, so the samples' own scatter is too small an error term
  (a planned design of 113 poses × 4.6 samples raised the warning on 33 % of the fits of
  linear sensors); on a design without replicates the two tests are the same. Two terms
  instead of a one-way ANOVA of 10 bins (9 degrees of freedom) put the test's power where a
  smooth characteristic puts its residual: on planned designs whose readings span about 1 mm,
  the ANOVA found 11–14 % of ±10 µm sines, the cubic 42–56 % (docs/verdicts.md);
- structure along the tilt: F-test of a cubic surface in the pose's tilt (the pose normal's
  components in the tangent plane of n_0) without its constant and linear terms (the fit itself
  absorbs those); a plane form error shows here.

Inliers are residuals within OUTLIER_Z robust σ of the median, so glitches do not masquerade as
structure. The tilt test is judged at STRUCTURE_ALPHA = 1e-4 per test, the reading test at
READING_ALPHA = 1e-3: with 2 methods × 3 repeats per sensor, a linear sensor is warned about in
at most 6 · 1e-3 + 6 · 1e-4 ≈ 0.7 % of runs (its fits share their data, so fewer), a noise-only
run of 6 sensors in at most 4 %.
"""

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.calibration.irls import median

READING_DEGREE = 3
OUTLIER_Z = 5.0
STRUCTURE_ALPHA = 1e-4
READING_ALPHA = 1e-3
SCATTER_RATIO_LIMIT = 1.5
#: Below this residual RMS [µm] (1 nm) a fit is numerically exact (noise-free data): its residuals
#: are rounding, and no warning is drawn from them.
RESOLUTION_UM = 1e-3
MAD_TO_SD = 1.4826

READING_WARNING = "residuals show structure along the reading: sensor non-linearity?"
TILT_WARNING = "residuals show structure along the tilt: plane form error?"


def scatter_warning(ratio: float) -> str:
    """The pinned warning for a residual RMS far above the robust σ."""
    return f"{ratio:.1f} × more scatter than the robust σ: outliers?"


@dataclass(frozen=True)
class FitDiagnosis:
    """Goodness of fit of one calibration run.

    Attributes
    ----------
    rms_um : float
        Residual RMS [µm].
    robust_sigma_um : float
        1.4826 · MAD of the residuals [µm].
    scatter_ratio : float
        rms_um / robust_sigma_um [-].
    n_outliers : int
        Residuals beyond OUTLIER_Z robust σ of the median.
    reading_p : float
        p-value of the F-test for structure along the reading (NaN when too few samples).
    tilt_p : float
        p-value of the F-test for structure along the tilt (NaN when too few samples or no tilt).
    """

    rms_um: float
    robust_sigma_um: float
    scatter_ratio: float
    n_outliers: int
    reading_p: float
    tilt_p: float

    def warnings(self) -> list[str]:
        """The pinned warnings this fit raises (empty when the model explains the data)."""
        out: list[str] = []
        if self.rms_um < RESOLUTION_UM:
            return out
        if self.scatter_ratio > SCATTER_RATIO_LIMIT:
            out.append(scatter_warning(self.scatter_ratio))
        if self.reading_p < READING_ALPHA:
            out.append(READING_WARNING)
        if self.tilt_p < STRUCTURE_ALPHA:
            out.append(TILT_WARNING)
        return out


def predicted_readings_mm(
    residuals_um: ArrayLike, delta_mm: ArrayLike, along: ArrayLike
) -> NDArray[np.float64]:
    """δ̂_i = δ_i − f_i / (n_i · t): the reading the fitted model predicts at each pose [mm].

    f_i = n_i · (O + δ_i t) + d_i is linear in δ_i with slope n_i · t, so δ̂_i is where the
    fitted line meets the pose's plane (f = 0), free of the sample's own reading noise.

    Parameters
    ----------
    residuals_um : array, shape (n,)
        f_i [µm].
    delta_mm : array, shape (n,)
        Measured readings δ_i [mm].
    along : float or array, shape (n,)
        n_i · t (≈ n_0 · t for small tilts) [-]; |n · t| below 1e-6 is refused by the caller's
        geometry (a beam along the plane measures nothing).
    """
    r = np.asarray(residuals_um, dtype=np.float64)
    cosine = np.broadcast_to(np.asarray(along, dtype=np.float64), r.shape)
    safe = np.where(np.abs(cosine) > 1e-6, cosine, np.nan)
    return np.asarray(np.asarray(delta_mm, dtype=np.float64) - r * 1e-3 / safe)


def diagnose_fit(
    residuals_um: ArrayLike,
    delta_mm: ArrayLike,
    tilt_rad: ArrayLike | None = None,
    *,
    along: ArrayLike | None = None,
    poses: ArrayLike | None = None,
) -> FitDiagnosis:
    """The goodness-of-fit figures of one run.

    Parameters
    ----------
    residuals_um : array, shape (n,)
        f_i at the solution [µm].
    delta_mm : array, shape (n,)
        Readings δ_i [mm].
    tilt_rad : array, shape (n, 2), optional
        The pose's tilt (tangent components of n_i about n_0) [rad].
    along : float or array, shape (n,), optional
        n_i · t of each sample (n_0 · t will do): the reading test runs along the predicted
        reading δ̂_i (:func:`predicted_readings_mm`). Without it, along the measured δ_i, which
        raises false alarms on designs that replicate poses (module docstring).
    poses : array of int, shape (n,), optional
        The logged pose of each sample, labels ≥ 0 (samples at one pose share a label;
        pipelines.uncertainty.budget.pose_groups): the reading test
        compares the poses' mean residuals, with the scatter between poses as its error term.
    """
    r = np.asarray(residuals_um, dtype=np.float64)
    delta = np.asarray(delta_mm, dtype=np.float64)
    if along is not None:
        delta = predicted_readings_mm(r, delta, along)
    rms = float(np.sqrt(np.mean(r**2)))
    centre = median(r)  # np.median bit for bit, one partition each
    sigma = MAD_TO_SD * median(np.abs(r - centre))
    ratio = rms / sigma if sigma > 0 else (1.0 if rms == 0 else math.inf)
    inliers = np.abs(r - centre) <= OUTLIER_Z * sigma if sigma > 0 else np.ones(r.size, bool)
    if poses is None:
        reading_p = _reading_f_test(r[inliers], delta[inliers])
    else:
        labels = np.asarray(poses, dtype=np.intp)[inliers]  # 0 … P − 1 (budget.pose_groups)
        counts = np.bincount(labels).astype(np.float64)
        seen = counts > 0
        mean_r = np.bincount(labels, weights=r[inliers])[seen] / counts[seen]
        mean_delta = np.bincount(labels, weights=delta[inliers])[seen] / counts[seen]
        reading_p = _reading_f_test(mean_r, mean_delta)
    tilt_p = math.nan
    if tilt_rad is not None:
        tilt = np.asarray(tilt_rad, dtype=np.float64)
        tilt_p = _surface_f_test(r[inliers], tilt[inliers])
    return FitDiagnosis(
        rms_um=rms,
        robust_sigma_um=sigma,
        scatter_ratio=float(ratio),
        n_outliers=int(np.count_nonzero(~inliers)),
        reading_p=reading_p,
        tilt_p=tilt_p,
    )


def _reading_f_test(residuals: NDArray[np.float64], key: NDArray[np.float64]) -> float:
    """F-test of the powers 2 … READING_DEGREE of key beyond a line (module docstring): p of F."""
    n = residuals.size
    if n < 30 or not np.all(np.isfinite(key)) or np.ptp(key) == 0:
        return math.nan
    x = (key - key.mean()) / np.ptp(key)
    design = np.vander(x, READING_DEGREE + 1, increasing=True)  # 1, x, x², x³ (|x| ≤ 1)
    scale = np.sqrt(np.einsum("ij,ij->j", design, design))
    design /= scale
    gram, right = design.T @ design, design.T @ residuals  # one pass; both fits from these
    fit_line = _explained(gram[:2, :2], right[:2])
    fit_cubic = _explained(gram, right)
    rss = max(float(residuals @ residuals) - fit_cubic, 0.0)  # RSS = rᵀr − bᵀG⁻¹b
    extra = READING_DEGREE - 1
    explained = max(fit_cubic - fit_line, 0.0) / extra  # RSS(line) − RSS(cubic), nested fits
    unexplained = rss / (n - READING_DEGREE - 1)
    if unexplained <= 0:
        return 0.0 if explained > 0 else 1.0
    from scipy import special  # here, not at import: scipy.special imports scipy.linalg

    return float(special.fdtrc(extra, n - READING_DEGREE - 1, explained / unexplained))


def _explained(gram: NDArray[np.float64], right: NDArray[np.float64]) -> float:
    """bᵀG⁻¹b of the least-squares fit with normal equations G x = b (columns of unit norm),
    through the pseudo-inverse: fewer distinct keys than columns (a design with readings at two
    levels) leave the cubic's extra columns nothing to explain."""
    return float(right @ np.linalg.lstsq(gram, right, rcond=1e-10)[0])


def _surface_f_test(residuals: NDArray[np.float64], tilt: NDArray[np.float64]) -> float:
    """F-test of quadratic and cubic tilt terms against the mean: p of F."""
    n = residuals.size
    scale = np.max(np.abs(tilt), axis=0)
    if n < 30 or not np.all(scale > 0):
        return math.nan
    a, b = (tilt / scale).T
    design = np.column_stack([np.ones(n), a * a, a * b, b * b, a**3, a * a * b, a * b * b, b**3])
    # lstsq's rank counts the singular values above eps · max(n, 8) · σ_max, matrix_rank's rule
    coefficients, _, rank, _ = np.linalg.lstsq(design, residuals, rcond=None)
    rank = int(rank)
    if rank < 2 or n <= rank:
        return math.nan
    fitted = design @ coefficients
    explained = float(np.sum((fitted - residuals.mean()) ** 2)) / (rank - 1)
    unexplained = float(np.sum((residuals - fitted) ** 2)) / (n - rank)
    if unexplained <= 0:
        return 0.0 if explained > 0 else 1.0
    from scipy import special  # here, not at import: scipy.special imports scipy.linalg

    return float(special.fdtrc(rank - 1, n - rank, explained / unexplained))
