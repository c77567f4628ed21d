"""The calibration plane at every hexapod pose (Eq. 6, Eq. 13 with a pivot; method.md §2)."""

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.geometry.planes import Plane, transport_plane
from pipelines.geometry.rotation import rotation_matrices


def pose_planes(
    plane0: Plane,
    angles_deg: ArrayLike,
    translations_mm: ArrayLike,
    pivot_mm: ArrayLike = (0.0, 0.0, 0.0),
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Normals and offsets of the calibration plane at each pose, in CPCS.

    Parameters
    ----------
    plane0 : Plane
        The plane at pose 0 in CPCS (from the CMM), ‖n_0‖ = 1.
    angles_deg : array, shape (n, 3)
        (α, β, γ) about X, Y, Z [deg].
    translations_mm : array, shape (n, 3)
        (l, m, n) along X, Y, Z [mm].
    pivot_mm : array, shape (3,)
        Rotation centre c of the hexapod in CPCS [mm].

    Returns
    -------
    normals : array, shape (n, 3)
        n_i = R_i n_0 [-].
    offsets_mm : array, shape (n,)
        d_i = d_0 + n_0 · c − n_i · (c + T_i) [mm].
    """
    angles = np.asarray(angles_deg, dtype=np.float64)
    translations = np.asarray(translations_mm, dtype=np.float64)
    if angles.ndim != 2 or angles.shape[1] != 3:
        raise ValueError(f"angles_deg must have shape (n, 3), got {angles.shape}")
    if translations.shape != angles.shape:
        raise ValueError(
            f"translations_mm must have the shape of angles_deg {angles.shape}, "
            f"got {translations.shape}"
        )
    pivot = np.asarray(pivot_mm, dtype=np.float64)
    if pivot.shape != (3,):
        raise ValueError(f"pivot_mm must have shape (3,), got {pivot.shape}")
    rotations = rotation_matrices(np.radians(angles))  # Eq. 6
    return transport_plane(plane0, rotations, translations, pivot)  # Eq. 13 with pivot
