"""Method ``robust``: O, t, the sensor characteristic and a robust loss, on the measured surface.

Model (Eq. 4 and Eq. 15 with the plane's form and the characteristic, docs/robust.md)

    δ*_i = δ_i + Σ_{k=1..p} c_k (δ_i − δ_c)^k                      (characteristic.py)
    P_i  = O + δ*_i t                                                (Eq. 4)
    f_i  = n_i · P_i + d_i − h(b_i),  b_i = R_iᵀ (P_i − c − T_i) + c   (Eq. 15, surface.py)

fitted over θ = (O, u, c_1 … c_p) (u the tangent step of t, as in solver.py) by Gauss–Newton
inside iteratively reweighted least squares (irls.py): an ordinary least-squares start, Huber
iterations with the MAD scale, then Tukey's biweight with the scale fixed. Samples with
|f_i| > 4.685 s get zero weight and are flagged as outliers.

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

from pipelines.calibration.characteristic import Characteristic, powers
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
from pipelines.geometry.covariance import sandwich_covariance
from pipelines.settings import DEFAULT_BINS, DEFAULT_CHARACTERISTIC_MAX_ORDER

DEFAULT_MAX_ORDER = DEFAULT_CHARACTERISTIC_MAX_ORDER
MIN_SAMPLES = 6
GN_MAX_ITERATIONS = 100
IRLS_MAX_ITERATIONS = 60
STEP_TOL = 1e-12
WEIGHT_TOL = 1e-5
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

    def moved(self, step: NDArray[np.float64]) -> "_State":
        basis = tangent_basis(self.direction)
        t = self.direction + basis @ step[3:5]
        return _State(self.origin + step[:3], t / np.linalg.norm(t), self.coefficients + step[5:])

    def truncated(self, order: int) -> "_State":
        c = np.zeros(order)
        k = min(order, self.coefficients.shape[0])
        c[:k] = self.coefficients[:k]
        return _State(self.origin.copy(), self.direction.copy(), c)


@dataclass(frozen=True)
class _Evaluation:
    """f at one state and the per-sample factors its Jacobian is built from."""

    state: _State
    f: NDArray[np.float64]  # (n,) [mm]
    true_delta: NDArray[np.float64]  # δ*_i (n,) [mm]
    along: NDArray[np.float64]  # n_i · t (n,) [-]


class _Problem:
    """The samples and the model of the module docstring.

    Everything that does not depend on (O, t, c) is computed once here: the normals as rows, the
    powers of the reading, and the beam's spot in the surface's own coordinates reduced to
    ũ_i = ũ⁰_i + (O + δ*_i t) · r_i and ṽ_i likewise, with r_i = R_i e1 / s (since
    (R_iᵀ x) · e1 = x · R_i e1) and ũ⁰_i = ((−c − T_i) · R_i e1 + (c − q) · e1) / s: an evaluation
    of f is then a few products over (3, n) rows, with no (n, 3) temporaries. The Jacobian is
    kept transposed, (5 + p, n) rows, in one buffer reused by every evaluation (its first three
    rows, the normals, never change).
    """

    def __init__(
        self,
        normals: NDArray[np.float64],
        offsets: NDArray[np.float64],
        delta: NDArray[np.float64],
        centre_mm: float,
        max_order: int,
        geometry: Geometry | None,
    ) -> None:
        self.normals = normals
        self.offsets = offsets
        self.delta = delta
        self.all_powers = powers(delta, centre_mm, max_order)
        self.centre_mm = centre_mm
        self.geometry = geometry if geometry is not None and geometry.surface is not None else None
        self.surface = None if self.geometry is None else self.geometry.surface
        self._normal_rows = np.ascontiguousarray(normals.T)
        self._power_rows = np.ascontiguousarray(self.all_powers.T)
        self._jacobian_rows = np.empty((5 + max_order, delta.shape[0]))
        self._jacobian_rows[:3] = self._normal_rows
        self._spot: tuple[NDArray[np.float64], ...] | None = None
        if self.geometry is not None and self.surface is not None:
            self._spot = _spot_terms(self.geometry, self.surface)
        self.iterations = 0  # Gauss–Newton steps taken, over every stage

    def evaluate(self, state: _State) -> _Evaluation:
        """f (n,) [mm] at a state (Eq. 15 with Eq. 4 and the surface h)."""
        order = state.coefficients.shape[0]
        true_delta = (
            self.delta + state.coefficients @ self._power_rows[:order] if order else self.delta
        )
        along = state.direction @ self._normal_rows
        f = state.origin @ self._normal_rows
        f += true_delta * along
        f += self.offsets
        if self._spot is not None and self.surface is not None:
            u0, v0, u_rows, v_rows = self._spot
            u = u0 + state.origin @ u_rows
            u += true_delta * (state.direction @ u_rows)
            v = v0 + state.origin @ v_rows
            v += true_delta * (state.direction @ v_rows)
            f -= self.surface.height_local_mm(u, v)
        return _Evaluation(state, f, true_delta, along)

    def residuals(self, state: _State) -> NDArray[np.float64]:
        """f (n,) [mm] at a state."""
        return self.evaluate(state).f

    def jacobian_rows(self, evaluation: _Evaluation) -> NDArray[np.float64]:
        """(∂f/∂θ)ᵀ, shape (5 + p, n), in the shared buffer (valid until the next call).

        The surface's slope (∇h ≤ 1e-4 for µm of form over tens of mm) is left out: Gauss–Newton
        then converges to the same solution, only slightly more slowly.
        """
        order = evaluation.state.coefficients.shape[0]
        rows = self._jacobian_rows[: 5 + order]
        basis = tangent_basis(evaluation.state.direction)
        np.matmul(basis.T, self._normal_rows, out=rows[3:5])
        rows[3:5] *= evaluation.true_delta
        if order:
            np.multiply(self._power_rows[:order], evaluation.along, out=rows[5:])
        return rows


def _spot_terms(geometry: Geometry, surface: PlaneSurface) -> tuple[NDArray[np.float64], ...]:
    """ũ⁰, ṽ⁰ (n,) and the rows r_i = R_i e / s, (3, n), of the beam's spot (see _Problem)."""
    out: list[NDArray[np.float64]] = []
    for axis in surface.axes:
        rotated = np.einsum("njk,k->jn", geometry.rotations, axis) / surface.scale_mm  # (3, n)
        start = -(geometry.pivot_mm + geometry.translations_mm)  # −c − T_i, (n, 3)
        base = np.einsum("nj,jn->n", start, rotated)
        base += float((geometry.pivot_mm - surface.centre_mm) @ axis) / surface.scale_mm
        out += [base, np.ascontiguousarray(rotated)]
    return out[0], out[2], out[1], out[3]


