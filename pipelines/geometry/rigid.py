"""Rigid transforms x ↦ R x + T (no scale) and their weighted least-squares fit (method.md §5).

The fit is the weighted Kabsch/Umeyama solution without scale: weighted centroids, SVD of the
weighted cross-covariance of the centred point sets, and the reflection fixed so that det R = +1.
It minimises Σ w_i ‖R s_i + T − q_i‖² exactly (closed form, no iteration).
"""

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.errors import DegenerateGeometryError

#: Source points count as collinear when σ₂ ≤ COLLINEAR_RELATIVE_TOL · σ₁, with σ₁ ≥ σ₂ ≥ σ₃ the
#: singular values of the (weighted, centred) source points. σ₂/σ₁ is the ratio of the spread
#: across the best-fit line to the spread along it: 1e-6 is 1 µm off the line over a 1 m spread,
#: far above rounding (~1e-16) and below any real datum-hole layout (≥ 1e-2).
COLLINEAR_RELATIVE_TOL = 1e-6

#: Tolerance on ‖RᵀR − I‖ and |det R − 1| accepted by RigidTransform [-].
ROTATION_TOL = 1e-9


def check_points(points_mm: ArrayLike, name: str) -> NDArray[np.float64]:
    """Coerce to a finite float64 array of shape (n, 3); say what was received otherwise."""
    points = np.asarray(points_mm, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {points.shape}")
    bad = ~np.all(np.isfinite(points), axis=1)
    if np.any(bad):
        row = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name} must be finite, got {points[row].tolist()} in row {row}")
    return points


def check_rotation(rotation: ArrayLike) -> NDArray[np.float64]:
    """Coerce to float64 (3, 3) and check RᵀR = I and det R = +1 within ROTATION_TOL."""
    matrix = np.asarray(rotation, dtype=np.float64)
    if matrix.shape != (3, 3):
        raise ValueError(f"rotation must have shape (3, 3), got {matrix.shape}")
    if not np.all(np.isfinite(matrix)):
        raise ValueError(f"rotation must be finite, got {matrix.tolist()}")
    orthogonality = float(np.max(np.abs(matrix.T @ matrix - np.eye(3))))
    determinant = float(np.linalg.det(matrix))
    if orthogonality > ROTATION_TOL or abs(determinant - 1.0) > ROTATION_TOL:
        raise ValueError(
            "rotation must be orthonormal with det = +1, got max|RᵀR − I| = "
            f"{orthogonality:.3g} and det = {determinant:.12g}"
        )
    return matrix


def readonly_array(values: ArrayLike) -> NDArray[np.float64]:
    """A float64 copy that cannot be written to (for arrays held by frozen results)."""
    array = np.array(values, dtype=np.float64, copy=True)
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class RigidTransform:
    """A rigid transform x ↦ R x + T from a frame A to a frame B (e.g. ``cpcs2wcs``).

    Attributes
    ----------
    rotation : array, shape (3, 3)
        R, orthonormal with det R = +1 [-]. Stored read-only.
    translation_mm : array, shape (3,)
        T, the image of A's origin in B [mm]. Stored read-only.
    """

    rotation: NDArray[np.float64]
    translation_mm: NDArray[np.float64]

    def __post_init__(self) -> None:
        rotation = check_rotation(self.rotation)
        translation = np.asarray(self.translation_mm, dtype=np.float64)
        if translation.shape != (3,) or not np.all(np.isfinite(translation)):
            raise ValueError(
                f"translation_mm must be 3 finite numbers, got {translation.tolist()!r} "
                f"of shape {translation.shape}"
            )
        object.__setattr__(self, "rotation", readonly_array(rotation))
        object.__setattr__(self, "translation_mm", readonly_array(translation))

    @classmethod
    def identity(cls) -> "RigidTransform":
        """The transform x ↦ x."""
        return cls(rotation=np.eye(3), translation_mm=np.zeros(3))

    def apply_points(self, points_mm: ArrayLike) -> NDArray[np.float64]:
        """R p + T for points of shape (n, 3) or (3,) [mm]; the result has the input's shape."""
        points = np.asarray(points_mm, dtype=np.float64)
        if points.shape[-1:] != (3,) or points.ndim > 2:
            raise ValueError(f"points must have shape (n, 3) or (3,), got {points.shape}")
        return points @ self.rotation.T + self.translation_mm

    def apply_directions(self, directions: ArrayLike) -> NDArray[np.float64]:
        """R v for vectors of shape (n, 3) or (3,) (no translation, norms preserved) [-]."""
        vectors = np.asarray(directions, dtype=np.float64)
        if vectors.shape[-1:] != (3,) or vectors.ndim > 2:
            raise ValueError(f"directions must have shape (n, 3) or (3,), got {vectors.shape}")
        return vectors @ self.rotation.T

    def inverse(self) -> "RigidTransform":
        """The transform B → A: x ↦ Rᵀ x − Rᵀ T."""
        rotation_t = self.rotation.T
        return RigidTransform(rotation=rotation_t, translation_mm=-rotation_t @ self.translation_mm)

    def compose(self, other: "RigidTransform") -> "RigidTransform":
        """``self ∘ other``: apply ``other`` first, then ``self`` (the 4×4 product self · other).

        With ``a2b`` and ``b2c``, ``b2c.compose(a2b)`` is ``a2c``:
        x ↦ R_bc (R_ab x + T_ab) + T_bc.
        """
        return RigidTransform(
            rotation=self.rotation @ other.rotation,
            translation_mm=self.rotation @ other.translation_mm + self.translation_mm,
        )

    def as_matrix(self) -> NDArray[np.float64]:
        """The homogeneous 4×4 matrix [[R, T], [0, 1]] (T in mm)."""
        matrix = np.eye(4)
        matrix[:3, :3] = self.rotation
        matrix[:3, 3] = self.translation_mm
        return matrix


