"""Method ``robust``: O, t, the sensor characteristic and a robust loss, on the measured surface.

Model (Eq. 4 and Eq. 15 with the plane's form and the characteristic, docs/robust.md)

    δ*_i = δ_i + Σ_{k=1..p} c_k (δ_i − δ_c)^k                      (characteristic.py)
    P_i  = O + δ*_i t                                                (Eq. 4)
    f_i  = n_i · P_i + d_i − h(b_i),  b_i = R_iᵀ (P_i − c − T_i) + c   (Eq. 15, surface.py)

fitted over θ = (O, u, c_1 … c_p) (u the tangent step of t, as in solver.py) by iteratively
reweighted least squares (irls.py): an ordinary least-squares start, Huber iterations with the
MAD scale, then Tukey's biweight with the scale fixed. Samples with |f_i| > 4.685 s get zero
weight and are flagged as outliers.

Algorithm (docs/robust.md, "Algorithm", Eqs. M1–M4). With h frozen at the beam's spot, f is
linear in the features x_i = (e_i^m n_i), e_i = δ_i − δ_c (M1), so every weighted cost and
Gauss–Newton step comes from one weighted moment matrix Σ w x xᵀ (M2, M3). A weighted least-
squares fit solves that model, re-evaluates h at the new spot and repeats until the step is
negligible: the fixed point of the samples' own Gauss–Newton, whose Jacobian leaves the
surface's slope out as well. IRLS takes Newton steps with ψ′ (M4) from the same moments.

What the poses can identify (the point-to-plane model). ∂f_i/∂O = m_i (the surface normal at
the spot, ≈ n_i), ∂f_i/∂u = δ*_i m_iᵀ B, ∂f_i/∂c_k = (δ_i − δ_c)^k m_i · t. Without the
characteristic, five DOF are identifiable once the plane tilts about two axes and moves along its
normal (method.md §3). The gain c_1 adds the column (δ_i − δ_c) m_i · t. When the plane only
tilts, every reading change is a linear function of the tilt angles, and so are the tangential
components of n_i that make up the columns of O across the beam: the gain is then confounded with
O across the beam and with the scale of t (‖t‖ = 1 is what fixes that scale, and a gain error
rescales t). It becomes identifiable only when the plane offsets d_i move along the normal
independently of the tilts (translations n along n_0). The higher powers k ≥ 2 need readings
spread over the window (at least p + 1 distinct values, well apart); a constant c_0 is never
identifiable (it is a shift of O along t), hence the model has none. Each order is checked on the
column-scaled Jacobian (condition number ≤ MAX_CONDITION, as observability.py does) and by the
tests of :func:`identifiable_order`; an order the poses cannot identify is refused with its
reason and the orders above it are not tried. Note that with the gain free, O (the point of true
distance 0) is an extrapolation by δ_c along t: its component along the beam has the standard
deviation δ_c · u(c_1) on top of what the paper's methods give.

Order p: the Bayesian information criterion BIC = n ln(RSS/n) + (5 + p) ln n over the
non-outlying samples (Schwarz 1978), p = 0 … max_order.

Covariance: the M-estimator sandwich A⁻¹ B A⁻¹ (geometry.covariance.sandwich_covariance, with
ψ = s ψ(z) in mm and ψ′(z)) over all of θ; the
(O, u) block is the covariance of (O, t) with the characteristic marginalised, mapped to
(O, t) by blockdiag(I, B) as for the other methods; the c block is the characteristic's.
"""

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.calibration.characteristic import Characteristic
from pipelines.calibration.constraint import (
    ConstraintSystem,
    expansion,
    scaled_spectrum,
    tangent_basis,
)
from pipelines.calibration.irls import (
    TUKEY_C,
    Loss,
    mad_scale_mm,
    psi,
    psi_prime,
    rho,
    weights,
)
from pipelines.calibration.observability import MAX_CONDITION, check_system
from pipelines.calibration.result import CalibrationResult
from pipelines.calibration.start import linear_start
from pipelines.calibration.surface import PlaneSurface
from pipelines.calibration.weights import histogram_counts
from pipelines.errors import CalibrationError, ObservabilityError
from pipelines.geometry.covariance import sandwich_from_moments
from pipelines.settings import DEFAULT_BINS, DEFAULT_CHARACTERISTIC_MAX_ORDER

DEFAULT_MAX_ORDER = DEFAULT_CHARACTERISTIC_MAX_ORDER
MIN_SAMPLES = 6
GN_MAX_ITERATIONS = 100
IRLS_MAX_ITERATIONS = 60
STEP_TOL = 1e-12
WEIGHT_TOL = 1e-5
HESSIAN_REFRESH = 1e-3
"""Largest weight change [-] since IRLS took its Hessian's weights ψ′ up to which it keeps them."""
MIN_INDEPENDENT_SHARE = 0.01
MAX_TERM_U_MM = 2e-3


@dataclass(frozen=True)
class RobustSettings:
    """Settings of the robust method.

    Attributes
    ----------
    max_order : int
        Largest order p of the characteristic (0 = no characteristic) [-].
    loss : {"tukey", "huber"}
        Final loss: Tukey's biweight (redescending; outliers get zero weight) or Huber.
    outlier_threshold : float
        |f_i| / s above which a sample is flagged [-] (Tukey's c by default).
    """

    max_order: int = DEFAULT_MAX_ORDER
    loss: Loss = "tukey"
    outlier_threshold: float = TUKEY_C


