"""Levenberg–Marquardt for the dead-band objective of Eqs. 19–22 over the five DOF of (O, t).

g_i = max(|f_i| − b_i, 0) with b_i = λ_i ε                                     (Eq. 19)
G = ½ Σ g_i²                                                                   (Eq. 21)
(O, t)* = argmin G                                                              (Eq. 22)

The signed dead-band residual r_i = sign(f_i) g_i = f_i − clip(f_i, −b_i, b_i) has the derivative
∂f_i where |f_i| > b_i and 0 inside the band, so the Gauss–Newton matrix is the moment matrix of
the active samples; the model Hessian adds the exact curvature of the unit-sphere retraction.
b = 0 (unweighted) is ordinary least squares on f with every sample active.
t is kept on the unit sphere: t ← normalise(t + B u), B re-based on t at every iteration.
Damping is Marquardt-like, μ·D with D constant on the O block and on the u block (the running
maximum of each block's mean diagonal of JᵀJ, which is frame-independent), updated by Nielsen's
rule.
"""

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pipelines.calibration.constraint import ConstraintSystem, Workspace, expansion


@dataclass(frozen=True)
class SolverSettings:
    """Stopping rules of the Levenberg–Marquardt iteration.

    Attributes
    ----------
    max_iterations : int
        Iterations allowed before giving up.
    gradient_tol : float
        Stop when max_j |J_jᵀ r| / (‖J_j‖ ‖r‖) ≤ this (cosine between r and each column) [-].
    step_tol : float
        Stop when ‖ΔO‖ ≤ step_tol (1 mm + ‖O‖) and ‖u‖ ≤ step_tol [rad].
    cost_tol : float
        Stop when an accepted step's actual and predicted relative decrease of G are ≤ this. It
        is below the resolution of G itself on purpose: the decrease is computed as
        ½ Σ (r − r′)(r + r′) with f updated by its exact change, and a looser value would stop
        short along weakly determined directions of t.
    initial_damping : float
        μ at the first iteration, relative to the damping scale D. Small, because the model is
        exact in O and exact to second order in u (Eq. 15 is linear in (O, t)).
    """

    max_iterations: int = 200
    gradient_tol: float = 1e-12
    step_tol: float = 1e-12
    cost_tol: float = 1e-18
    initial_damping: float = 1e-6


@dataclass(frozen=True)
class SolverOutcome:
    """Where the iteration stopped and why."""

    origin_mm: NDArray[np.float64]
    direction: NDArray[np.float64]
    cost_mm2: float
    iterations: int
    converged: bool
    message: str


