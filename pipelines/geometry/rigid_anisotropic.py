"""Rigid fit weighted by a full 3 × 3 covariance per point (per-axis or correlated tracker u).

A laser tracker's point uncertainty is not isotropic: it is small along the beam and larger
across it (the angle encoders), and USMN or SpatialAnalyzer report it per axis (u_x, u_y, u_z)
or as a covariance Σ_i. The generalised least-squares rigid fit minimises

    χ²(R, T) = Σ_i r_iᵀ Σ_i⁻¹ r_i,   r_i = R s_i + T − q_i                       (A1)

which has no closed form unless every Σ_i is a multiple of the identity (then it is the weighted
Kabsch fit of :func:`pipelines.geometry.rigid.fit_rigid` with w_i = 1/σ_i², method.md §5).
It is solved by Gauss–Newton on the small rotation ω (R ← exp([ω]×) R) and T, starting from
that Kabsch fit with w_i = 3 / tr Σ_i:

    J_i = [−[R s_i]×, I₃]   (∂r_i/∂(ω, T), 3 × 6)                                (A2)
    (Σ J_iᵀ Σ_i⁻¹ J_i) δ = −Σ J_iᵀ Σ_i⁻¹ r_i                                     (A3)

iterated until the rotation step is below :data:`STEP_TOL_RAD` and the translation step below
:data:`STEP_TOL_MM` (a few iterations: the Kabsch start is within the noise of the optimum).
"""

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.errors import DegenerateGeometryError
from pipelines.geometry.rigid import RigidTransform, check_points, fit_rigid

#: Gauss–Newton stops when the rotation step is below this [rad] ...
STEP_TOL_RAD = 1e-13
#: ... and the translation step below this [mm] (1e-9 µm).
STEP_TOL_MM = 1e-12
MAX_ITERATIONS = 50


def check_covariances(covariance_mm2: ArrayLike, n_points: int) -> NDArray[np.float64]:
    """Per-point covariances, shape (n, 3, 3): finite, symmetric, positive definite.

    Parameters
    ----------
    covariance_mm2 : array, shape (n, 3, 3)
        Σ_i of each point [mm²].

    Raises
    ------
    ValueError
        Wrong shape, non-finite, asymmetric or not positive definite (the point is named).
    """
    cov = np.asarray(covariance_mm2, dtype=np.float64)
    if cov.shape != (n_points, 3, 3):
        raise ValueError(f"covariance_mm2 must have shape ({n_points}, 3, 3), got {cov.shape}")
    if not np.all(np.isfinite(cov)):
        raise ValueError("covariance_mm2 must be finite")
    scale = np.max(np.abs(cov), axis=(1, 2), keepdims=True)
    asym = np.abs(cov - np.swapaxes(cov, 1, 2)) > 1e-12 * np.maximum(scale, 1e-300)
    if np.any(asym):
        bad = int(np.flatnonzero(asym.any(axis=(1, 2)))[0])
        raise ValueError(f"covariance_mm2 of point {bad} is not symmetric: {cov[bad].tolist()}")
    eig = np.linalg.eigvalsh(cov)
    if np.any(eig[:, 0] <= 0):
        bad = int(np.flatnonzero(eig[:, 0] <= 0)[0])
        raise ValueError(
            f"covariance_mm2 of point {bad} is not positive definite (eigenvalues "
            f"{eig[bad].tolist()} mm²)"
        )
    return cov


def per_axis_covariance(u_xyz_mm: ArrayLike) -> NDArray[np.float64]:
    """diag(u_x², u_y², u_z²) per point, shape (n, 3, 3), from u of shape (n, 3) [mm]."""
    u = np.asarray(u_xyz_mm, dtype=np.float64)
    if u.ndim != 2 or u.shape[1] != 3:
        raise ValueError(f"per-axis u must have shape (n, 3), got {u.shape}")
    cov = np.zeros((u.shape[0], 3, 3))
    index = np.arange(3)
    cov[:, index, index] = u**2
    return cov


