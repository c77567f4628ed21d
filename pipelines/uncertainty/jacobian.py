"""The 5-DOF Jacobian of the point-to-plane constraint of Eq. 15, per sample.

f_i(O, t) = n_i · (O + δ_i t) + d_i, with t(u) = normalise(t + B u) (pipelines/calibration/
constraint.py): ∂f_i/∂O = n_i, ∂f_i/∂u = δ_i n_iᵀ B, so row i of J is [n_iᵀ, δ_i n_iᵀ B].
E = blockdiag(I₃, B) maps a 5-DOF covariance to (O, t): C₆ = E C₅ Eᵀ.
"""

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.calibration.constraint import expansion, tangent_basis


def point_to_plane_jacobian(
    normals: ArrayLike,
    delta_mm: ArrayLike,
    direction: ArrayLike,
    basis: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """J = ∂f/∂(O, u) at t, shape (n, 5) [-, mm].

    Parameters
    ----------
    normals : array, shape (n, 3)
        Plane normals n_i [-].
    delta_mm : array, shape (n,)
        Readings δ_i [mm].
    direction : array, shape (3,)
        Unit t at which the tangent basis B is taken (``tangent_basis(t)``).
    basis : array, shape (3, 2), optional
        ``tangent_basis(t / ‖t‖)`` when the caller already has it.
    """
    n = np.asarray(normals, dtype=np.float64)
    delta = np.asarray(delta_mm, dtype=np.float64)
    t = np.asarray(direction, dtype=np.float64)
    if n.ndim != 2 or n.shape[1] != 3 or delta.shape != (n.shape[0],) or t.shape != (3,):
        raise ValueError(
            f"normals (n, 3), delta_mm (n,) and direction (3,) expected, got {n.shape}, "
            f"{delta.shape}, {t.shape}"
        )
    if basis is None:
        basis = tangent_basis(t / np.linalg.norm(t))
    return np.hstack([n, delta[:, np.newaxis] * (n @ basis)])


def to_origin_direction(
    covariance_5: NDArray[np.float64], direction: NDArray[np.float64]
) -> NDArray[np.float64]:
    """E C₅ Eᵀ: a covariance of (O, u) as the 6 × 6 covariance of (O, t) [mm², mm, -]."""
    jacobian_map = expansion(np.asarray(direction, dtype=np.float64))
    out = jacobian_map @ covariance_5 @ jacobian_map.T
    return np.asarray(0.5 * (out + out.T))
