"""Uncertainty of a station's CPCS → WCS registration and of (O, t) carried into WCS.

Model: the tracker measures hole i at q_i = R s_i + T + e_i, e_i with covariance v_i I
(v_i = u_i² of the tracker file, plus u_cmm² when the CPCS hole positions are uncertain too:
an error of s_i acts as R e_s, isotropic). The weighted rigid fit minimises Σ ‖R s_i + T − q_i‖²
/ v_i. Perturbing R' = exp([ω]×) R, T' = T + dT:

    ∂(R s_i + T)/∂(ω, T) = [−[R s_i]×, I₃],     C(ω, T) = (Σ J_iᵀ J_i / v_i)⁻¹   (Gauss–Markov)

and O^W = R O + T, t^W = R t give

    dO^W = −[R O]× ω + dT + R dO,     dt^W = −[R t]× ω + R dt.

The rotation's information after eliminating T is R (tr S I − S) Rᵀ, S = Σ w_i (s_i − s̄)(s_i −
s̄)ᵀ the weighted inertia of the hole layout (w_i = 1/v_i): holes near a line leave the rotation
about it poorly determined. Its condition number κ (largest over smallest eigenvalue) is checked:
above ROTATION_CONDITION_WARN a warning, above ROTATION_CONDITION_REFUSE the station is refused.
"""

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.errors import DegenerateGeometryError
from pipelines.geometry.covariance import scaled_inverse
from pipelines.geometry.rigid import RigidTransform

Array = NDArray[np.float64]

#: κ of the hole layout's rotational inertia above which the registration is reported with a
#: warning (Schroer et al.: condition below 100 for a reliable identification).
ROTATION_CONDITION_WARN = 100.0
#: κ above which the station is refused: the rotation about the weak axis is then determined
#: 100 × worse than about the strong one (e.g. holes within 1 % of their spread off a line).
ROTATION_CONDITION_REFUSE = 1e4


@dataclass(frozen=True)
class LayoutCondition:
    """How well a datum-hole layout determines the rotation.

    Attributes
    ----------
    condition : float
        κ = λ_max / λ_min of tr(S) I − S [-] (1 for an isotropic layout).
    weak_axis : array, shape (3,)
        The CPCS axis about which the rotation is least determined (unit).
    """

    condition: float
    weak_axis: Array

    def warning(self) -> str | None:
        """The pinned warning text when κ exceeds ROTATION_CONDITION_WARN, else None."""
        if self.condition <= ROTATION_CONDITION_WARN:
            return None
        return (
            "datum-hole layout leaves the rotation about "
            f"({self.weak_axis[0]:.2f}, {self.weak_axis[1]:.2f}, {self.weak_axis[2]:.2f}) "
            f"poorly determined: condition number of its inertia {self.condition:.3g} "
            f"(warning above {ROTATION_CONDITION_WARN:g}, refused above "
            f"{ROTATION_CONDITION_REFUSE:g}); the holes are nearly collinear"
        )


def layout_condition(holes_cpcs_mm: ArrayLike, variances_mm2: ArrayLike) -> LayoutCondition:
    """κ of the weighted rotational inertia tr(S) I − S of the holes (CPCS)."""
    holes = np.asarray(holes_cpcs_mm, dtype=np.float64)
    w = 1.0 / np.asarray(variances_mm2, dtype=np.float64)
    centred = holes - (w @ holes) / w.sum()
    inertia = centred.T @ (w[:, np.newaxis] * centred)
    rotational = np.trace(inertia) * np.eye(3) - inertia
    values, vectors = np.linalg.eigh(rotational)
    condition = float(values[-1] / values[0]) if values[0] > 0 else float("inf")
    axis = vectors[:, 0]
    axis = axis if axis[int(np.argmax(np.abs(axis)))] > 0 else -axis
    return LayoutCondition(condition=condition, weak_axis=axis)


def check_layout(condition: LayoutCondition) -> None:
    """Refuse a layout above ROTATION_CONDITION_REFUSE with the reason."""
    if condition.condition > ROTATION_CONDITION_REFUSE:
        axis = condition.weak_axis
        raise DegenerateGeometryError(
            "datum holes are nearly collinear: the rotation about "
            f"({axis[0]:.2f}, {axis[1]:.2f}, {axis[2]:.2f}) is not determined (condition "
            f"number of the hole layout's inertia {condition.condition:.3g} above "
            f"{ROTATION_CONDITION_REFUSE:g})"
        )


def registration_covariance(
    holes_cpcs_mm: ArrayLike, transform: RigidTransform, variances_mm2: ArrayLike
) -> Array:
    """Covariance of (ω [rad], T [mm]) of the weighted rigid fit, 6 × 6.

    ``variances_mm2`` is one variance per hole, shape (n,) (isotropic), or a covariance per
    hole, shape (n, 3, 3) (per-axis or correlated tracker u): information Σ Jᵀ Σ_i⁻¹ J.
    """
    holes = np.asarray(holes_cpcs_mm, dtype=np.float64)
    v = np.asarray(variances_mm2, dtype=np.float64)
    mapped = holes @ transform.rotation.T
    information = np.zeros((6, 6))
    for point, variance in zip(mapped, v, strict=True):  # a few holes, not samples
        row = np.hstack([-_skew(point), np.eye(3)])
        if variance.ndim == 2:
            information += row.T @ np.linalg.solve(variance, row)
        else:
            information += row.T @ row / variance
    return np.asarray(scaled_inverse(information))


def wcs_jacobians(
    origin_cpcs_mm: ArrayLike, direction_cpcs: ArrayLike, transform: RigidTransform
) -> tuple[Array, Array]:
    """(∂(O^W, t^W)/∂(O, t), ∂(O^W, t^W)/∂(ω, T)), both 6 × 6."""
    rotation = transform.rotation
    origin_w = rotation @ np.asarray(origin_cpcs_mm, dtype=np.float64)
    direction_w = rotation @ np.asarray(direction_cpcs, dtype=np.float64)
    carry = np.zeros((6, 6))
    carry[:3, :3] = rotation
    carry[3:, 3:] = rotation
    registration = np.zeros((6, 6))
    registration[:3, :3] = -_skew(origin_w)
    registration[:3, 3:] = np.eye(3)
    registration[3:, :3] = -_skew(direction_w)
    return carry, registration


def _skew(v: Array) -> Array:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
