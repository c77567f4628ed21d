"""Signed projection errors of calibrated readings onto measured planes (method.md §7)."""

import numpy as np
from numpy.typing import ArrayLike, NDArray

UM_PER_MM = 1000.0


def _vector3(value: ArrayLike, name: str) -> NDArray[np.float64]:
    vector = np.asarray(value, dtype=np.float64)
    if vector.shape != (3,) or not np.all(np.isfinite(vector)):
        raise ValueError(f"{name} must be 3 finite numbers, got {vector.tolist()!r}")
    return vector


def projection_errors_um(
    origin_mm: ArrayLike,
    direction: ArrayLike,
    delta_mm: ArrayLike,
    normals: ArrayLike,
    offsets_mm: ArrayLike,
) -> NDArray[np.float64]:
    """Signed distance of each measured point P = O + δ t from its plane, e = n · P + d.

    Parameters
    ----------
    origin_mm : array, shape (3,)
        Calibrated probe base point O [mm].
    direction : array, shape (3,)
        Calibrated unit displacement vector t [-].
    delta_mm : array, shape (n,)
        Readings δ_i [mm].
    normals : array, shape (n, 3)
        Unit normals n_i of the measured planes, same frame as O and t [-].
    offsets_mm : array, shape (n,)
        Plane offsets d_i [mm].

    Returns
    -------
    array, shape (n,)
        e_i = n_i · (O + δ_i t) + d_i [µm], positive on the side n_i points to (Eq. 4, Eq. 15).
    """
    origin = _vector3(origin_mm, "origin_mm")
    t = _vector3(direction, "direction")
    delta = np.asarray(delta_mm, dtype=np.float64)
    normal_array = np.asarray(normals, dtype=np.float64)
    offsets = np.asarray(offsets_mm, dtype=np.float64)
    if delta.ndim != 1:
        raise ValueError(f"delta_mm must have shape (n,), got {delta.shape}")
    n = delta.shape[0]
    if normal_array.shape != (n, 3) or offsets.shape != (n,):
        raise ValueError(
            f"normals must have shape ({n}, 3) and offsets_mm ({n},) to match delta_mm, got "
            f"{normal_array.shape} and {offsets.shape}"
        )
    points_mm = origin + delta[:, np.newaxis] * t  # P = O + δ t  (Eq. 4)
    errors_mm: NDArray[np.float64] = np.einsum("ij,ij->i", normal_array, points_mm) + offsets
    return errors_mm * UM_PER_MM  # e = n · P + d  (method.md §7)
