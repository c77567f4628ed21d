"""The calibration plane's measured form: a smooth surface fitted to the CMM's points.

The real surface at pose 0 is {p : n_0 · p + d_0 = h(p)}, heights h measured along n_0 from the
reference plane (the one the dataset gives), positive on the side n_0 points to. In the plane's
own frame (centre q = the points' centroid projected on the plane; e1, e2 orthonormal in it),

    h(p) = Σ_{a+b ≤ q} a_ab ũ^a ṽ^b,   ũ = (p − q) · e1 / s,  ṽ = (p − q) · e2 / s,

s the half-extent of the points. The order q is chosen by leave-one-out cross-validation (the
order of least PRESS RMS, Allen 1974), after screening outliers: points farther than
3.5 robust standard deviations (MAD) from a fit of the largest feasible order are dropped,
repeatedly, until none is. The constraint of Eq. 15 then becomes n_i · P_i + d_i = h(b_i),
b_i = R_iᵀ (P_i − c − T_i) + c the beam's spot carried back to pose 0 (method.md §2).
"""

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pipelines.errors import DegenerateGeometryError
from pipelines.geometry.planes import Plane

MAX_ORDER = 4
SCREEN_SIGMAS = 3.5
SCREEN_FLOOR_MM = 2e-4
"""Smallest robust σ the screening uses [mm]: a CMM point is never an outlier within 0.7 µm."""
UM_PER_MM = 1000.0


def monomials(order: int) -> list[tuple[int, int]]:
    """(a, b) with a + b ≤ order, by total degree."""
    return [(d - b, b) for d in range(order + 1) for b in range(d + 1)]


def _design(u: NDArray[np.float64], v: NDArray[np.float64], order: int) -> NDArray[np.float64]:
    return np.column_stack([u**a * v**b for a, b in monomials(order)])


