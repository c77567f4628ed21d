"""The complete, typed result of one sensor calibration (docs/INTERNAL_API.md "calibration")."""

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from pipelines.calibration.characteristic import Characteristic

Method = Literal["weighted", "unweighted", "robust"]


@dataclass(frozen=True)
class CalibrationResult:
    """O and t of one sensor in CPCS, with everything needed to explain and trace them.

    Arrays are read-only.

    Attributes
    ----------
    method : {"weighted", "unweighted", "robust"}
        Dead-band weighted fit (Eqs. 18–22), ordinary least squares (ε = 0), or the robust
        method (characteristic + IRLS + measured surface, :mod:`pipelines.calibration.robust`).
    origin_mm : array, shape (3,)
        Probe base point O in CPCS [mm].
    direction : array, shape (3,)
        Unit displacement vector t in CPCS [-].
    epsilon_mm : float
        ε used [mm] (0 for unweighted).
    delta_mm : array, shape (n_used,)
        The readings that were fitted (inside the range) [mm].
    weights : array, shape (n_used,)
        λ_i of Eq. 18 for weighted; 1 for unweighted (every sample counts fully); the final
        IRLS weights ψ(z)/z for robust (0 for an outlier) [-].
    bin_edges_mm : array, shape (K + 1,)
        Histogram bin edges of the fitted readings [mm] (both methods).
    bin_counts : array of int, shape (K,)
        Samples per bin.
    residuals_um : array, shape (n_used,)
        f_i = n_i · (O + δ_i t) + d_i at the solution [µm] (Eq. 15; signed point-to-plane
        distance, not the dead-band g_i).
    residual_rms_um : float
        RMS of residuals_um [µm] (robust: over the samples that are not outliers).
    n_samples : int
        Samples given, before the range filter.
    n_filtered : int
        Samples removed by the range filter (n_used = n_samples − n_filtered).
    iterations : int
        Iterations of the final fit: Levenberg–Marquardt for weighted (the dead-band stage),
        Newton steps on the secular equation plus one refinement for unweighted (closed_form),
        Gauss–Newton steps for robust.
    converged : bool
        Whether a stopping rule other than the iteration limit ended the fit.
    message : str
        Why the optimiser stopped.
    jacobian_rank : int
        Numerical rank of the column-scaled 5-DOF Jacobian of f at the solution (5 when full).
    condition_number : float
        Its condition number σ_max / σ_min [-].
    covariance : array, shape (6, 6)
        Type A covariance of (O, t) [mm², mm, -], the right estimator for the method, mapped from
        the 5-DOF (O, u) problem through blockdiag(I, B): unweighted σ² (JᵀJ)⁻¹ (J of f over every
        fitted sample, σ² = Σ f_i² / (n_used − 5)); weighted the M-estimator sandwich
        n/(n − 5) A⁻¹ B A⁻¹ with A = Jᵀ diag(ψ′) J, B = Jᵀ diag(ψ²) J, ψ the dead-band residual of
        Eq. 19 (pipelines.geometry.covariance.sandwich_covariance).
    effective_weights : array, shape (n_used,), or None
        W = ψ′(f_i), the diagonal of the fit's linearised normal equations Jᵀ W J dθ =
        −Jᵀ W df (1 for least squares, the dead band's active mask for weighted, the robust
        loss's derivative for robust). Type B propagation uses it: dθ/dp = −(JᵀWJ)⁻¹ JᵀW ∂f/∂p.
        None means all ones.
        For robust, the M-estimator sandwich of the robust loss with the characteristic
        marginalised (:mod:`pipelines.calibration.robust`).
    n_outliers : int
        Samples flagged as outliers (robust only; 0 for the paper's methods).
    outlier_mask : array of bool, shape (n_used,), or None
        Which fitted samples are outliers (robust only).
    characteristic : Characteristic or None
        The fitted sensor characteristic with its covariance (robust only).
    multiplier_mm2 : float
        μ = Σ ψ(f_i) δ_i n_i · t at the solution [mm²]: the Lagrange multiplier of ‖t‖ = 1, the
        curvature term of the linearised normal equations A = JᵀWJ − μ I on the u block (0 when
        not given; it matters along weakly determined directions of t).
    """

    method: Method
    origin_mm: NDArray[np.float64]
    direction: NDArray[np.float64]
    epsilon_mm: float
    delta_mm: NDArray[np.float64]
    weights: NDArray[np.float64]
    bin_edges_mm: NDArray[np.float64]
    bin_counts: NDArray[np.int64]
    residuals_um: NDArray[np.float64]
    residual_rms_um: float
    n_samples: int
    n_filtered: int
    iterations: int
    converged: bool
    message: str
    jacobian_rank: int
    condition_number: float
    covariance: NDArray[np.float64]
    effective_weights: NDArray[np.float64] | None = None
    n_outliers: int = 0
    outlier_mask: NDArray[np.bool_] | None = None
    characteristic: Characteristic | None = None
    multiplier_mm2: float = 0.0

    def __post_init__(self) -> None:
        for value in vars(self).values():
            if isinstance(value, np.ndarray):
                value.setflags(write=False)

    @property
    def n_used(self) -> int:
        """Samples that were fitted."""
        return int(self.delta_mm.shape[0])

    @property
    def sd_origin_um(self) -> NDArray[np.float64]:
        """Standard deviation of O per CPCS axis, shape (3,) [µm]."""
        return np.asarray(np.sqrt(np.diag(self.covariance)[:3]) * 1e3)

    @property
    def sd_direction_deg(self) -> float:
        """Angular standard deviation of t [deg]: √(trace of its covariance), the RMS angle
        between the estimated and the true direction (small-angle, both tangent axes)."""
        return float(np.degrees(np.sqrt(np.trace(self.covariance[3:, 3:]))))