def check_positive(values: ArrayLike, n_points: int, name: str) -> NDArray[np.float64]:
    """One positive, finite value per point, shape (n,); say which one is not."""
    w = np.asarray(values, dtype=np.float64)
    if w.shape != (n_points,):
        raise ValueError(f"{name} must have shape ({n_points},), got {w.shape}")
    bad = ~(np.isfinite(w) & (w > 0))
    if np.any(bad):
        index = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"{name} must be positive and finite, got {float(w[index])!r} at index {index}"
        )
    return w


def check_weights(weights: ArrayLike | None, n_points: int) -> NDArray[np.float64]:
    """Weights of shape (n,), positive and finite; None means all ones."""
    return np.ones(n_points) if weights is None else check_positive(weights, n_points, "weights")


def fit_rigid(
    source_mm: ArrayLike, target_mm: ArrayLike, weights: ArrayLike | None = None
) -> RigidTransform:
    """Weighted least-squares rigid transform mapping source points onto target points.

    Minimises Σ w_i ‖R s_i + T − q_i‖² over rotations R (det R = +1) and translations T
    (method.md §5; Kabsch/Umeyama without scale):

    1. weighted centroids s̄ = Σ w_i s_i / Σ w_i, q̄ likewise;
    2. H = Σ w_i (s_i − s̄)(q_i − q̄)ᵀ = U S Vᵀ;
    3. R = V diag(1, 1, sign det(V Uᵀ)) Uᵀ (the reflection fix), T = q̄ − R s̄.

    Parameters
    ----------
    source_mm : array, shape (n, 3)
        Points in frame A, e.g. datum holes in CPCS [mm].
    target_mm : array, shape (n, 3)
        The same points measured in frame B, e.g. WCS [mm].
    weights : array, shape (n,), optional
        Positive finite weights w_i, e.g. 1/u_i² [1/mm²]; only their ratios matter.

    Returns
    -------
    RigidTransform
        ``a2b`` with target ≈ R source + T.

    Raises
    ------
    DegenerateGeometryError
        Fewer than 3 points, or source points collinear (σ₂ ≤ COLLINEAR_RELATIVE_TOL · σ₁ for
        the singular values of the weighted centred source points), coincident points included.
    ValueError
        Wrong shapes, non-finite values, or weights that are not positive and finite.
    """
    source = check_points(source_mm, "source_mm")
    target = check_points(target_mm, "target_mm")
    if source.shape != target.shape:
        raise ValueError(
            f"source_mm and target_mm must have the same shape, got {source.shape} and "
            f"{target.shape}"
        )
    n_points = source.shape[0]
    if n_points < 3:
        raise DegenerateGeometryError(f"rigid fit needs at least 3 points, got {n_points}")
    w = check_weights(weights, n_points)
    w = w / w.sum()

    source_centroid = w @ source
    target_centroid = w @ target
    source_centred = source - source_centroid
    target_centred = target - target_centroid

    root_w = np.sqrt(w)[:, np.newaxis]
    spread = np.linalg.svd(root_w * source_centred, compute_uv=False)
    if spread[1] <= COLLINEAR_RELATIVE_TOL * spread[0]:
        raise DegenerateGeometryError(
            "points are collinear: rotation about their line is undetermined "
            f"(singular values of the weighted centred source points {spread.tolist()} mm, "
            f"relative threshold {COLLINEAR_RELATIVE_TOL:g})"
        )

    cross_covariance = source_centred.T @ (w[:, np.newaxis] * target_centred)  # H = Σ w s qᵀ
    u, _, vt = np.linalg.svd(cross_covariance)
    reflection = np.sign(np.linalg.det(vt.T @ u.T))
    correction = np.diag([1.0, 1.0, reflection if reflection != 0 else 1.0])
    rotation = vt.T @ correction @ u.T  # R = V diag(1, 1, ±1) Uᵀ
    translation = target_centroid - rotation @ source_centroid  # T = q̄ − R s̄
    return RigidTransform(rotation=rotation, translation_mm=translation)
