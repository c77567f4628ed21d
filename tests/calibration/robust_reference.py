"""Method robust by Gauss–Newton over the samples: the path the moment-matrix fit replaced.

Every stage as in pipelines/calibration/robust.py (least squares at the largest order, the
identifiable order, Huber IRLS with the MAD scale, Tukey with the scale fixed, the order by BIC
over the good samples, the final IRLS, the sandwich), but each Gauss–Newton step built from the
(5 + p, n) Jacobian of the samples and every trial of the step halving evaluated over the samples
(f with h at the beam's spot), and IRLS taking one step per reweighting with the IRLS weights
w = ψ(z)/z. It shares with the product only the model's evaluation f (robust._Problem.evaluate),
the losses and the identifiability tests; the tests compare the two fits' results.

Its tolerances are far tighter than the product's (STEP_TOL 1e-12, WEIGHT_TOL 1e-5): one step
per reweighting converges only linearly, and on a small design it stopped 5e-5 µm short of its
fixed point with the product's tolerances, where the Newton steps stop 1e-8 µm short of it.
"""

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pipelines.calibration.constraint import ConstraintSystem, expansion
from pipelines.calibration.irls import Loss, mad_scale_mm, psi, psi_prime, rho, weights
from pipelines.calibration.robust import Geometry, _Problem, _State, identifiable_order
from pipelines.calibration.start import linear_start
from pipelines.geometry.covariance import sandwich_covariance

STEP_TOL = 1e-15  # relative step at which a fit has converged [-]
WEIGHT_TOL = 1e-10  # largest weight change at which IRLS has converged [-]
GN_MAX_ITERATIONS = 1000
IRLS_MAX_ITERATIONS = 20_000


def _small(step: NDArray[np.float64], state: _State) -> bool:
    return bool(
        np.linalg.norm(step[:3]) <= STEP_TOL * (1.0 + np.linalg.norm(state.origin))
        and np.linalg.norm(step[3:]) <= STEP_TOL * (1.0 + np.linalg.norm(state.coefficients))
    )


@dataclass(frozen=True)
class ReferenceFit:
    origin_mm: NDArray[np.float64]
    direction: NDArray[np.float64]
    coefficients: NDArray[np.float64]
    covariance: NDArray[np.float64]  # of (O, t), the characteristic marginalised
    coefficient_covariance: NDArray[np.float64]
    outliers: NDArray[np.bool_]
    order: int
    bic: dict[int, float]


def _jacobian_rows(problem: _Problem, state: _State) -> NDArray[np.float64]:
    """(∂f/∂θ)ᵀ over the samples, (5 + p, n): n_i, δ*_i Bᵀ n_i, (δ_i − δ_c)^k n_i · t."""
    order = state.coefficients.shape[0]
    powers = problem.power_rows[1 : order + 1]
    true_delta = problem.delta + state.coefficients @ powers
    normals = problem.normal_rows
    return np.vstack(
        [normals, (state.basis.T @ normals) * true_delta, powers * (state.direction @ normals)]
    )


def _step(
    f: NDArray[np.float64], rows: NDArray[np.float64], w: NDArray[np.float64]
) -> NDArray[np.float64]:
    weighted = rows * w
    gram = weighted @ rows.T
    norms = np.sqrt(np.diag(gram))
    norms = np.where(norms > 0, norms, 1.0)
    solution = np.linalg.solve(gram / np.outer(norms, norms), -(weighted @ f) / norms)
    return np.asarray(solution / norms)


def _least_squares(problem: _Problem, state: _State, w: NDArray[np.float64]) -> _State:
    f = problem.evaluate(state)
    cost = float(w @ (f * f))
    for _ in range(GN_MAX_ITERATIONS):
        step = _step(f, _jacobian_rows(problem, state), w)
        if _small(step, state):
            return state
        for _ in range(30):
            trial = state.moved(step)
            f_trial = problem.evaluate(trial)
            new_cost = float(w @ (f_trial * f_trial))
            if new_cost <= cost * (1.0 + 1e-12) or new_cost == 0.0:
                break
            step = 0.5 * step
        else:
            return state
        state, f, cost = trial, f_trial, new_cost
        if _small(step, state):
            return state
    return state


