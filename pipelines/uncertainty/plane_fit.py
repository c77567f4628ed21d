"""Uncertainty of a calibration plane fitted to CMM points (pure numpy).

A least-squares plane through m points p_i, each uncertain by u (standard uncertainty per axis,
independent), is uncertain only through the points' components along its normal n; to first
order the fit is the linear regression of those heights h_i on the in-plane coordinates
a_i = Eᵀ(p_i − p̄), E = tangent_basis(n) (3 × 2):

    h_i = z + s · a_i,      Cov(s) = u² (Σ a_i a_iᵀ)⁻¹,   u(z) = u / √m   at the centroid p̄,

with z and s uncorrelated because the a_i are centred (the textbook straight-line fit in two
variables; NPL's "least-squares best-fit geometric elements", Forbes 1989, §4 for the plane).
The slopes s are the plane's tilts about E — the parametrisation the budget uses
(pipelines.uncertainty.budget.RunGeometry.plane_tilt_covariance_rad2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.calibration.constraint import tangent_basis

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PlaneFitUncertainty:
    """Covariance of a fitted plane: tilts about tangent_basis(normal) and offset at the centroid.

    Attributes
    ----------
    tilt_covariance_rad2 : array, shape (2, 2)
        Covariance of the plane's slopes along the two tangent axes [rad²].
    offset_sd_mm : float
        Standard uncertainty of the plane's position along its normal at the centroid [mm].
    centroid_mm : array, shape (3,)
        The centroid of the points, the point the tilts turn about [mm].
    n_points : int
        Points behind the fit.
    """

    tilt_covariance_rad2: Array
    offset_sd_mm: float
    centroid_mm: Array
    n_points: int

    def tilt_sd_urad(self) -> Array:
        """Standard uncertainty of each tilt [µrad], shape (2,)."""
        return np.asarray(np.sqrt(np.diag(self.tilt_covariance_rad2)) * 1e6)


def plane_fit_uncertainty(
    points_mm: ArrayLike, normal: ArrayLike, u_point_mm: float
) -> PlaneFitUncertainty:
    """The fitted plane's uncertainty from the points' per-axis u (module docstring).

    Parameters
    ----------
    points_mm : array, shape (m, 3)
        The points the plane was fitted to (after outlier screening) [mm].
    normal : array, shape (3,)
        The fitted plane's unit normal.
    u_point_mm : float
        Standard uncertainty of each point's coordinates, per axis [mm]; > 0.

    Raises
    ------
    ValueError
        Fewer than 3 points, collinear points, or u not > 0.
    """
    points = np.asarray(points_mm, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 3:
        raise ValueError(f"points_mm must have shape (m ≥ 3, 3), got {points.shape}")
    if not (np.isfinite(u_point_mm) and u_point_mm > 0):
        raise ValueError(f"u_point_mm must be a finite number > 0, got {u_point_mm}")
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    centroid = points.mean(axis=0)
    in_plane = (points - centroid) @ tangent_basis(n)  # a_i, (m, 2)
    scatter = in_plane.T @ in_plane
    if np.linalg.cond(scatter) > 1e12:
        raise ValueError("the points are collinear: the plane's tilt is not determined")
    return PlaneFitUncertainty(
        tilt_covariance_rad2=np.asarray(u_point_mm**2 * np.linalg.inv(scatter)),
        offset_sd_mm=float(u_point_mm / np.sqrt(points.shape[0])),
        centroid_mm=centroid,
        n_points=int(points.shape[0]),
    )
