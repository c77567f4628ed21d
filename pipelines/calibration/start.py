"""Starting point of the fit: the linear least-squares solution of Eq. 15 (method.md §4)."""

import numpy as np
from numpy.typing import NDArray

from pipelines.calibration.constraint import ConstraintSystem
from pipelines.errors import ObservabilityError


def linear_start(system: ConstraintSystem) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Least squares of Eq. 15 in the six unknowns (O, t), then t normalised, then O refitted.

    Rows [n_i, δ_i n_i] · [O; t] = −d_i are solved without the constraint ‖t‖ = 1. Normalising t
    afterwards changes every δ_i t term, so the unconstrained O no longer fits; O is recomputed by
    least squares with t fixed, Σ n_i n_iᵀ O = −Σ (δ_i n_i · t + d_i) n_i, which is the best O for
    that t (better than keeping the unconstrained O).

    Returns
    -------
    origin_mm : array, shape (3,)
    direction : array, shape (3,), unit norm
    """
    gram = system.moment_matrix()
    scale = 1.0 / np.sqrt(np.diag(gram))
    right = -system.moment_vector(system.offsets_mm)  # Aᵀ(−d)
    solution = scale * np.linalg.solve(gram * np.outer(scale, scale), scale * right)
    norm = float(np.linalg.norm(solution[3:]))
    if not np.isfinite(norm) or norm == 0.0:
        raise ObservabilityError(f"the linear solution of Eq. 15 has no direction (‖t‖ = {norm})")
    direction = solution[3:] / norm
    return refit_origin(system, direction), direction


def refit_origin(system: ConstraintSystem, direction: NDArray[np.float64]) -> NDArray[np.float64]:
    """Least-squares O for a fixed unit t: Σ n nᵀ O = −Σ (δ n · t + d) n [mm], shape (3,)."""
    rest = system.delta_mm * (system.normals @ direction) + system.offsets_mm
    return np.asarray(np.linalg.solve(system.moment_matrix()[:3, :3], -(rest @ system.normals)))


def is_global_minimum(
    system: ConstraintSystem,
    origin_mm: NDArray[np.float64],
    direction: NDArray[np.float64],
    residuals_mm: NDArray[np.float64],
) -> bool:
    """Whether a stationary point of Σ f_i² on ‖t‖ = 1 is the global least-squares optimum.

    With O eliminated the problem is min ‖C t + e‖² on the unit sphere (a trust-region problem).
    Its stationary points satisfy (CᵀC − μ I) t = −Cᵀe with the multiplier μ = t · Σ f_i δ_i n_i;
    the global one is the only one with CᵀC − μ I ⪰ 0, i.e. μ ≤ λ_min(CᵀC) (Moré & Sorensen 1983;
    Martínez 1994: at most one other local minimum exists). CᵀC is the Schur complement
    S_tt − S_tO S_OO⁻¹ S_Ot of the 6 × 6 moment matrix, so the test costs O(1) after one pass.
    """
    moments = system.moment_matrix()
    schur = moments[3:, 3:] - moments[3:, :3] @ np.linalg.solve(moments[:3, :3], moments[:3, 3:])
    smallest = float(np.linalg.eigvalsh(schur)[0])
    multiplier = float(system.moment_vector(residuals_mm)[3:] @ direction)
    return multiplier <= smallest + 1e-9 * max(abs(smallest), float(np.trace(schur)))
