"""The unweighted least-squares optimum of Eq. 15 on ‖t‖ = 1 from the moment matrix alone.

Σ f_i² = sᵀ S s + 2 gᵀ s + Σ d_i² with s = (O, t), S = AᵀA and g = Aᵀd (constraint.py), so
the fit needs one pass over the samples; what follows is 6 × 6 algebra.

1. Eliminate O: for a fixed t the best O solves S_OO O = −(S_Ot t + g_O).              (C1)
2. What remains is a trust-region problem on the unit sphere:
       min tᵀ C t + 2 eᵀ t,   C = S_tt − S_tO S_OO⁻¹ S_Ot,  e = g_t − S_tO S_OO⁻¹ g_O.   (C2)
3. Its stationary points satisfy (C − μ I) t = −e with the multiplier μ of ‖t‖ = 1; the global
   one is the only one with μ ≤ λ_min(C) (Moré & Sorensen 1983). With C = Q diag(λ) Qᵀ and
   ẽ = Qᵀ e, t(μ) = −Q ẽ / (λ − μ), and μ is the root below λ₁ of the secular equation
       ‖t(μ)‖² = Σ_k ẽ_k² / (λ_k − μ)² = 1.                                              (C3)
   Newton's method runs on 1/‖t(μ)‖ − 1, which is concave and nearly linear in μ below λ₁
   (Reinsch 1971; Moré & Sorensen 1983), from the upper end of the bracket
   [λ₁ − ‖ẽ‖, λ₁ − |ẽ₁|] that holds the root: from there it decreases μ monotonically to the
   root (a bisection step guards against rounding at the ends).

4. One Newton step from there with the gradient Aᵀf of the residuals themselves (the step the
   iterative solver would take, solver.py) removes the rounding of the normal equations
   (about 1e-9 mm at cond(S) of the paper's grids) down to that of f (about 1e-13 mm).  (C4)

The "hard case" (ẽ₁ = 0: ‖t(μ)‖ < 1 all the way to λ₁) has no root below λ₁; it needs data
that are exactly degenerate and is left to the iterative solver (None is returned).
"""

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pipelines.calibration.constraint import ConstraintSystem, expansion

MAX_STEPS = 100
"""Newton steps allowed on the secular equation (it needs 3–8 in practice)."""
UNIT_TOL = 4.0 * float(np.finfo(np.float64).eps)
"""Accepted | ‖t(μ)‖ − 1 | at the root of Eq. C3 [-]."""


@dataclass(frozen=True)
class SphereOptimum:
    """The global optimum of Eq. C2 and how it was found.

    Attributes
    ----------
    origin_mm : array, shape (3,)
        O from Eq. C1 [mm].
    direction : array, shape (3,)
        t, unit norm [-].
    multiplier_mm2 : float
        μ of Eq. C3 [mm²] (before the step of Eq. C4).
    cost_mm2 : float
        G = ½ Σ f² where the step of Eq. C4 starts [mm²] (the step changes it by ≲ 1e-18 G).
    steps : int
        Newton (or bisection) steps on Eq. C3, plus the one of Eq. C4.
    """

    origin_mm: NDArray[np.float64]
    direction: NDArray[np.float64]
    multiplier_mm2: float
    cost_mm2: float
    steps: int