def _weighted_step(
    f: NDArray[np.float64], rows: NDArray[np.float64], w: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Gauss–Newton step of Σ w f² for Jᵀ given as rows (k, n), columns scaled to unit norm.

    JᵀWJ and JᵀW f in one product each; the column scaling is applied to the k × k matrix.
    """
    weighted = rows * w
    gram = weighted @ rows.T
    right = -(weighted @ f)
    norms = np.sqrt(np.diag(gram))
    norms = np.where(norms > 0, norms, 1.0)
    gram /= np.outer(norms, norms)
    right /= norms
    try:
        solution = np.linalg.solve(gram, right)
    except np.linalg.LinAlgError:
        solution = np.linalg.lstsq(gram, right, rcond=None)[0]
    return np.asarray(solution / norms)


def _small(step: NDArray[np.float64], state: _State) -> bool:
    return bool(
        np.linalg.norm(step[:3]) <= STEP_TOL * (1.0 + np.linalg.norm(state.origin))
        and np.linalg.norm(step[3:]) <= STEP_TOL * (1.0 + np.linalg.norm(state.coefficients))
    )


def _least_squares(problem: _Problem, state: _State, w: NDArray[np.float64]) -> _State:
    """Minimise Σ w_i f_i² by Gauss–Newton with step halving."""
    current = problem.evaluate(state)
    cost = float(w @ (current.f * current.f))
    for _ in range(GN_MAX_ITERATIONS):
        step = _weighted_step(current.f, problem.jacobian_rows(current), w)
        if _small(step, state):
            return state
        for _ in range(30):
            trial = problem.evaluate(state.moved(step))
            new_cost = float(w @ (trial.f * trial.f))
            if new_cost <= cost * (1.0 + 1e-12) or new_cost == 0.0:
                break
            step = 0.5 * step
        else:
            return state
        current, state, cost = trial, trial.state, new_cost
        problem.iterations += 1
        if _small(step, state):
            return state
    return state


def _irls(
    problem: _Problem, state: _State, loss: Loss, scale_mm: float | None
) -> tuple[_State, float]:
    """IRLS for Σ ρ(f/s): one Gauss–Newton step per reweighting (halved until Σ ρ does not
    grow); s re-estimated by the MAD at each step when scale_mm is None, else fixed."""
    current = problem.evaluate(state)
    s = mad_scale_mm(current.f) if scale_mm is None else scale_mm
    previous = np.full_like(current.f, -1.0)
    for _ in range(IRLS_MAX_ITERATIONS):
        if scale_mm is None:
            s = mad_scale_mm(current.f)
        z = current.f / s
        w = weights(z, loss)
        objective = float(np.sum(rho(z, loss)))
        step = _weighted_step(current.f, problem.jacobian_rows(current), w)
        for _ in range(30):
            trial = problem.evaluate(state.moved(step))
            if float(np.sum(rho(trial.f / s, loss))) <= objective * (1.0 + 1e-12):
                break
            step = 0.5 * step
        else:
            break
        current, state = trial, trial.state
        problem.iterations += 1
        if _small(step, state) and float(np.max(np.abs(w - previous))) <= WEIGHT_TOL:
            break
        previous = w
    return state, s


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
    tilts = np.column_stack([np.ones(problem.delta.shape[0]), problem.normals])
    centred = problem.delta - problem.delta.mean()
    fitted = tilts @ np.linalg.lstsq(tilts, problem.delta, rcond=None)[0]
    total = float(centred @ centred)
    share = float((problem.delta - fitted) @ (problem.delta - fitted)) / total if total else 0.0
    if share < MIN_INDEPENDENT_SHARE:
        return 0, (
            f"characteristic order 1 refused: only {share:.2g} of the readings' variance is "
            f"independent of the tilts (at least {MIN_INDEPENDENT_SHARE:g} is needed), so the "
            "gain c_1 is confounded with O across the beam and the scale of t: the plane offsets "
            "must move along its normal independently of the tilts",
        )
    rows = problem.jacobian_rows(problem.evaluate(state.truncated(max_order)))
    gram = rows @ rows.T
    n_distinct = int(np.unique(problem.delta).size)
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
        column = problem.all_powers[:, order - 1]
        lower = np.column_stack([np.ones_like(column), problem.all_powers[:, : order - 1]])
        rest = column - lower @ np.linalg.lstsq(lower, column, rcond=None)[0]
        spread = float(np.sum((column - column.mean()) ** 2))
        inflation = spread / max(float(rest @ rest), 1e-300) if spread else math.inf
        if n_distinct <= order or inflation > MAX_CONDITION:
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
        geometry_subset(geometry, samples.inside),
    )
    fit = _fit(problem, system, settings)
    return _robust_result(problem, fit, samples, settings, bins)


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


def _fit(problem: _Problem, system: ConstraintSystem, settings: RobustSettings) -> _Fit:
    """The stages of the module docstring: least squares at the largest order, the identifiable
    order, Huber then Tukey, the order by BIC over the good samples, the final robust fit."""
    everyone = np.ones(problem.delta.shape[0])
    origin0, direction0 = linear_start(system)
    start = _State(origin0, direction0, np.zeros(0))
    richest = _least_squares(problem, start.truncated(settings.max_order), everyone)
    sigma = mad_scale_mm(problem.residuals(richest))
    max_order, refused = identifiable_order(problem, richest, settings.max_order, sigma)
    # 1. Least squares, Huber with the MAD scale, then Tukey with the scale fixed, at max order.
    state = _least_squares(problem, richest.truncated(max_order), everyone)
    state, scale = _irls(problem, state, "huber", None)
    state, scale = _irls(problem, state, "tukey", scale)
    good = np.abs(problem.residuals(state)) <= settings.outlier_threshold * scale
    # 2. The order by BIC over the good samples.
    order, bic, fits = _bic_order(problem, state, good, max_order)
    # 3. Final robust fit at that order, from the least-squares fit to the good samples.
    state = fits[order]
    state, scale = _irls(problem, state, settings.loss, mad_scale_mm(problem.residuals(state)))
    return _Fit(state, scale, order, bic, refused)


def _bic_order(
    problem: _Problem, state: _State, good: NDArray[np.bool_], max_order: int
) -> tuple[int, dict[int, float], dict[int, _State]]:
    """The order p ≤ max_order of least BIC = n ln(RSS/n) + (5 + p) ln n over the good samples,
    the BIC of each and the least-squares fit of each."""
    n_good = int(good.sum())
    bic: dict[int, float] = {}
    fits: dict[int, _State] = {}
    for order in range(max_order + 1):
        fits[order] = _least_squares(problem, state.truncated(order), good.astype(np.float64))
        residual = problem.residuals(fits[order])[good]
        rss = max(float(residual @ residual), 1e-300)
        bic[order] = n_good * math.log(rss / n_good) + (5 + order) * math.log(n_good)
    return min(bic, key=lambda q: (bic[q], q)), bic, fits


def _robust_result(
    problem: _Problem, fit: _Fit, samples: _Samples, settings: RobustSettings, bins: int
) -> CalibrationResult:
    """The CalibrationResult of a finished fit: outliers, rank, the sandwich covariance."""
    state, scale, loss = fit.state, fit.scale_mm, settings.loss
    evaluation = problem.evaluate(state)
    rows = problem.jacobian_rows(evaluation)
    z = evaluation.f / scale
    outliers = np.abs(z) > settings.outlier_threshold
    rank, condition = scaled_spectrum(rows @ rows.T)
    if rank < rows.shape[0] or condition > MAX_CONDITION:
        raise ObservabilityError(
            f"the robust fit's Jacobian at the solution has rank {rank} of {rows.shape[0]}, "
            f"condition number {condition:.3g} (limit {MAX_CONDITION:.0e})"
        )
    covariance, slopes = _sandwich(rows.T, z, scale, loss)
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
    residuals_um = evaluation.f * 1e3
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
    jacobian: NDArray[np.float64], z: NDArray[np.float64], scale_mm: float, loss: Loss
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The M-estimator sandwich over θ and the ψ′ it used (module docstring)."""
    slopes = psi_prime(z, loss)
    try:
        return sandwich_covariance(jacobian, scale_mm * psi(z, loss), slopes), slopes
    except ValueError:  # Tukey's descending part made A indefinite: drop its negative ψ′
        slopes = np.maximum(slopes, 0.0)
        return sandwich_covariance(jacobian, scale_mm * psi(z, loss), slopes), slopes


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
    return problem.residuals(state)


def geometry_subset(geometry: Geometry | None, mask: NDArray[np.bool_]) -> Geometry | None:
    """The geometry of the samples selected by mask."""
    if geometry is None:
        return None
    return Geometry(
        geometry.rotations[mask],
        geometry.translations_mm[mask],
        geometry.pivot_mm,
        geometry.surface,
    )
