"""Forward model of a reading: where the beam O + δ t meets the plane (Eq. 4 into Eq. 9)."""

import numpy as np
from numpy.typing import ArrayLike, NDArray


def exact_readings_mm(
    origin_mm: ArrayLike,
    direction: ArrayLike,
    normals: NDArray[np.float64],
    offsets_mm: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Noise-free readings δ_i with n_i · (O + δ_i t) + d_i = 0.

    Parameters
    ----------
    origin_mm : array, shape (3,)
        Probe base point O [mm].
    direction : array, shape (3,)
        Unit displacement vector t [-].
    normals : array, shape (n, 3)
        Unit plane normals per pose.
    offsets_mm : array, shape (n,)
        Plane offsets d_i [mm].

    Returns
    -------
    array, shape (n,)
        δ_i = −(n_i · O + d_i) / (n_i · t) [mm].
    """
    origin = np.asarray(origin_mm, dtype=np.float64)
    t = np.asarray(direction, dtype=np.float64)
    return -(normals @ origin + offsets_mm) / (normals @ t)