def _irls(
    problem: _Problem, state: _State, loss: Loss, scale_mm: float | None
) -> tuple[_State, float]:
    f = problem.evaluate(state)
    s = mad_scale_mm(f) if scale_mm is None else scale_mm
    previous = np.full_like(f, -1.0)
    for _ in range(IRLS_MAX_ITERATIONS):
        if scale_mm is None:
            s = mad_scale_mm(f)
        z = f / s
        w = weights(z, loss)
        objective = float(np.sum(rho(z, loss)))
        step = _step(f, _jacobian_rows(problem, state), w)
        for _ in range(30):
            trial = state.moved(step)
            f_trial = problem.evaluate(trial)
            if float(np.sum(rho(f_trial / s, loss))) <= objective * (1.0 + 1e-12):
                break
            step = 0.5 * step
        else:
            break
        state, f = trial, f_trial
        if _small(step, state) and float(np.max(np.abs(w - previous))) <= WEIGHT_TOL:
            break
        previous = w
    return state, s


def reference_fit(
    normals: NDArray[np.float64],
    offsets_mm: NDArray[np.float64],
    delta_mm: NDArray[np.float64],
    range_mm: tuple[float, float],
    geometry: Geometry | None,
    max_order: int = 3,
) -> ReferenceFit:
    """Method robust (Tukey final loss, outliers beyond Tukey's c) by the samples' Gauss–Newton."""
    inside = (delta_mm >= range_mm[0]) & (delta_mm <= range_mm[1])
    normals, offsets, delta = normals[inside], offsets_mm[inside], delta_mm[inside]
    centre = 0.5 * (range_mm[0] + range_mm[1])
    problem = _Problem(normals, offsets, delta, centre, max_order, geometry, inside)
    everyone = np.ones(delta.shape[0])
    origin0, direction0 = linear_start(ConstraintSystem.build(normals, offsets, delta))
    start = _State(origin0, direction0, np.zeros(0))
    richest = _least_squares(problem, start.truncated(max_order), everyone)
    sigma = mad_scale_mm(problem.evaluate(richest))
    order_limit, _ = identifiable_order(problem, richest, max_order, sigma)
    state = _least_squares(problem, richest.truncated(order_limit), everyone)
    state, scale = _irls(problem, state, "huber", None)
    state, scale = _irls(problem, state, "tukey", scale)
    threshold = 4.685
    good = np.abs(problem.evaluate(state)) <= threshold * scale
    n_good = int(good.sum())
    bic, fits = {}, {}
    for order in range(order_limit + 1):
        fits[order] = _least_squares(problem, state.truncated(order), good.astype(np.float64))
        residual = problem.evaluate(fits[order])[good]
        rss = max(float(residual @ residual), 1e-300)
        bic[order] = n_good * math.log(rss / n_good) + (5 + order) * math.log(n_good)
    order = min(bic, key=lambda q: (bic[q], q))
    state = fits[order]
    state, scale = _irls(problem, state, "tukey", mad_scale_mm(problem.evaluate(state)))
    z = problem.evaluate(state) / scale
    slopes = psi_prime(z, "tukey")
    jacobian = _jacobian_rows(problem, state).T
    try:
        covariance = sandwich_covariance(jacobian, scale * psi(z, "tukey"), slopes)
    except ValueError:
        covariance = sandwich_covariance(jacobian, scale * psi(z, "tukey"), np.maximum(slopes, 0))
    mapping = expansion(state.direction)
    covariance_ot = mapping @ covariance[:5, :5] @ mapping.T
    return ReferenceFit(
        origin_mm=state.origin,
        direction=state.direction,
        coefficients=state.coefficients,
        covariance=0.5 * (covariance_ot + covariance_ot.T),
        coefficient_covariance=covariance[5:, 5:],
        outliers=np.abs(z) > threshold,
        order=order,
        bic=bic,
    )
