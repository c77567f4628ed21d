"""Planes n · p + d = 0 in CPCS, their transport by the hexapod (method.md §2), and plane fits."""

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.errors import DegenerateGeometryError, InputError


@dataclass(frozen=True)
class Plane:
    """A plane n · p + d = 0 with ‖n‖ = 1.

    Attributes
    ----------
    normal : array, shape (3,)
        Unit normal [-].
    offset_mm : float
        d [mm]; the signed distance of the origin is +d.
    """

    normal: NDArray[np.float64]
    offset_mm: float

    @classmethod
    def from_coefficients(cls, normal: ArrayLike, offset_mm: float) -> "Plane":
        """Normalise a plane given at any non-zero scale (method.md §2)."""
        n = np.asarray(normal, dtype=np.float64).reshape(-1)
        if n.shape != (3,) or not np.all(np.isfinite(n)):
            raise ValueError(f"plane normal must be 3 finite numbers, got {n!r}")
        norm = float(np.linalg.norm(n))
        if norm == 0.0:
            raise DegenerateGeometryError(
                "plane normal (nx, ny, nz) is zero: the plane is undefined"
            )
        return cls(normal=n / norm, offset_mm=float(offset_mm) / norm)

    def signed_distance_mm(self, points_mm: ArrayLike) -> NDArray[np.float64]:
        """n · p + d for points of shape (n, 3) [mm]."""
        return np.asarray(points_mm, dtype=np.float64) @ self.normal + self.offset_mm


def transport_plane(
    plane0: Plane,
    rotations: NDArray[np.float64],
    translations_mm: ArrayLike,
    pivot_mm: ArrayLike = (0.0, 0.0, 0.0),
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The plane at every pose i (Eq. 13 with a pivot, method.md §2).

    Points move as p_i = R (p_0 − c) + c + T, so
    n_i = R n_0 and d_i = d_0 + n_0 · c − n_i · (c + T).

    Parameters
    ----------
    plane0 : Plane
        The plane at pose 0 in CPCS.
    rotations : array, shape (n, 3, 3)
        R of Eq. 6 per pose.
    translations_mm : array, shape (n, 3)
        T = (l, m, n) per pose [mm] (Eq. 7).
    pivot_mm : array, shape (3,)
        Rotation centre c in CPCS [mm].

    Returns
    -------
    normals : array, shape (n, 3)
    offsets_mm : array, shape (n,)
    """
    translations = np.asarray(translations_mm, dtype=np.float64).reshape(-1, 3)
    pivot = np.asarray(pivot_mm, dtype=np.float64).reshape(3)
    normals = rotations @ plane0.normal  # n_i = R n_0
    offsets = (
        plane0.offset_mm
        + plane0.normal @ pivot
        - np.einsum("ij,ij->i", normals, pivot + translations)
    )  # d_i = d_0 + n_0·c − n_i·(c + T)
    return normals, offsets


def fit_plane(points_mm: ArrayLike) -> Plane:
    """Least-squares plane through points by centred SVD (orthogonal distances).

    The normal's sign is chosen so that its largest-magnitude component is positive.

    Raises
    ------
    DegenerateGeometryError
        Fewer than 3 points, or points that are collinear (no unique plane).
    InputError
        A coordinate is NaN or infinite (the message gives the first such point).
    """
    points = np.asarray(points_mm, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3), got {points.shape}")
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        first = int(np.flatnonzero(~finite)[0])
        raise InputError(
            f"plane points must be finite: {int((~finite).sum())} of {points.shape[0]} are not "
            f"(first: point {first}, {points[first].tolist()})"
        )
    if points.shape[0] < 3:
        raise DegenerateGeometryError(f"a plane needs at least 3 points, got {points.shape[0]}")
    centroid = points.mean(axis=0)
    _, singular, vt = np.linalg.svd(points - centroid, full_matrices=False)
    scale = max(float(singular[0]), 1e-300)
    if singular[1] / scale < 1e-9:
        raise DegenerateGeometryError("plane points are collinear: no unique plane")
    normal = vt[2]
    if normal[np.argmax(np.abs(normal))] < 0:
        normal = -normal
    return Plane(normal=normal, offset_mm=float(-normal @ centroid))
