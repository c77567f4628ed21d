"""The hexapod rotation of Eq. 6: R = Rx(α) · Ry(β) · Rz(γ), matrices exactly as printed."""

import numpy as np
from numpy.typing import ArrayLike, NDArray


def check_angles(angles_rad: ArrayLike) -> NDArray[np.float64]:
    """Coerce to float64 of shape (n, 3); say what was received otherwise."""
    angles = np.asarray(angles_rad, dtype=np.float64)
    if angles.ndim == 1 and angles.shape == (3,):
        angles = angles[np.newaxis, :]
    if angles.ndim != 2 or angles.shape[1] != 3:
        raise ValueError(f"angles must have shape (n, 3) or (3,), got {angles.shape}")
    return angles


def rotation_matrices(angles_rad: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrices of Eq. 6 for many poses at once.

    Parameters
    ----------
    angles_rad : array, shape (n, 3) or (3,)
        (α, β, γ) about X, Y, Z [rad].

    Returns
    -------
    array, shape (n, 3, 3)
        R = Rx(α) · Ry(β) · Rz(γ) (Eq. 6).
    """
    angles = check_angles(angles_rad)
    ca, cb, cg = np.cos(angles).T
    sa, sb, sg = np.sin(angles).T
    # Eq. 6 multiplied out: Rx(α) Ry(β) Rz(γ).
    rotation = np.empty((angles.shape[0], 3, 3))
    rotation[:, 0, 0] = cb * cg
    rotation[:, 0, 1] = -cb * sg
    rotation[:, 0, 2] = sb
    rotation[:, 1, 0] = ca * sg + sa * sb * cg
    rotation[:, 1, 1] = ca * cg - sa * sb * sg
    rotation[:, 1, 2] = -sa * cb
    rotation[:, 2, 0] = sa * sg - ca * sb * cg
    rotation[:, 2, 1] = sa * cg + ca * sb * sg
    rotation[:, 2, 2] = ca * cb
    return rotation