def is_isotropic(covariance_mm2: NDArray[np.float64]) -> bool:
    """Whether every Σ_i is σ_i² I (then (A1) is the weighted Kabsch fit, exactly)."""
    diag = np.diagonal(covariance_mm2, axis1=1, axis2=2)
    off = covariance_mm2 - np.einsum("ni,ij->nij", diag, np.eye(3))
    return bool(np.all(off == 0.0) and np.all(diag == diag[:, :1]))


def _skew_rows(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """[v_i]× for each row, shape (n, 3, 3)."""
    out = np.zeros((v.shape[0], 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -v[:, 2], v[:, 1]
    out[:, 1, 0], out[:, 1, 2] = v[:, 2], -v[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -v[:, 1], v[:, 0]
    return out


def _rotation_of(omega: NDArray[np.float64]) -> NDArray[np.float64]:
    """exp([ω]×) (Rodrigues)."""
    angle = float(np.linalg.norm(omega))
    if angle == 0.0:
        return np.eye(3)
    k = _skew_rows((omega / angle)[np.newaxis])[0]
    return np.asarray(np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k))


def fit_rigid_anisotropic(
    source_mm: ArrayLike, target_mm: ArrayLike, covariance_mm2: ArrayLike
) -> RigidTransform:
    """Rigid transform minimising Σ r_iᵀ Σ_i⁻¹ r_i (A1), Σ_i the target points' covariances.

    Parameters
    ----------
    source_mm : array, shape (n, 3)
        Points in frame A (datum holes in CPCS) [mm].
    target_mm : array, shape (n, 3)
        The same points measured in frame B (the tracker, WCS) [mm].
    covariance_mm2 : array, shape (n, 3, 3)
        Covariance of each target point [mm²]; isotropic ones give the Kabsch fit exactly.

    Returns
    -------
    RigidTransform
        ``a2b`` with target ≈ R source + T.

    Raises
    ------
    DegenerateGeometryError
        As :func:`fit_rigid` (fewer than 3 points, collinear), or an iteration that does not
        settle within :data:`MAX_ITERATIONS`.
    ValueError
        Wrong shapes, non-finite values, bad covariances.
    """
    source = check_points(source_mm, "source_mm")
    target = check_points(target_mm, "target_mm")
    if source.shape != target.shape:
        raise ValueError(
            f"source_mm and target_mm must have the same shape, got {source.shape} and "
            f"{target.shape}"
        )
    cov = check_covariances(covariance_mm2, source.shape[0])
    start = fit_rigid(source, target, weights=3.0 / np.trace(cov, axis1=1, axis2=2))
    if is_isotropic(cov):
        return start
    information = np.linalg.inv(cov)  # Σ_i⁻¹, (n, 3, 3)
    rotation, translation = start.rotation, start.translation_mm
    for _ in range(MAX_ITERATIONS):
        mapped = source @ rotation.T  # R s_i
        residual = mapped + translation - target  # r_i (A1)
        jac = np.concatenate([-_skew_rows(mapped), np.broadcast_to(np.eye(3), cov.shape)], axis=2)
        weighted = np.einsum("nij,njk->nik", information, jac)  # Σ⁻¹ J
        normal = np.einsum("nji,njk->ik", jac, weighted)  # Σ Jᵀ Σ⁻¹ J (A3)
        gradient = np.einsum("nji,nj->i", weighted, residual)  # Σ Jᵀ Σ⁻¹ r
        try:
            step = -np.linalg.solve(normal, gradient)
        except np.linalg.LinAlgError:
            raise DegenerateGeometryError(
                "anisotropic rigid fit: the normal matrix is singular (points collinear?)"
            ) from None
        rotation = _rotation_of(step[:3]) @ rotation  # R' = exp([ω]×) R
        translation = translation + step[3:]  # T' = T + δT
        if np.linalg.norm(step[:3]) < STEP_TOL_RAD and np.linalg.norm(step[3:]) < STEP_TOL_MM:
            break
    else:
        raise DegenerateGeometryError(
            f"anisotropic rigid fit did not settle in {MAX_ITERATIONS} iterations "
            f"(last step {np.abs(step).max():.3g})"
        )
    return RigidTransform(rotation=rotation, translation_mm=translation)
