"""The point-to-surface constraint of Eq. 15 for many samples, and its normal equations.

f_i(O, t) = n_i · (O + δ_i t) + d_i  [mm]                                    (Eq. 15)

f is linear in s = (O, t): f = A s + d with row i of A equal to [n_i, δ_i n_i]. The only
non-linearity is ‖t‖ = 1; the five degrees of freedom are O (3) and a tangent-plane step u (2)
of t: t(u) = normalise(t + B u), B an orthonormal basis of t's tangent plane, so that

    ∂f_i/∂O = n_i,      ∂f_i/∂u = δ_i n_iᵀ B     (at u = 0).

Every normal-equation matrix is assembled from 6 × 6 moment matrices Σ w_i a_i a_iᵀ, computed
as one matrix product with the cached products n_j n_k, so no per-sample Python runs and no
(n, 5) Jacobian is ever stored.
"""

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

# Index pairs (j, k), j ≤ k, of the cached normal products n_j n_k.
_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
_SYMMETRIC = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])


@dataclass(frozen=True)
class ConstraintSystem:
    """Eq. 15 for n samples with the per-sample products cached, stored row-wise.

    Attributes
    ----------
    normals : array, shape (n, 3)
        Unit plane normals n_i in CPCS [-].
    offsets_mm : array, shape (n,)
        Plane offsets d_i [mm].
    delta_mm : array, shape (n,)
        Readings δ_i [mm].
    normal_rows : array, shape (3, n)
        The normals again, one contiguous row per axis (fast matrix-vector products).
    normal_products : array, shape (6, n)
        n_j n_k for (j, k) in (xx, xy, xz, yy, yz, zz) [-].
    powers : array, shape (3, n)
        (1, δ_i, δ_i²) [1, mm, mm²].

    The unmasked moment matrix AᵀA and Aᵀd are computed on first use and kept (one pass over
    the samples per system, however many stages of a fit ask for them).
    """

    normals: NDArray[np.float64]
    offsets_mm: NDArray[np.float64]
    delta_mm: NDArray[np.float64]
    normal_rows: NDArray[np.float64]
    normal_products: NDArray[np.float64]
    powers: NDArray[np.float64]
    _cache: dict[str, NDArray[np.float64]] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    @classmethod
    def build(
        cls,
        normals: NDArray[np.float64],
        offsets_mm: NDArray[np.float64],
        delta_mm: NDArray[np.float64],
    ) -> "ConstraintSystem":
        """Cache the products; inputs must already be checked (shapes (n,3), (n,), (n,))."""
        rows = np.ascontiguousarray(normals.T)
        products = np.empty((6, normals.shape[0]))
        for column, (j, k) in enumerate(_PAIRS):  # six rows, not a loop over samples
            np.multiply(rows[j], rows[k], out=products[column])
        powers = np.empty((3, delta_mm.shape[0]))
        powers[0] = 1.0
        powers[1] = delta_mm
        np.multiply(delta_mm, delta_mm, out=powers[2])
        return cls(normals, offsets_mm, delta_mm, rows, products, powers)

    def squared_norms(self) -> NDArray[np.float64]:
        """‖n_i‖² = n_x² + n_y² + n_z² from the cached products, shape (n,) [-]."""
        squared: NDArray[np.float64] = self.normal_products[0] + self.normal_products[3]
        squared += self.normal_products[5]
        return squared

    @property
    def n_samples(self) -> int:
        """Number of samples n."""
        return int(self.delta_mm.shape[0])

    def residuals_mm(
        self,
        origin_mm: NDArray[np.float64],
        direction: NDArray[np.float64],
        out: NDArray[np.float64] | None = None,
        work: "Workspace | None" = None,
    ) -> NDArray[np.float64]:
        """f_i = n_i · O + δ_i n_i · t + d_i, shape (n,) [mm] (Eq. 15)."""
        result = self.residual_change_mm(origin_mm, direction, out, work)
        result += self.offsets_mm
        return result

    def residual_change_mm(
        self,
        origin_step_mm: NDArray[np.float64],
        direction_step: NDArray[np.float64],
        out: NDArray[np.float64] | None = None,
        work: "Workspace | None" = None,
    ) -> NDArray[np.float64]:
        """Δf_i = n_i · ΔO + δ_i n_i · Δt, shape (n,) [mm].

        Exact for the linear f of Eq. 15 and free of the cancellation against d_i that limits a
        freshly evaluated f to about 1e-14 mm, so f + Δf resolves cost changes near the optimum.
        `out` and `work` are optional preallocated buffers (no per-call allocation).
        """
        result = np.matmul(direction_step, self.normal_rows, out=out)  # n_i · Δt
        result *= self.delta_mm
        origin_part = np.matmul(
            origin_step_mm, self.normal_rows, out=None if work is None else work.second
        )
        result += origin_part
        return result

    def moment_matrix(
        self,
        mask: NDArray[np.float64] | NDArray[np.bool_] | None = None,
        work: "Workspace | None" = None,
    ) -> NDArray[np.float64]:
        """AᵀWA = Σ w_i a_i a_iᵀ with a_i = [n_i, δ_i n_i], shape (6, 6).

        Parameters
        ----------
        mask : array, shape (n,), optional
            w_i (1 or True for samples that count, 0 otherwise); None means all samples.
        work : Workspace, optional
            Preallocated buffers.
        """
        if mask is None:
            if "moments" not in self._cache:  # computed once per system (AᵀA is read often)
                self._cache["moments"] = _assemble(self.normal_products @ self.powers.T)
            return self._cache["moments"].copy()
        weighted = np.multiply(self.powers, mask, out=None if work is None else work.weighted)
        return _assemble(self.normal_products @ weighted.T)

    def moment_matrix_of(
        self, indices: NDArray[np.intp], weights: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Σ w_i a_i a_iᵀ over the samples ``indices`` only, shape (6, 6): what a change of
        those samples' weights adds to :meth:`moment_matrix` (a pass over them alone)."""
        weighted = self.powers[:, indices] * weights
        return _assemble(self.normal_products[:, indices] @ weighted.T)

    def offset_moments(self) -> NDArray[np.float64]:
        """Aᵀd = [Σ d_i n_i, Σ d_i δ_i n_i], shape (6,) [mm, mm²], computed once per system."""
        if "offset_moments" not in self._cache:
            self._cache["offset_moments"] = self.moment_vector(self.offsets_mm)
        return self._cache["offset_moments"].copy()

    def moment_vector(
        self, values: NDArray[np.float64], work: "Workspace | None" = None
    ) -> NDArray[np.float64]:
        """Aᵀv = [Σ v_i n_i, Σ v_i δ_i n_i], shape (6,), for v of shape (n,)."""
        scaled = np.multiply(values, self.delta_mm, out=None if work is None else work.scratch)
        return np.concatenate([self.normal_rows @ values, self.normal_rows @ scaled])


def _assemble(sums: NDArray[np.float64]) -> NDArray[np.float64]:
    """The 6 × 6 moment matrix from sums (6, 3) of Σ w δ^p n_j n_k (j ≤ k, p = 0, 1, 2)."""
    blocks = [sums[_SYMMETRIC, p] for p in range(3)]  # S_p = Σ w δ^p n nᵀ
    return np.block([[blocks[0], blocks[1]], [blocks[1], blocks[2]]])


class Workspace:
    """Preallocated per-sample buffers for the iterations on one system.

    At 10⁶ samples the first touch of freshly allocated arrays costs more than the arithmetic
    (page faults), so the solver reuses these instead of allocating per iteration.
    """

    def __init__(self, n_samples: int) -> None:
        self.second = np.empty(n_samples)
        self.weighted = np.empty((3, n_samples))
        self.scratch = np.empty(n_samples)
        self.difference = np.empty(n_samples)
        self.total = np.empty(n_samples)


def tangent_basis(direction: NDArray[np.float64]) -> NDArray[np.float64]:
    """Orthonormal basis B of the plane perpendicular to a unit vector t, shape (3, 2).

    The first column is the coordinate axis least aligned with t, made orthogonal to t; the second
    is t × b₁. (t, b₁, b₂) is right-handed.
    """
    axis = np.zeros(3)
    axis[int(np.argmin(np.abs(direction)))] = 1.0
    first = axis - (axis @ direction) * direction
    first /= np.linalg.norm(first)
    t, b = direction, first  # t × b₁ written out: np.cross's own products, without its overhead
    second = np.array(
        [t[1] * b[2] - t[2] * b[1], t[2] * b[0] - t[0] * b[2], t[0] * b[1] - t[1] * b[0]]
    )
    return np.column_stack([first, second])


def expansion(
    direction: NDArray[np.float64], basis: NDArray[np.float64] | None = None
) -> NDArray[np.float64]:
    """E = blockdiag(I₃, B): maps the 5-DOF step (ΔO, u) to (ΔO, Δt), shape (6, 5).

    ``basis``: tangent_basis(direction) when the caller already has it."""
    jacobian_map = np.zeros((6, 5))
    jacobian_map[:3, :3] = np.eye(3)
    jacobian_map[3:, 3:] = tangent_basis(direction) if basis is None else basis
    return jacobian_map


def scaled_spectrum(gram: NDArray[np.float64]) -> tuple[int, float]:
    """Numerical rank and condition number of J from its Gram matrix JᵀJ, columns scaled.

    Columns are scaled to unit norm (JᵀJ becomes a correlation matrix) so that millimetres,
    millimetres² and unit vectors compare. Singular values σ = √eig(JᵀJ); a column of zeros, or
    σ_k below 1e-7 σ_max (the Gram matrix resolves σ ratios to about √eps), does not count.

    Returns
    -------
    rank : int
    condition_number : float
        σ_max / σ_min of the scaled J (inf when rank deficient).
    """
    diagonal = np.diag(gram).copy()
    size = diagonal.shape[0]
    nonzero = diagonal > 0.0
    scale = np.where(nonzero, 1.0 / np.sqrt(np.where(nonzero, diagonal, 1.0)), 0.0)
    scaled = gram * scale[:, np.newaxis] * scale[np.newaxis, :]
    eigenvalues = np.clip(np.linalg.eigvalsh(scaled), 0.0, None)
    singular = np.sqrt(eigenvalues)
    largest = float(singular.max()) if size else 0.0
    if largest == 0.0:
        return 0, float("inf")
    rank = int(np.count_nonzero(singular > RANK_RTOL * largest))
    condition = largest / float(singular.min()) if rank == size else float("inf")
    return rank, condition


RANK_RTOL = 1e-7