@dataclass(frozen=True)
class Geometry:
    """Poses of the samples, for the beam's spot on the surface (b_i of the module docstring).

    rotations (n, 3, 3), translations_mm (n, 3), pivot_mm (3,), surface at pose 0 (None = flat).
    """

    rotations: NDArray[np.float64]
    translations_mm: NDArray[np.float64]
    pivot_mm: NDArray[np.float64]
    surface: PlaneSurface | None


@dataclass
class _State:
    origin: NDArray[np.float64]
    direction: NDArray[np.float64]
    coefficients: NDArray[np.float64]
    _basis: NDArray[np.float64] | None = None

    @property
    def basis(self) -> NDArray[np.float64]:
        """tangent_basis(t), computed once per state."""
        if self._basis is None:
            self._basis = tangent_basis(self.direction)
        return self._basis

    def moved(self, step: NDArray[np.float64]) -> "_State":
        t = self.direction + self.basis @ step[3:5]
        return _State(self.origin + step[:3], t / np.linalg.norm(t), self.coefficients + step[5:])

    def truncated(self, order: int) -> "_State":
        c = np.zeros(order)
        k = min(order, self.coefficients.shape[0])
        c[:k] = self.coefficients[:k]
        return _State(self.origin.copy(), self.direction.copy(), c)


_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
"""(j, l), j ≤ l: the products n_j n_l whose weighted moments make up every Gram matrix."""


