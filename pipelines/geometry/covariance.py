"""The pure covariance kernel: the M-estimator sandwich, a scaled inverse and C_y = S C_x Sᵀ.

An estimator θ̂ that solves Σ_i ψ(f_i(θ)) ∂f_i/∂θ = 0 (least squares: ψ(f) = f; the dead band of
Eq. 19: ψ(f) = f − clip(f, −b, b)) has, to first order (Huber 1967; Stefanski & Boos 2002, "The
calculus of M-estimation"), the covariance

    C = n/(n − p) · A⁻¹ B A⁻¹,   A = Σ ψ′(f_i) J_iᵀ J_i,   B = Σ ψ(f_i)² J_iᵀ J_i   (sandwich)

with J_i the row ∂f_i/∂θ. For ψ(f) = f and homoscedastic noise it reduces (in expectation) to
σ² (JᵀJ)⁻¹; it does not assume the per-sample ψ share one distribution (the dead band b_i = λ_i ε
differs between samples). n/(n − p) is the HC1 small-sample factor (MacKinnon & White 1985).
"""

import numpy as np
from numpy.typing import ArrayLike, NDArray


def sandwich_covariance(
    jacobian: ArrayLike, psi: ArrayLike, psi_prime: ArrayLike
) -> NDArray[np.float64]:
    """Type A covariance of an M-estimate from its residual functions, shape (p, p).

    Parameters
    ----------
    jacobian : array, shape (n, p)
        J_i = ∂f_i/∂θ at the solution.
    psi : array, shape (n,)
        ψ(f_i) at the solution (for least squares the residuals f_i themselves).
    psi_prime : array, shape (n,)
        ψ′(f_i) (1 for least squares; the active mask of a dead band; IRLS/robust derivatives).

    Returns
    -------
    array, shape (p, p)
        n/(n − p) · A⁻¹ B A⁻¹ in the units of θ² (symmetric).

    Raises
    ------
    ValueError
        Mismatched shapes, n ≤ p, or A singular (fewer active samples than parameters).
    """
    j = np.asarray(jacobian, dtype=np.float64)
    s = np.asarray(psi, dtype=np.float64)
    d = np.asarray(psi_prime, dtype=np.float64)
    if j.ndim != 2 or s.shape != (j.shape[0],) or d.shape != (j.shape[0],):
        raise ValueError(
            f"jacobian (n, p), psi (n,) and psi_prime (n,) expected, got {j.shape}, {s.shape}, "
            f"{d.shape}"
        )
    n, p = j.shape
    if n <= p:
        raise ValueError(f"the sandwich needs more samples than parameters, got n={n}, p={p}")
    bread = j.T @ (d[:, np.newaxis] * j)
    meat = j.T @ ((s * s)[:, np.newaxis] * j)
    return sandwich_from_moments(bread, meat, n)


def sandwich_from_moments(
    bread: NDArray[np.float64], meat: NDArray[np.float64], n_samples: int
) -> NDArray[np.float64]:
    """n/(n − p) A⁻¹ B A⁻¹ from A = Σ ψ′ JᵀJ and B = Σ ψ² JᵀJ already summed, shape (p, p).

    A is inverted with its diagonal scaled to one (mm and mm² columns compare).
    """
    p = bread.shape[0]
    if n_samples <= p:
        raise ValueError(f"the sandwich needs more samples than parameters, got n={n_samples}")
    inverse = scaled_inverse(bread)
    out = (n_samples / (n_samples - p)) * (inverse @ meat @ inverse)
    return np.asarray(0.5 * (out + out.T))


def scaled_inverse(matrix: NDArray[np.float64]) -> NDArray[np.float64]:
    """Inverse of a symmetric positive-definite matrix with its diagonal scaled to one.

    Raises ValueError when it is singular (a zero diagonal entry or no Cholesky factor).
    """
    diagonal = np.diag(matrix)
    if not np.all(diagonal > 0.0):
        raise ValueError("the normal matrix is singular: a parameter has no active sample")
    scale = 1.0 / np.sqrt(diagonal)
    scaled = matrix * np.outer(scale, scale)
    try:
        np.linalg.cholesky(scaled)
    except np.linalg.LinAlgError:
        raise ValueError("the normal matrix is not positive definite") from None
    return np.asarray(np.linalg.inv(scaled) * np.outer(scale, scale))


def propagate(sensitivity: ArrayLike, input_covariance: ArrayLike) -> NDArray[np.float64]:
    """C_y = S C_x Sᵀ (JCGM 100 Eq. 13 in matrix form; JCGM 102 §6.2), shape (p, p).

    Parameters
    ----------
    sensitivity : array, shape (p, m)
        S = ∂y/∂x, the sensitivity coefficients.
    input_covariance : array, shape (m, m)
        Covariance of the inputs x (symmetric).
    """
    s = np.asarray(sensitivity, dtype=np.float64)
    c = np.asarray(input_covariance, dtype=np.float64)
    if s.ndim != 2 or c.shape != (s.shape[1], s.shape[1]):
        raise ValueError(
            f"sensitivity (p, m) and input_covariance (m, m) expected, got {s.shape}, {c.shape}"
        )
    out = s @ c @ s.T
    return np.asarray(0.5 * (out + out.T))