@dataclass(frozen=True)
class PlaneSurface:
    """h(p) of one station's plane (module docstring).

    Attributes
    ----------
    normal, offset_mm : reference plane n_0 · p + d_0 = 0 [-, mm]
    centre_mm : array (3,), q [mm]
    axes : array (2, 3), e1 and e2 [-]
    scale_mm : float, s [mm]
    order : int, q
    coefficients_mm : array (m,), a_ab for monomials(order) [mm]
    n_points, n_outliers : int
        Points used, and points screened out (outlier_mask marks them in the input order).
    outlier_mask : array of bool (n_points + n_outliers,)
    rms_um : float
        RMS of the fit's residuals over the used points [µm].
    cv_rms_um : dict of int to float
        Leave-one-out RMS per order tried [µm].
    """

    normal: NDArray[np.float64]
    offset_mm: float
    centre_mm: NDArray[np.float64]
    axes: NDArray[np.float64]
    scale_mm: float
    order: int
    coefficients_mm: NDArray[np.float64]
    n_points: int
    n_outliers: int
    outlier_mask: NDArray[np.bool_]
    rms_um: float
    cv_rms_um: dict[int, float]

    def local(self, points_mm: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        """(ũ, ṽ) of points (..., 3)."""
        relative = points_mm - self.centre_mm
        return relative @ self.axes[0] / self.scale_mm, relative @ self.axes[1] / self.scale_mm

    def height_mm(self, points_mm: NDArray[np.float64]) -> NDArray[np.float64]:
        """h at points (..., 3) at pose 0 [mm] (Horner in v inside Horner in u)."""
        u, v = self.local(points_mm)
        return self.height_local_mm(u, v)

    def height_local_mm(
        self, u: NDArray[np.float64], v: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """h at local coordinates (ũ, ṽ) of equal shape [mm] (Horner in ṽ inside Horner in ũ)."""
        coefficient = dict(zip(monomials(self.order), self.coefficients_mm, strict=True))
        u, v = np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64)
        out = np.full(np.broadcast_shapes(u.shape, v.shape), float(coefficient[(self.order, 0)]))
        inner = np.empty_like(out)  # two buffers: no temporary per operation
        for a in range(self.order - 1, -1, -1):
            inner.fill(float(coefficient[(a, self.order - a)]))
            for b in range(self.order - a - 1, -1, -1):
                inner *= v
                inner += coefficient[(a, b)]
            out *= u
            out += inner
        return out

    def gradient(self, points_mm: NDArray[np.float64]) -> NDArray[np.float64]:
        """∇h at points (..., 3), in the pose-0 frame, shape (..., 3) [-] (in the plane)."""
        u, v = self.local(points_mm)
        du = np.zeros(np.shape(u))
        dv = np.zeros(np.shape(u))
        for (a, b), c in zip(monomials(self.order), self.coefficients_mm, strict=True):
            if a:
                du = du + c * a * u ** (a - 1) * v**b
            if b:
                dv = dv + c * b * u**a * v ** (b - 1)
        return np.asarray(
            (du[..., None] * self.axes[0] + dv[..., None] * self.axes[1]) / self.scale_mm
        )

    def height_range_um(self) -> tuple[float, float]:
        """Min and max of h over the square ±s about q [µm] (for the report's form map)."""
        grid = np.linspace(-1.0, 1.0, 41)
        u, v = (g.ravel() for g in np.meshgrid(grid, grid, indexing="ij"))
        heights = _design(u, v, self.order) @ self.coefficients_mm * UM_PER_MM
        return float(heights.min()), float(heights.max())


def fit_surface(
    points_mm: NDArray[np.float64], plane: Plane, max_order: int = MAX_ORDER
) -> PlaneSurface:
    """Fit h to a station's CMM points (module docstring).

    Raises
    ------
    DegenerateGeometryError
        Fewer than 3 points remain after screening.
    """
    points = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
    heights = plane.signed_distance_mm(points)
    projected = points - heights[:, None] * plane.normal
    centre = projected.mean(axis=0)
    helper = np.eye(3)[int(np.argmin(np.abs(plane.normal)))]
    e1 = np.cross(plane.normal, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(plane.normal, e1)
    relative = projected - centre
    scale = float(max(np.max(np.abs(relative @ e1)), np.max(np.abs(relative @ e2)), 1e-9))
    u, v = relative @ e1 / scale, relative @ e2 / scale
    keep = np.ones(points.shape[0], dtype=bool)
    for _ in range(points.shape[0]):
        order = _feasible(int(keep.sum()), max_order)
        if order < 0:
            raise DegenerateGeometryError(
                f"{int(keep.sum())} plane points left after screening: at least 3 are needed"
            )
        design = _design(u[keep], v[keep], order)
        coefficients = np.linalg.lstsq(design, heights[keep], rcond=None)[0]
        residuals = heights - _design(u, v, order) @ coefficients
        kept = residuals[keep]
        sigma = max(1.4826 * float(np.median(np.abs(kept - np.median(kept)))), SCREEN_FLOOR_MM)
        worst = int(np.argmax(np.where(keep, np.abs(residuals), -np.inf)))
        if abs(residuals[worst]) <= SCREEN_SIGMAS * sigma:
            break
        keep[worst] = False  # one at a time: a gross outlier must not mask others
    cv = _cross_validate(u[keep], v[keep], heights[keep], max_order)
    best = min(cv.values())
    # Least leave-one-out RMS; ties (an exact fit: every order above the truth is exact) go to
    # the lower order.
    order = min(q for q, rms in cv.items() if rms <= best * (1.0 + 1e-6) + 1e-12)
    design = _design(u[keep], v[keep], order)
    coefficients = np.linalg.lstsq(design, heights[keep], rcond=None)[0]
    residuals = heights[keep] - design @ coefficients
    return PlaneSurface(
        normal=plane.normal.copy(),
        offset_mm=plane.offset_mm,
        centre_mm=centre,
        axes=np.stack([e1, e2]),
        scale_mm=scale,
        order=order,
        coefficients_mm=coefficients,
        n_points=int(keep.sum()),
        n_outliers=int((~keep).sum()),
        outlier_mask=~keep,
        rms_um=float(np.sqrt(np.mean(residuals**2)) * UM_PER_MM),
        cv_rms_um={q: rms * UM_PER_MM for q, rms in cv.items()},
    )


def _feasible(n_points: int, max_order: int) -> int:
    """Largest order ≤ max_order with at most n/2 terms (−1 when even the plane is too many)."""
    order = max_order
    while order >= 0 and len(monomials(order)) * 2 > n_points:
        order -= 1
    return order


def _cross_validate(
    u: NDArray[np.float64], v: NDArray[np.float64], heights: NDArray[np.float64], max_order: int
) -> dict[int, float]:
    """Leave-one-out RMS [mm] per order 0 … feasible: the PRESS residuals r_i / (1 − H_ii)
    of the hat matrix H = X (XᵀX)⁻¹ Xᵀ, exact for least squares (Allen 1974)."""
    out: dict[int, float] = {}
    for order in range(_feasible(heights.shape[0], max_order) + 1):
        design = _design(u, v, order)
        q, _ = np.linalg.qr(design)
        leverage = np.einsum("ij,ij->i", q, q)
        if np.any(leverage > 1.0 - 1e-9):
            break  # a point the fit cannot predict without itself: order too high
        residuals = heights - q @ (q.T @ heights)
        out[order] = float(np.sqrt(np.mean((residuals / (1.0 - leverage)) ** 2)))
    return out