def sphere_least_squares(system: ConstraintSystem) -> SphereOptimum | None:
    """Global minimiser of Σ f_i² (Eq. 15) subject to ‖t‖ = 1, from S and g (module docstring).

    Returns
    -------
    SphereOptimum or None
        None in the hard case (no root of Eq. C3 below λ_min(C)) or when S_OO is singular.
    """
    moments = system.moment_matrix()
    offsets = system.offset_moments()
    try:
        factor = np.linalg.cholesky(moments[:3, :3])
    except np.linalg.LinAlgError:
        return None
    # S_OO⁻¹ [S_Ot, g_O] by the Cholesky factor, for Eqs. C1 and C2.
    right = np.column_stack([moments[:3, 3:], offsets[:3]])
    solved = np.linalg.solve(factor.T, np.linalg.solve(factor, right))
    schur = moments[3:, 3:] - moments[3:, :3] @ solved[:, :3]  # C of Eq. C2
    schur = 0.5 * (schur + schur.T)
    linear = offsets[3:] - moments[3:, :3] @ solved[:, 3]  # e of Eq. C2
    eigenvalues, vectors = np.linalg.eigh(schur)
    rotated = vectors.T @ linear  # ẽ
    root = _secular_root(eigenvalues, rotated)
    if root is None:
        return None
    multiplier, steps = root
    direction = -(vectors @ (rotated / (eigenvalues - multiplier)))
    direction /= np.linalg.norm(direction)
    origin = -(solved[:, :3] @ direction + solved[:, 3])  # Eq. C1
    origin, direction, cost = _polish(system, moments, origin, direction)
    return SphereOptimum(origin, direction, multiplier, cost, steps + 1)


def _polish(
    system: ConstraintSystem,
    moments: NDArray[np.float64],
    origin_mm: NDArray[np.float64],
    direction: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """One Newton step of Σ f² on the sphere from (O, t) with the residuals' gradient (Eq. C4).

    Gradient Eᵀ Aᵀ f, Hessian Eᵀ S E − (t · (Aᵀ f)_t) I_u (the curvature of the retraction
    t(u) = normalise(t + B u), as in solver.py). Returns O, t and G where the step starts.
    """
    residuals = system.residuals_mm(origin_mm, direction)
    cost = 0.5 * float(residuals @ residuals)
    vector = system.moment_vector(residuals)  # Aᵀ f
    jacobian_map = expansion(direction)
    hessian = jacobian_map.T @ moments @ jacobian_map
    hessian[3:, 3:] -= float(vector[3:] @ direction) * np.eye(2)
    try:
        step = np.linalg.solve(hessian, -(jacobian_map.T @ vector))
    except np.linalg.LinAlgError:
        return origin_mm, direction, cost
    moved = direction + jacobian_map[3:, 3:] @ step[3:]
    return origin_mm + step[:3], moved / np.linalg.norm(moved), cost


def _secular_root(
    eigenvalues: NDArray[np.float64], rotated: NDArray[np.float64]
) -> tuple[float, int] | None:
    """μ < λ₁ with Σ ẽ_k² / (λ_k − μ)² = 1 (Eq. C3), and the steps taken; None if none exists."""
    squared = rotated * rotated
    smallest = float(eigenvalues[0])
    norm = float(np.sqrt(squared.sum()))
    if norm == 0.0 or squared[0] <= (1e-15 * norm) ** 2:
        return None  # hard case or e = 0: t is not fixed by Eq. C3
    # ‖ẽ‖ / (λ₁ − μ) ≥ ‖t(μ)‖ ≥ |ẽ₁| / (λ₁ − μ): the root lies in [λ₁ − ‖ẽ‖, λ₁ − |ẽ₁|].
    low, high = smallest - norm, smallest - float(np.sqrt(squared[0]))
    mu = high
    for step in range(1, MAX_STEPS + 1):
        gaps = eigenvalues - mu
        length = float(np.sqrt(np.sum(squared / gaps**2)))  # ‖t(μ)‖
        if abs(length - 1.0) <= UNIT_TOL:
            return mu, step
        if length < 1.0:
            low = mu
        else:
            high = mu
        slope = float(np.sum(squared / gaps**3)) / length  # d‖t‖/dμ
        mu_next = mu + (1.0 / length - 1.0) / (slope / length**2)  # Newton on 1/‖t‖ − 1
        if not low < mu_next < high:
            mu_next = 0.5 * (low + high)
        if mu_next == mu or high - low <= 4.0 * np.finfo(np.float64).eps * abs(smallest):
            return mu_next, step
        mu = mu_next
    return None