class _Problem:
    """The samples and the model of the module docstring.

    Everything that does not depend on (O, t, c) is computed once here: the normals as rows, the
    powers e_i^m of e_i = δ_i − δ_c, the products n_j n_l, and the beam's spot in the surface's
    own coordinates reduced to ũ_i = ũ⁰_i + (O + δ*_i t) · r_i and ṽ_i likewise, with
    r_i = R_i e1 / s (since (R_iᵀ x) · e1 = x · R_i e1) and
    ũ⁰_i = ((−c − T_i) · R_i e1 + (c − q) · e1) / s: an evaluation of f is then a few products
    over (3, n) rows, with no (n, 3) temporaries.

    Features (Eq. M1 of docs/robust.md). With h_i frozen, f_i is linear in
    z = (a_0, …, a_Q), Q = max(p_max, 1):

        f_i = Σ_{m=0..Q} e_i^m (n_i · a_m) + d_i − h_i,
        a_0 = O + δ_c t,  a_1 = (1 + c_1) t,  a_m = c_m t (m ≥ 2)

    (δ_i = δ_c + e_i in Eq. 4), so every weighted Gram matrix Σ w_i x_i x_iᵀ of the 3(Q + 1)
    features x_i = (e_i^m n_i) is assembled from the 6 (2Q + 1) moments Σ w_i n_ij n_il e_i^m,
    one (6, n) × (n, 2Q + 1) product (:meth:`gram`).
    """

    def __init__(
        self,
        normals: NDArray[np.float64],
        offsets: NDArray[np.float64],
        delta: NDArray[np.float64],
        centre_mm: float,
        max_order: int,
        geometry: Geometry | None,
        inside: NDArray[np.bool_] | None = None,
    ) -> None:
        """geometry: the poses of every given sample when inside (the samples' mask) is given,
        else of these samples only."""
        n = delta.shape[0]
        self.normals = normals
        self.offsets = offsets
        self.delta = delta
        self.centre_mm = centre_mm
        self.size = max(max_order, 1)  # Q, the highest power of e among the features
        self.surface = None if geometry is None else geometry.surface
        offset = delta - centre_mm
        self.power_rows = np.empty((2 * self.size + 1, n))  # e^0 … e^{2Q}
        self.power_rows[0] = 1.0
        for m in range(1, 2 * self.size + 1):
            np.multiply(self.power_rows[m - 1], offset, out=self.power_rows[m])
        features = 3 * (self.size + 1)
        pair_of = {pair: i for i, pair in enumerate(_PAIRS)}
        self._gram_pair = np.array(
            [
                [pair_of[(min(a % 3, b % 3), max(a % 3, b % 3))] for b in range(features)]
                for a in range(features)
            ]
        )
        index = np.arange(features)
        self._gram_power = index[:, None] // 3 + index[None, :] // 3
        # [n_j | r_ij (ũ) | r_ij (ṽ)] side by side, and [d_i | ũ⁰_i | ṽ⁰_i]: f and the spot in one
        # product with O and one with t (evaluate).
        k = 1 if self.surface is None or geometry is None else 3
        self._rows = np.empty((3, k * n))
        self._bases = np.empty((k, n))
        self._rows[:, :n] = normals.T
        self._bases[0] = offsets
        if self.surface is not None and geometry is not None:
            _spot_terms(geometry, self.surface, inside, self._rows[:, n:], self._bases[1:])
        self.normal_rows = self._rows[:, :n]  # n_i as rows (3, n)
        self._pair_rows = np.empty((len(_PAIRS), n))
        for i, (a, b) in enumerate(_PAIRS):
            np.multiply(self.normal_rows[a], self.normal_rows[b], out=self._pair_rows[i])
        # One scratch buffer, reused by every pass: t · rows and O · rows in evaluate, the
        # weighted n_j n_l in gram, the weighted n_j in vector.
        self._products = np.empty((2, max(k, 3) * n))
        self._weighted_pairs = self._products.reshape(-1)[: 6 * n].reshape(6, n)
        self._weighted_normals = self._products.reshape(-1)[: 3 * n].reshape(3, n)
        self._unit_gram: NDArray[np.float64] | None = None
        self.iterations = 0  # steps taken with f evaluated over the samples, every stage
        self.model_steps = 0  # Gauss–Newton steps on the moment model (no pass over samples)

    def evaluate(self, state: _State) -> NDArray[np.float64]:
        """f (n,) [mm] at a state (Eq. 15 with Eq. 4 and the surface h at the beam's spot):
        rows [n_i · P_i + d_i, ũ_i, ṽ_i] with P_i = O + δ*_i t (class docstring)."""
        order = state.coefficients.shape[0]
        true_delta = (
            self.delta + state.coefficients @ self.power_rows[1 : order + 1]
            if order
            else self.delta
        )
        size = self._rows.shape[1]  # t · rows and O · rows, two matrix–vector products
        along, at_origin = self._products[0, :size], self._products[1, :size]
        np.matmul(state.direction, self._rows, out=along)
        np.matmul(state.origin, self._rows, out=at_origin)
        rows = along.reshape(self._bases.shape)
        rows *= true_delta
        rows += at_origin.reshape(self._bases.shape)
        rows += self._bases
        if self.surface is not None and rows.shape[0] == 3:
            return np.asarray(rows[0] - self.surface.height_local_mm(rows[1], rows[2]))
        return np.array(rows[0])

    def gram(self, w: NDArray[np.float64]) -> NDArray[np.float64]:
        """Σ w_i x_i x_iᵀ of the features (class docstring), shape (3(Q + 1), 3(Q + 1))."""
        np.multiply(self._pair_rows, w, out=self._weighted_pairs)
        moments = self._weighted_pairs @ self.power_rows.T  # (6, 2Q + 1)
        return np.asarray(moments[self._gram_pair, self._gram_power])

    def unit_gram_without(self, left_out: NDArray[np.bool_]) -> NDArray[np.float64]:
        """:meth:`gram` of weights 1 except 0 where left_out: the unit Gram matrix less the few
        samples left out (a pass over those only)."""
        chosen = np.flatnonzero(left_out)
        moments = self._pair_rows[:, chosen] @ self.power_rows[:, chosen].T
        return np.asarray(self.unit_gram() - moments[self._gram_pair, self._gram_power])

    def unit_gram(self) -> NDArray[np.float64]:
        """:meth:`gram` with every w_i = 1 (kept: least squares, rank and BIC's start use it)."""
        if self._unit_gram is None:
            self._unit_gram = self.gram(np.ones(self.delta.shape[0]))
        return self._unit_gram

    def vector(self, wf: NDArray[np.float64]) -> NDArray[np.float64]:
        """Σ_i (w_i f_i) x_i, shape (3(Q + 1),), in the order of z (a_0, a_1, …)."""
        np.multiply(self.normal_rows, wf, out=self._weighted_normals)
        products = self._weighted_normals @ self.power_rows[: self.size + 1].T  # (3, Q + 1)
        return np.asarray(products.T.ravel())

    def features(self, state: _State) -> NDArray[np.float64]:
        """z = (a_0, …, a_Q) of a state (class docstring), shape (3(Q + 1),)."""
        c, t = state.coefficients, state.direction
        a = np.zeros((self.size + 1, 3))
        a[0] = state.origin + self.centre_mm * t
        a[1] = (1.0 + (c[0] if c.shape[0] else 0.0)) * t
        a[2 : c.shape[0] + 1] = c[1:, None] * t
        return a.ravel()

    def feature_jacobian(self, state: _State) -> NDArray[np.float64]:
        """∂z/∂θ, θ = (O, u, c_1 … c_p), shape (3(Q + 1), 5 + p): J = X ∂z/∂θ per sample."""
        c, t, basis = state.coefficients, state.direction, state.basis
        out = np.zeros((3 * (self.size + 1), 5 + c.shape[0]))
        out[:3, :3] = np.eye(3)
        out[:3, 3:5] = self.centre_mm * basis
        out[3:6, 3:5] = (1.0 + (c[0] if c.shape[0] else 0.0)) * basis
        for k in range(1, c.shape[0] + 1):
            if k >= 2:
                out[3 * k : 3 * k + 3, 3:5] = c[k - 1] * basis
            out[3 * k : 3 * k + 3, 4 + k] = t
        return out

    def curvature_of_features(
        self, state: _State, vector: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Σ_j b_j ∂²z_j/∂θ², shape (5 + p, 5 + p): the Hessian's part from z(θ) being nonlinear
        (b = Σ w f x). With t(u) = (t + B u)/‖t + B u‖, ∂²t/∂u_a∂u_b = −δ_ab t at u = 0, so
        ∂²a_m/∂u² = −κ_m t I (κ_0 = δ_c, κ_1 = 1 + c_1, κ_m = c_m) and ∂²a_m/∂c_m∂u = B."""
        c, t, basis = state.coefficients, state.direction, state.basis
        blocks = vector.reshape(self.size + 1, 3)
        kappa = np.zeros(self.size + 1)
        kappa[0] = self.centre_mm
        kappa[1] = 1.0 + (c[0] if c.shape[0] else 0.0)
        kappa[2 : c.shape[0] + 1] = c[1:]
        out = np.zeros((5 + c.shape[0], 5 + c.shape[0]))
        out[3:5, 3:5] = -float(kappa @ (blocks @ t)) * np.eye(2)
        for k in range(1, c.shape[0] + 1):
            out[4 + k, 3:5] = out[3:5, 4 + k] = blocks[k] @ basis
        return out

    def normal_matrix(self, state: _State, gram: NDArray[np.float64]) -> NDArray[np.float64]:
        """JᵀWJ = (∂z/∂θ)ᵀ G (∂z/∂θ) for a feature Gram matrix G, shape (5 + p, 5 + p)."""
        jacobian = self.feature_jacobian(state)
        return np.asarray(jacobian.T @ gram @ jacobian)


def _spot_terms(
    geometry: Geometry,
    surface: PlaneSurface,
    inside: NDArray[np.bool_] | None,
    rows: NDArray[np.float64],
    bases: NDArray[np.float64],
) -> None:
    """The beam's spot terms (see _Problem), written into rows (3, 2n) = [r_i (ũ) | r_i (ṽ)],
    r_i = R_i e / s, and bases (2, n) = [ũ⁰; ṽ⁰], for the samples of inside (None = all)."""
    n = bases.shape[1]
    # R_i e for both in-plane axes at once: one (3 N, 3) × (3, 2) product, as rows (2, 3, N).
    rotated = (geometry.rotations.reshape(-1, 3) @ (surface.axes.T / surface.scale_mm)).T
    rotated = rotated.reshape(2, -1, 3).transpose(0, 2, 1)
    translations = geometry.translations_mm
    if inside is not None and not bool(np.all(inside)):
        chosen = np.flatnonzero(inside)
        translations = np.take(translations, chosen, axis=0)
    else:
        chosen = None
    for k, axis in enumerate(surface.axes):
        block = rows[:, k * n : (k + 1) * n]
        if chosen is None:
            block[...] = rotated[k]
        else:
            np.take(rotated[k], chosen, axis=1, out=block, mode="clip")
        # ũ⁰ = (−c − T_i) · r_i + (c − q) · e1 / s
        bases[k] = -np.einsum("jn,nj->n", block, translations)
        bases[k] -= geometry.pivot_mm @ block
        bases[k] += float((geometry.pivot_mm - surface.centre_mm) @ axis) / surface.scale_mm


def _scaled_solve(matrix: NDArray[np.float64], right: NDArray[np.float64]) -> NDArray[np.float64]:
    """x of matrix x = right, the matrix's columns scaled to unit diagonal first."""
    norms = np.sqrt(np.diag(matrix))
    norms = np.where(norms > 0, norms, 1.0)
    scaled = matrix / np.outer(norms, norms)
    try:
        solution = np.linalg.solve(scaled, right / norms)
    except np.linalg.LinAlgError:
        solution = np.linalg.lstsq(scaled, right / norms, rcond=None)[0]
    return np.asarray(solution / norms)


def _small(step: NDArray[np.float64], state: _State) -> bool:
    return bool(
        np.linalg.norm(step[:3]) <= STEP_TOL * (1.0 + np.linalg.norm(state.origin))
        and np.linalg.norm(step[3:]) <= STEP_TOL * (1.0 + np.linalg.norm(state.coefficients))
    )


@dataclass(frozen=True)
class _Model:
    """Σ w_i f_i² with h frozen at a reference state z₀ whose residuals f⁰ are known (Eq. M2):

        S(z) = Σ w f⁰² + 2 bᵀ (z − z₀) + (z − z₀)ᵀ G (z − z₀),  b = Σ w f⁰ x,  G = Σ w x xᵀ,

    exact for every z because f is linear in z once h is frozen. Built around the reference's
    own residuals, not around d − h, so that no large terms cancel.
    """

    gram: NDArray[np.float64]
    vector: NDArray[np.float64]
    cost: float
    reference: NDArray[np.float64]

    def cost_at(self, z: NDArray[np.float64]) -> float:
        change = z - self.reference
        return self.cost + float(2.0 * self.vector @ change + change @ self.gram @ change)

    def step(self, problem: _Problem, state: _State) -> NDArray[np.float64]:
        """The Gauss–Newton step of S at a state: −(JᵀWJ)⁻¹ JᵀW f from moments (Eq. M3)."""
        jacobian = problem.feature_jacobian(state)
        gradient = jacobian.T @ (
            self.vector + self.gram @ (problem.features(state) - self.reference)
        )
        return _scaled_solve(jacobian.T @ self.gram @ jacobian, -gradient)


def _minimise(problem: _Problem, model: _Model, state: _State) -> tuple[_State, bool]:
    """Minimise the model S (h frozen) by Gauss–Newton with step halving, as the samples' own
    Gauss–Newton would, but at the cost of (5 + p)-sized products. Returns the state and whether
    it moved (False: the first step was already negligible)."""
    cost = model.cost_at(problem.features(state))
    moved = False
    for _ in range(GN_MAX_ITERATIONS):
        step = model.step(problem, state)
        if _small(step, state):
            break
        for _ in range(30):
            trial = state.moved(step)
            new_cost = model.cost_at(problem.features(trial))
            if new_cost <= cost * (1.0 + 1e-12) or new_cost == 0.0:
                break
            step = 0.5 * step
        else:
            break
        state, cost, moved = trial, new_cost, True
        problem.model_steps += 1
        if _small(step, state):
            break
    return state, moved


def _least_squares(
    problem: _Problem,
    state: _State,
    w: NDArray[np.float64],
    gram: NDArray[np.float64],
    reference: tuple[_State, NDArray[np.float64]] | None = None,
) -> tuple[_State, NDArray[np.float64]]:
    """Minimise Σ w_i f_i² (gram = Σ w x xᵀ): the model S of one weighted Gram matrix solved
    with h frozen, then h re-evaluated at the new spot and S rebuilt around it, until a fresh
    evaluation gives a negligible Gauss–Newton step (the fixed point of the samples' own
    Gauss–Newton, whose Jacobian leaves the surface's slope out too). Returns the state and f
    at it. reference: a state whose f is known to build the first S around (default: state)."""
    reference_state, f = reference if reference is not None else (state, problem.evaluate(state))
    for _ in range(GN_MAX_ITERATIONS):
        wf = w * f
        model = _Model(gram, problem.vector(wf), float(wf @ f), problem.features(reference_state))
        new, moved = _minimise(problem, model, state)
        if not moved and new is reference_state:
            return reference_state, f
        f_new = problem.evaluate(new)
        if moved:
            rose = float(w @ (f_new * f_new)) > model.cost * (1.0 + 1e-12)
            if rose and state is reference_state:
                return reference_state, f  # the surface's slope outweighs what is left
            problem.iterations += 1
        state = reference_state = new
        f = f_new
    return reference_state, f


def _irls(
    problem: _Problem, state: _State, f: NDArray[np.float64], loss: Loss, scale_mm: float | None
) -> tuple[_State, float, NDArray[np.float64]]:
    """Minimise Σ ρ(f/s) from a state whose f is given: Newton steps on the moments
    (Eq. M4: Σ ψ′ JᵀJ plus the curvature of z(θ) as the Hessian, Σ w f x = s Σ ψ x the
    gradient; the IRLS weights' JᵀWJ where that is not positive definite), halved until Σ ρ
    does not grow;
    s re-estimated by the MAD at each step when scale_mm is None, else fixed. Stops when the
    step is negligible and no weight changed by more than WEIGHT_TOL. Returns the state, s and
    f at the state."""
    s = math.nan if scale_mm is None else scale_mm
    z: NDArray[np.float64] | None = None  # f / s, and Σ ρ(z), carried over while s is fixed
    objective = math.nan
    previous: NDArray[np.float64] | None = None
    curvature: NDArray[np.float64] | None = None  # the features' Σ ψ′ x xᵀ, kept while valid
    curvature_weights = np.zeros(0)  # the weights w where it was taken
    for _ in range(IRLS_MAX_ITERATIONS):
        if scale_mm is None:
            s, z = mad_scale_mm(f), None
        if z is None:
            z = f / s
            objective = float(np.sum(rho(z, loss)))
        w = weights(z, loss)
        jacobian = problem.feature_jacobian(state)
        vector = problem.vector(w * f)
        gradient = jacobian.T @ vector
        change = math.inf if previous is None else float(np.max(np.abs(w - previous)))
        if curvature is None or float(np.max(np.abs(w - curvature_weights))) > HESSIAN_REFRESH:
            curvature, curvature_weights = problem.gram(psi_prime(z, loss)), w
        hessian = jacobian.T @ curvature @ jacobian
        if previous is not None:  # not at the stage's start, where b is another loss's
            hessian += problem.curvature_of_features(state, vector)
        if not _positive_definite(hessian):  # far from the minimum, or Tukey's descending part
            hessian = jacobian.T @ problem.gram(w) @ jacobian
        step = _scaled_solve(hessian, -gradient)
        for halvings in range(30):  # noqa: B007 (read after the loop)
            trial = state.moved(step)
            f_trial = problem.evaluate(trial)
            z_trial = f_trial / s
            trial_objective = float(np.sum(rho(z_trial, loss)))
            if trial_objective <= objective * (1.0 + 1e-12):
                break
            step = 0.5 * step
        else:
            break
        if halvings:
            curvature = None  # a poor Hessian: take it afresh at the next iterate
        state, f, z, objective = trial, f_trial, z_trial, trial_objective
        problem.iterations += 1
        if _small(step, state) and change <= WEIGHT_TOL:
            break
        previous = w
    return state, s, f


def _positive_definite(matrix: NDArray[np.float64]) -> bool:
    diagonal = np.diag(matrix)
    if not np.all(diagonal > 0.0):
        return False
    scale = 1.0 / np.sqrt(diagonal)
    try:
        np.linalg.cholesky(matrix * np.outer(scale, scale))
    except np.linalg.LinAlgError:
        return False
    return True


def identifiable_order(
    problem: _Problem, state: _State, max_order: int, sigma_mm: float
) -> tuple[int, tuple[str, ...]]:
    """Largest order ≤ max_order the poses identify, and why the next one is refused.

    - Order 1 (the gain) needs reading changes that are not a linear function of the tilts: the
      share of the variance of δ that a least-squares fit on (1, n_i) leaves unexplained must be
      at least MIN_INDEPENDENT_SHARE (module docstring).
    - Order k ≥ 2 needs (δ − δ_c)^k to be independent of the lower powers: at least k + 1
      distinct readings and a variance inflation of its column below MAX_CONDITION.
    - The term must be determined: its predicted standard uncertainty at the window's edge,
      s √(JᵀJ)⁻¹_kk h^k (s the MAD of the residuals of the least-squares fit at max_order, h
      the largest |δ − δ_c|), must
      not exceed MAX_TERM_U_MM (2 µm, the level of a vendor's linearity sheet). The gain also
      trades against the inclination θ of t to the normal (n · t = cos θ scales like 1 + c_1),
      so tilts that determine θ weakly make it useless even with normal moves: on the paper's
      ±0.6° grid u(c_1) ≈ 1 % (≈ 16 µm at the edge), on ±3° tilts with 8000 samples ≈ 0.03 %.
    - And the column-scaled Jacobian of the whole model must have full rank and a condition
      number ≤ MAX_CONDITION.
    """
    if max_order == 0:
        return 0, ()
    tilted = np.concatenate([problem.normal_rows, problem.power_rows[1:2]])  # n_i, e_i
    tilt_rests, tilt_spreads = _nested_residuals(tilted)
    share = tilt_rests[3] / tilt_spreads[3] if tilt_spreads[3] else 0.0
    if share < MIN_INDEPENDENT_SHARE:
        return 0, (
            f"characteristic order 1 refused: only {share:.2g} of the readings' variance is "
            f"independent of the tilts (at least {MIN_INDEPENDENT_SHARE:g} is needed), so the "
            "gain c_1 is confounded with O across the beam and the scale of t: the plane offsets "
            "must move along its normal independently of the tilts",
        )
    gram = problem.normal_matrix(state.truncated(max_order), problem.unit_gram())
    n_distinct = _distinct_up_to(problem.delta, max_order + 1)
    rests, spreads = _nested_residuals(problem.power_rows[1 : max_order + 1])  # e, …, e^p
    scale = 1.0 / np.sqrt(np.where(np.diag(gram) > 0, np.diag(gram), 1.0))
    scaled = gram * np.outer(scale, scale)
    half_width = float(np.max(np.abs(problem.delta - problem.centre_mm)))
    for order in range(1, max_order + 1):
        size = 5 + order
        rank, condition = scaled_spectrum(gram[:size, :size])
        if rank == size:
            covariance = np.linalg.inv(scaled[:size, :size]) * np.outer(scale[:size], scale[:size])
            term_u_mm = sigma_mm * float(np.sqrt(covariance[-1, -1])) * half_width**order
            if term_u_mm > MAX_TERM_U_MM:
                why = (
                    "the gain c_1 trades against the inclination θ of t to the plane's normal "
                    "(n · t = cos θ scales like 1 + c_1), which these tilts determine too weakly"
                    if order == 1
                    else f"(δ − δ_c)^{order} trades against O and t on these poses"
                )
                return order - 1, (
                    f"characteristic order {order} refused: its term would be uncertain by "
                    f"{term_u_mm * 1e3:.3g} µm at the window's edge (limit "
                    f"{MAX_TERM_U_MM * 1e3:g} µm): {why}",
                )
        spread = spreads[order - 1]  # e^order on 1, e, …, e^{order−1}
        inflation = spread / max(rests[order - 1], 1e-300) if spread else math.inf
        if n_distinct <= order or inflation > MAX_CONDITION:
            if n_distinct > max_order:
                n_distinct = int(np.unique(problem.delta).size)
            return order - 1, (
                f"characteristic order {order} refused: (δ − δ_c)^{order} is confounded with "
                f"the lower powers ({n_distinct} distinct readings, variance inflation "
                f"{inflation:.3g}): the readings do not spread over the window enough",
            )
        if rank < size or condition > MAX_CONDITION:
            return order - 1, (
                f"characteristic order {order} refused: the Jacobian of O, t and c_1 … c_{order} "
                f"has rank {rank} of {size}, condition number {condition:.3g} (columns scaled; "
                f"limit {MAX_CONDITION:.0e})",
            )
    return max_order, ()


def _nested_residuals(rows: NDArray[np.float64]) -> tuple[list[float], list[float]]:
    """For rows x_0 … x_{m−1} (m, n): the residual sum of squares of each x_k fitted by least
    squares on a constant and x_0 … x_{k−1}, and Σ (x_k − x̄_k)². From the Gram matrix C of the
    centred rows (the constant eliminated exactly): rest_k = C_kk − C_k,<k C_<k⁻¹ C_<k,k
    (the Schur complement), the small systems by least squares so that a singular C (too few
    distinct readings) gives rest ≈ 0 instead of failing."""
    centred = rows - rows.mean(axis=1, keepdims=True)
    gram = centred @ centred.T
    rests = [float(gram[0, 0])]
    for k in range(1, gram.shape[0]):
        fit = np.linalg.lstsq(gram[:k, :k], gram[:k, k], rcond=None)[0]
        rests.append(max(float(gram[k, k] - gram[:k, k] @ fit), 0.0))
    return rests, [float(v) for v in np.diag(gram)]


def _distinct_up_to(values: NDArray[np.float64], limit: int) -> int:
    """The number of distinct values when it is below limit, else limit (no sort)."""
    rest = values
    for count in range(limit):
        if rest.size == 0:
            return count
        rest = rest[rest != rest[0]]
    return limit


def calibrate_robust(
    normals: ArrayLike,
    offsets_mm: ArrayLike,
    delta_mm: ArrayLike,
    *,
    range_mm: tuple[float, float] = (-math.inf, math.inf),
    bins: int = DEFAULT_BINS,
    geometry: Geometry | None = None,
    centre_mm: float | None = None,
    settings: RobustSettings | None = None,
) -> CalibrationResult:
    """Calibrate O, t and the characteristic of one sensor robustly (module docstring).

    Parameters
    ----------
    normals, offsets_mm, delta_mm : as for :func:`pipelines.calibration.calibrate`.
    range_mm : (float, float)
        Measurable window; samples outside are dropped before fitting [mm].
    bins : int
        Histogram bins for the result's bin_edges/bin_counts (not used by the fit).
    geometry : Geometry, optional
        Poses and the measured surface; None (or a None surface) = the flat plane.
    centre_mm : float, optional
        δ_c; default the centre of range_mm, or of the fitted readings when it is infinite.
    settings : RobustSettings, optional

    Raises
    ------
    CalibrationError
        Too few samples inside the range.
    ObservabilityError
        The poses cannot determine O and t.
    """
    settings = settings or RobustSettings()
    if settings.max_order < 0:
        raise ValueError(f"max_order must be ≥ 0, got {settings.max_order}")
    samples = _Samples.select(normals, offsets_mm, delta_mm, range_mm, settings.max_order)
    centre = samples.centre_mm(range_mm) if centre_mm is None else float(centre_mm)
    system = ConstraintSystem.build(samples.normals, samples.offsets, samples.delta)
    check_system(system)
    problem = _Problem(
        samples.normals,
        samples.offsets,
        samples.delta,
        centre,
        settings.max_order,
        geometry,
        samples.inside,
    )
    fit, f = _fit(problem, system, settings)
    return _robust_result(problem, fit, f, samples, settings, bins)


@dataclass(frozen=True)
class _Samples:
    """The samples inside the window, and which of the given ones they are."""

    normals: NDArray[np.float64]
    offsets: NDArray[np.float64]
    delta: NDArray[np.float64]
    inside: NDArray[np.bool_]

    @classmethod
    def select(
        cls,
        normals: ArrayLike,
        offsets_mm: ArrayLike,
        delta_mm: ArrayLike,
        range_mm: tuple[float, float],
        max_order: int,
    ) -> "_Samples":
        """Checked samples inside range_mm (CalibrationError when too few remain)."""
        from pipelines.calibration.calibrate import _check_samples

        normal_array, offsets, delta = _check_samples(normals, offsets_mm, delta_mm)
        low, high = float(range_mm[0]), float(range_mm[1])
        inside = (delta >= low) & (delta <= high)
        n_used = int(np.count_nonzero(inside))
        if n_used < MIN_SAMPLES + max_order:
            raise CalibrationError(
                f"{n_used} of {delta.size} samples inside the range [{low:g}, {high:g}] mm: at "
                f"least {MIN_SAMPLES + max_order} are needed"
            )
        return cls(normal_array[inside], offsets[inside], delta[inside], inside)

    def centre_mm(self, range_mm: tuple[float, float]) -> float:
        """δ_c: the centre of the window, or of the readings when the window is unbounded."""
        low, high = float(range_mm[0]), float(range_mm[1])
        if math.isfinite(low) and math.isfinite(high):
            return 0.5 * (low + high)
        return 0.5 * float(self.delta.min() + self.delta.max())


@dataclass(frozen=True)
class _Fit:
    """Where the stages of the robust fit ended."""

    state: _State
    scale_mm: float
    order: int
    bic: dict[int, float]
    refused: tuple[str, ...]


def _fit(
    problem: _Problem, system: ConstraintSystem, settings: RobustSettings
) -> tuple[_Fit, NDArray[np.float64]]:
    """The stages of the module docstring: least squares at the largest order, the identifiable
    order, Huber then Tukey, the order by BIC over the good samples, the final robust fit.
    Returns the fit and f at its state."""
    everyone = np.ones(problem.delta.shape[0])
    origin0, direction0 = linear_start(system)
    start = _State(origin0, direction0, np.zeros(0)).truncated(settings.max_order)
    richest, f = _least_squares(problem, start, everyone, problem.unit_gram())
    sigma = mad_scale_mm(f)
    max_order, refused = identifiable_order(problem, richest, settings.max_order, sigma)
    # 1. Least squares, Huber with the MAD scale, then Tukey with the scale fixed, at max order.
    state = richest.truncated(max_order)
    known = (state, f) if max_order == settings.max_order else None
    state, f = _least_squares(problem, state, everyone, problem.unit_gram(), known)
    state, scale, f = _irls(problem, state, f, "huber", None)
    state, scale, f = _irls(problem, state, f, "tukey", scale)
    good = np.abs(f) <= settings.outlier_threshold * scale
    # 2. The order by BIC over the good samples.
    order, bic, fits = _bic_order(problem, state, f, good, max_order)
    # 3. Final robust fit at that order, from the least-squares fit to the good samples.
    state, f = fits[order]
    state, scale, f = _irls(problem, state, f, settings.loss, mad_scale_mm(f))
    return _Fit(state, scale, order, bic, refused), f


def _bic_order(
    problem: _Problem,
    state: _State,
    f: NDArray[np.float64],
    good: NDArray[np.bool_],
    max_order: int,
) -> tuple[int, dict[int, float], dict[int, tuple[_State, NDArray[np.float64]]]]:
    """The order p ≤ max_order of least BIC = n ln(RSS/n) + (5 + p) ln n over the good samples,
    the BIC of each and the least-squares fit (state, f) of each. Every order's fit uses the
    one Gram matrix of the good samples (its leading block is a lower order's), and starts from
    the model around the robust state, whose f is known."""
    n_good = int(good.sum())
    w = good.astype(np.float64)
    gram = problem.unit_gram_without(~good)
    bic: dict[int, float] = {}
    fits: dict[int, tuple[_State, NDArray[np.float64]]] = {}
    for order in range(max_order + 1):
        fits[order] = _least_squares(problem, state.truncated(order), w, gram, (state, f))
        residual = fits[order][1][good]
        rss = max(float(residual @ residual), 1e-300)
        bic[order] = n_good * math.log(rss / n_good) + (5 + order) * math.log(n_good)
    return min(bic, key=lambda q: (bic[q], q)), bic, fits


def _robust_result(
    problem: _Problem,
    fit: _Fit,
    f: NDArray[np.float64],
    samples: _Samples,
    settings: RobustSettings,
    bins: int,
) -> CalibrationResult:
    """The CalibrationResult of a finished fit (f at its state): outliers, rank, the sandwich
    covariance."""
    state, scale, loss = fit.state, fit.scale_mm, settings.loss
    z = f / scale
    outliers = np.abs(z) > settings.outlier_threshold
    size = 5 + state.coefficients.shape[0]
    rank, condition = scaled_spectrum(problem.normal_matrix(state, problem.unit_gram()))
    if rank < size or condition > MAX_CONDITION:
        raise ObservabilityError(
            f"the robust fit's Jacobian at the solution has rank {rank} of {size}, "
            f"condition number {condition:.3g} (limit {MAX_CONDITION:.0e})"
        )
    covariance, slopes = _sandwich(problem, state, z, scale, loss)
    jacobian_map = expansion(state.direction)
    covariance_ot = jacobian_map @ covariance[:5, :5] @ jacobian_map.T
    characteristic = Characteristic(
        centre_mm=float(problem.centre_mm),
        coefficients=state.coefficients.copy(),
        covariance=np.array(covariance[5:, 5:]),
        max_order=settings.max_order,
        bic=fit.bic,
        refused=fit.refused,
    )
    edges, counts = histogram_counts(samples.delta, bins)
    residuals_um = f * 1e3
    n_given = int(samples.inside.size)
    return CalibrationResult(
        method="robust",
        origin_mm=state.origin.copy(),
        direction=state.direction.copy(),
        epsilon_mm=0.0,
        delta_mm=samples.delta.copy(),
        weights=np.asarray(weights(z, loss), dtype=np.float64),
        bin_edges_mm=edges,
        bin_counts=counts,
        residuals_um=residuals_um,
        residual_rms_um=float(np.sqrt(np.mean(residuals_um[~outliers] ** 2))),
        n_samples=n_given,
        n_filtered=n_given - int(samples.delta.size),
        iterations=problem.iterations,
        converged=True,
        message=f"IRLS ({loss}) converged; characteristic order {fit.order} by BIC"
        + (f"; {fit.refused[0]}" if fit.refused else ""),
        jacobian_rank=rank,
        condition_number=condition,
        covariance=0.5 * (covariance_ot + covariance_ot.T),
        effective_weights=np.asarray(slopes, dtype=np.float64),
        n_outliers=int(outliers.sum()),
        outlier_mask=outliers,
        characteristic=characteristic,
    )


def _sandwich(
    problem: _Problem, state: _State, z: NDArray[np.float64], scale_mm: float, loss: Loss
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The M-estimator sandwich over θ and the ψ′ it used (module docstring), its bread
    A = Σ ψ′ JᵀJ and meat B = Σ (s ψ)² JᵀJ from the feature moments (Eq. M3)."""
    slopes = psi_prime(z, loss)
    scaled_psi = scale_mm * psi(z, loss)
    meat = problem.normal_matrix(state, problem.gram(scaled_psi * scaled_psi))
    n = int(z.shape[0])
    try:
        bread = problem.normal_matrix(state, problem.gram(slopes))
        return sandwich_from_moments(bread, meat, n), slopes
    except ValueError:  # Tukey's descending part made A indefinite: drop its negative ψ′
        slopes = np.maximum(slopes, 0.0)
        bread = problem.normal_matrix(state, problem.gram(slopes))
        return sandwich_from_moments(bread, meat, n), slopes


def robust_residuals_mm(
    result: CalibrationResult,
    normals: NDArray[np.float64],
    offsets_mm: NDArray[np.float64],
    delta_mm: NDArray[np.float64],
    geometry: Geometry | None = None,
) -> NDArray[np.float64]:
    """f_i of the module docstring for new samples with a robust result's O, t, characteristic
    (the flat plane when geometry or its surface is None), shape (n,) [mm]."""
    characteristic = result.characteristic
    order = 0 if characteristic is None else characteristic.order
    centre = 0.0 if characteristic is None else characteristic.centre_mm
    problem = _Problem(normals, offsets_mm, delta_mm, centre, order, geometry)
    coefficients = np.zeros(0) if characteristic is None else characteristic.coefficients
    state = _State(result.origin_mm, result.direction, np.asarray(coefficients))
    return problem.evaluate(state)


def geometry_subset(geometry: Geometry | None, mask: NDArray[np.bool_]) -> Geometry | None:
    """The geometry of the samples selected by mask."""
    if geometry is None:
        return None
    if bool(np.all(mask)):
        return geometry
    return Geometry(
        geometry.rotations[mask],
        geometry.translations_mm[mask],
        geometry.pivot_mm,
        geometry.surface,
    )