def dead_band(
    residuals_mm: NDArray[np.float64], band_mm: NDArray[np.float64] | None
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Signed dead-band residuals r = sign(f) max(|f| − b, 0) and the active mask (Eq. 19).

    Returns the mask as float (1 active, 0 inside the band), or None when every sample is active
    (b is None: ordinary least squares).
    """
    if band_mm is None:
        return residuals_mm, None
    signed = np.empty_like(residuals_mm)
    mask = np.empty(residuals_mm.shape, dtype=bool)
    _dead_band_into(residuals_mm, band_mm, -band_mm, signed, mask)
    return signed, mask.astype(np.float64)


def _dead_band_into(
    residuals_mm: NDArray[np.float64],
    band_mm: NDArray[np.float64],
    negative_band_mm: NDArray[np.float64],
    signed: NDArray[np.float64],
    mask: NDArray[np.bool_],
) -> None:
    """Eq. 19 into preallocated arrays: r = f − clip(f, −b, b); active where r ≠ 0 (|f| > b)."""
    np.clip(residuals_mm, negative_band_mm, band_mm, out=signed)
    np.subtract(residuals_mm, signed, out=signed)
    np.not_equal(signed, 0.0, out=mask)


#: Above this share of the samples changing sides of the dead band, AᵀWA is summed afresh.
MASK_REFRESH_SHARE = 0.25


class _ActiveMoments:
    """AᵀWA of the dead band's active samples (W the 0/1 mask of Eq. 19), kept between
    iterations and updated by the samples that crossed the band since: near the optimum few do,
    so an iteration pays a comparison of the masks instead of a moment pass. Summed afresh
    when more than MASK_REFRESH_SHARE of the samples changed (and at the first call)."""

    def __init__(self, system: ConstraintSystem, work: Workspace) -> None:
        self.system, self.work = system, work
        self.mask: NDArray[np.bool_] | None = None
        self.moments = np.zeros((6, 6))

    def at(self, mask: NDArray[np.bool_] | None) -> NDArray[np.float64]:
        """AᵀWA for this mask (a copy); None, no dead band: AᵀA of every sample (the system's
        cached one)."""
        if mask is None:
            return self.system.moment_matrix()
        if self.mask is not None:
            changed = np.flatnonzero(mask != self.mask)
            if changed.size <= MASK_REFRESH_SHARE * mask.size:
                if changed.size:
                    signs = np.where(mask[changed], 1.0, -1.0)  # +1 entered, −1 left the band
                    self.moments += self.system.moment_matrix_of(changed, signs)
                    self.mask[changed] = mask[changed]
                return self.moments.copy()
        self.moments = self.system.moment_matrix(mask, self.work)
        self.mask = mask.copy()
        return self.moments.copy()


class _Iterate:
    """f, r and the active mask at one point, in reusable buffers."""

    def __init__(self, n_samples: int, banded: bool) -> None:
        self.residuals = np.empty(n_samples)
        self.signed = np.empty(n_samples) if banded else self.residuals
        self.mask: NDArray[np.bool_] | None = np.empty(n_samples, dtype=bool) if banded else None

    def update(
        self, band: NDArray[np.float64] | None, negative_band: NDArray[np.float64] | None
    ) -> float:
        """Recompute r and the mask from f; return G = ½ Σ r²."""
        if band is not None and negative_band is not None and self.mask is not None:
            _dead_band_into(self.residuals, band, negative_band, self.signed, self.mask)
        return 0.5 * float(self.signed @ self.signed)


def solve(
    system: ConstraintSystem,
    origin_mm: NDArray[np.float64],
    direction: NDArray[np.float64],
    band_mm: NDArray[np.float64] | None = None,
    settings: SolverSettings = SolverSettings(),
    work: Workspace | None = None,
) -> SolverOutcome:
    """Minimise G = ½ Σ g_i² (Eq. 21) from a start (O, t) by Levenberg–Marquardt (Eq. 22).

    Parameters
    ----------
    system : ConstraintSystem
        Eq. 15 for the samples.
    origin_mm, direction : array, shape (3,)
        Start; direction is normalised.
    band_mm : array, shape (n,), optional
        Dead band b_i = λ_i ε [mm]; None for ordinary least squares (ε = 0).
    settings : SolverSettings
        Stopping rules.
    work : Workspace, optional
        Preallocated buffers for this system (shared between calls to save page faults).
    """
    work = Workspace(system.n_samples) if work is None else work
    origin = np.asarray(origin_mm, dtype=np.float64).copy()
    t = np.asarray(direction, dtype=np.float64) / np.linalg.norm(direction)
    negative_band = None if band_mm is None else -band_mm
    active_moments = _ActiveMoments(system, work)
    current = _Iterate(system.n_samples, band_mm is not None)
    trial = _Iterate(system.n_samples, band_mm is not None)
    system.residuals_mm(origin, t, out=current.residuals, work=work)
    cost = current.update(band_mm, negative_band)
    damping = settings.initial_damping
    growth = 2.0
    diagonal_max = np.zeros(5)
    for iteration in range(1, settings.max_iterations + 1):
        if cost == 0.0:
            return SolverOutcome(
                origin,
                t,
                cost,
                iteration - 1,
                True,
                "every residual is inside its dead band (G = 0)",
            )
        jacobian_map = expansion(t)
        moments = active_moments.at(current.mask)
        gauss_newton = jacobian_map.T @ moments @ jacobian_map  # JᵀJ, 5 × 5
        moment_vector = system.moment_vector(current.signed, work)  # Aᵀr, 6
        gradient = jacobian_map.T @ moment_vector  # Jᵀr, 5
        # Curvature of the retraction t(u) = normalise(t + B u): ∂²t/∂u² = −t I, so
        # Σ r_i ∂²f_i/∂u² = −(Σ r_i δ_i n_i · t) I. f is linear in (O, t): this is the only
        # second-order term, and with it the iteration converges quadratically even along
        # weakly determined directions of t (it is the Lagrange multiplier of ‖t‖ = 1).
        hessian = gauss_newton.copy()
        hessian[3:, 3:] -= float(moment_vector[3:] @ t) * np.eye(2)
        column_norms = np.sqrt(np.diag(gauss_newton))
        with np.errstate(divide="ignore", invalid="ignore"):
            cosines = np.where(column_norms > 0, np.abs(gradient) / column_norms, 0.0)
        if float(cosines.max()) <= settings.gradient_tol * np.sqrt(2.0 * cost):
            return SolverOutcome(
                origin,
                t,
                cost,
                iteration - 1,
                True,
                "gradient is orthogonal to the residuals (gradient_tol)",
            )
        # Distance to the optimum as the undamped Newton step measures it (a damped step is
        # shortened along weakly determined directions and would stop the iteration early).
        if _is_small(_newton_step(hessian, gradient), origin, settings.step_tol):
            return SolverOutcome(
                origin, t, cost, iteration - 1, True, "Newton step is below step_tol"
            )
        # Damping scale: one value per block (O, u), the running maximum of the block's mean
        # diagonal. Unlike per-column diag(JᵀJ) it does not depend on the CPCS axes or on the
        # choice of B, so the iteration is equivariant under rigid motions of the set-up.
        diagonal = np.diag(gauss_newton)
        block_means = np.array([diagonal[:3].mean()] * 3 + [diagonal[3:].mean()] * 2)
        diagonal_max = np.maximum(diagonal_max, block_means)
        scaling = np.where(diagonal_max > 0, diagonal_max, 1.0)
        while True:
            step = np.linalg.solve(hessian + damping * np.diag(scaling), -gradient)
            direction_step = _retraction_step(t, jacobian_map[3:, 3:], step[3:])
            # f updated by its exact change (no cancellation against d, no rounding of the
            # normalisation), and the decrease of G as ½ Σ (r − r')(r + r'), so that decreases
            # near round-off still count.
            system.residual_change_mm(step[:3], direction_step, out=trial.residuals, work=work)
            trial.residuals += current.residuals
            new_cost = trial.update(band_mm, negative_band)
            np.subtract(current.signed, trial.signed, out=work.difference)
            np.add(current.signed, trial.signed, out=work.total)
            actual = 0.5 * float(work.difference @ work.total)
            predicted = -(float(gradient @ step) + 0.5 * float(step @ hessian @ step))
            if actual > 0.0 and predicted > 0.0:
                ratio = actual / predicted
                damping *= max(1.0 / 3.0, 1.0 - (2.0 * ratio - 1.0) ** 3)  # Nielsen
                growth = 2.0
                origin = origin + step[:3]
                t = t + direction_step
                t /= np.linalg.norm(t)
                current, trial = trial, current
                cost = new_cost
                if actual <= settings.cost_tol * (cost + actual) and predicted <= (
                    settings.cost_tol * (cost + actual)
                ):
                    return SolverOutcome(
                        origin, t, cost, iteration, True, "relative decrease of G is below cost_tol"
                    )
                break
            if _is_small(step, origin, settings.step_tol):
                return SolverOutcome(
                    origin, t, cost, iteration, True, "no further decrease of G at step_tol"
                )
            damping *= growth
            growth *= 2.0
            if not np.isfinite(damping) or damping > 1e300:
                return SolverOutcome(
                    origin, t, cost, iteration, False, "damping overflow: no step decreases G"
                )
    return SolverOutcome(
        origin,
        t,
        cost,
        settings.max_iterations,
        False,
        f"maximum number of iterations ({settings.max_iterations}) reached",
    )


def _newton_step(
    hessian: NDArray[np.float64], gradient: NDArray[np.float64]
) -> NDArray[np.float64]:
    """−H⁻¹ g when H is positive definite, else an infinite step (not a convergence signal)."""
    try:
        factor = np.linalg.cholesky(hessian)
    except np.linalg.LinAlgError:
        return np.full(5, np.inf)
    return np.asarray(-np.linalg.solve(factor.T, np.linalg.solve(factor, gradient)))


def _is_small(step: NDArray[np.float64], origin_mm: NDArray[np.float64], tolerance: float) -> bool:
    """‖ΔO‖ ≤ tol (1 mm + ‖O‖) and ‖u‖ ≤ tol [rad]."""
    return bool(
        np.linalg.norm(step[:3]) <= tolerance * (1.0 + np.linalg.norm(origin_mm))
        and np.linalg.norm(step[3:]) <= tolerance
    )


def _retraction_step(
    direction: NDArray[np.float64], basis: NDArray[np.float64], step: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Δt = normalise(t + B u) − t without cancellation, shape (3,).

    With s = √(1 + ‖u‖²): Δt = B u / s − t ‖u‖² / (s (1 + s)), exact for ‖t‖ = 1, B ⊥ t.
    """
    squared = float(step @ step)
    root = np.sqrt(1.0 + squared)
    return np.asarray(basis @ step / root - direction * (squared / (root * (1.0 + root))))
