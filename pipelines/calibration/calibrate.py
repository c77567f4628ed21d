"""One sensor's calibration: range filter → observability → least squares in closed form →
Levenberg–Marquardt on the dead band (weighted)."""

import math
from dataclasses import replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.calibration.closed_form import sphere_least_squares
from pipelines.calibration.constraint import (
    ConstraintSystem,
    Workspace,
    expansion,
    scaled_spectrum,
)
from pipelines.calibration.observability import MAX_CONDITION, check_system
from pipelines.calibration.result import CalibrationResult, Method
from pipelines.calibration.solver import SolverOutcome, SolverSettings, dead_band, solve
from pipelines.calibration.start import is_global_minimum, linear_start
from pipelines.calibration.weights import histogram_counts, histogram_weights
from pipelines.errors import CalibrationError, ObservabilityError
from pipelines.geometry.covariance import sandwich_from_moments, scaled_inverse
from pipelines.settings import DEFAULT_BINS

MIN_SAMPLES = 6
"""Samples needed after the range filter: 5 DOF plus one degree of freedom for σ²."""
UNIT_TOLERANCE = 1e-6
"""Largest accepted | ‖n_i‖ − 1 | of a plane normal [-]."""


def calibrate(
    normals: ArrayLike,
    offsets_mm: ArrayLike,
    delta_mm: ArrayLike,
    *,
    method: Method = "weighted",
    range_mm: tuple[float, float] = (-math.inf, math.inf),
    bins: int = DEFAULT_BINS,
    epsilon_mm: float | None = None,
    seed: tuple[ArrayLike, ArrayLike] | None = None,
    settings: SolverSettings | None = None,
) -> CalibrationResult:
    """Calibrate O and t of one sensor from the planes of its poses and its readings.

    Parameters
    ----------
    normals : array, shape (n, 3)
        Unit plane normals n_i in CPCS per sample [-] (pose_planes).
    offsets_mm : array, shape (n,)
        Plane offsets d_i [mm].
    delta_mm : array, shape (n,)
        Readings δ_i [mm].
    method : {"weighted", "unweighted"}
        Dead-band weighted fit (Eqs. 18–22) or ordinary least squares (ε = 0).
    range_mm : (float, float)
        Measurable window [range_min_mm, range_max_mm]; samples outside are dropped [mm].
    bins : int
        K of Eq. 18.
    epsilon_mm : float, optional
        ε of Eq. 19 [mm]; None means the RMS of the unweighted residuals of the same samples
        (method.md §4). Ignored by "unweighted".
    seed : (origin_mm (3,), direction (3,)), optional
        Nominal start instead of the linear solution of Eq. 15. Checked, but only the
        iterative fallback of the closed-form least squares uses it (closed_form.py: the
        closed form needs no start, so the result does not depend on the seed).
    settings : SolverSettings, optional
        Stopping rules of the Levenberg–Marquardt iteration of the dead-band fit (and of the
        fallback) (defaults of SolverSettings).

    Returns
    -------
    CalibrationResult

    Raises
    ------
    CalibrationError
        Too few samples inside the range, or the optimiser did not converge (with its reason).
    ObservabilityError
        The poses cannot determine O and t (what is missing is in the message).
    """
    settings = SolverSettings() if settings is None else settings
    if method not in ("weighted", "unweighted"):
        raise ValueError(f"method must be 'weighted' or 'unweighted', got {method!r}")
    normal_array, offsets, delta = _check_samples(normals, offsets_mm, delta_mm, unit=False)
    low_mm, high_mm = _check_options(range_mm, epsilon_mm)
    n_given = delta.size
    if low_mm == -math.inf and high_mm == math.inf:  # no window: every (finite) sample is inside
        n_used = n_given
    else:
        inside = (delta >= low_mm) & (delta <= high_mm)  # the paper's filter module, §4.4
        n_used = int(np.count_nonzero(inside))
    if n_used < MIN_SAMPLES:
        raise CalibrationError(
            f"{n_used} of {n_given} samples inside the range [{low_mm:g}, {high_mm:g}] mm: "
            f"at least {MIN_SAMPLES} are needed"
        )
    if n_used < n_given:
        _check_unit(np.einsum("ij,ij->i", normal_array, normal_array))  # every given sample
        normal_array, offsets, delta = normal_array[inside], offsets[inside], delta[inside]
    system = ConstraintSystem.build(normal_array, offsets, delta)
    if n_used == n_given:  # ‖n_i‖² from the cached products n_x², n_y², n_z² (no extra pass)
        _check_unit(system.squared_norms())
    check_system(system)
    unweighted = _least_squares(system, None if seed is None else _check_seed(seed), settings)
    band: NDArray[np.float64] | None = None
    if method == "unweighted":  # no per-sample weights: only the histogram's counts
        outcome, epsilon, weights = unweighted, 0.0, np.ones(n_used)  # also W = 1 (_result)
        edges, counts = histogram_counts(delta, bins)
    else:
        histogram = histogram_weights(delta, bins)
        edges, counts, weights = histogram.edges_mm, histogram.counts, histogram.weights
        if epsilon_mm is None:
            # f evaluated afresh (not the closed form's f + Δf): ε, and through it the band and
            # the dead-band optimum, stay bit-identical to the evaluation they were defined on.
            residuals = system.residuals_mm(unweighted.origin_mm, unweighted.direction)
            epsilon = float(np.sqrt(np.mean(residuals**2)))
        else:
            epsilon = epsilon_mm
        if epsilon == 0.0:  # Eq. 19 with ε = 0 is ordinary least squares
            outcome = unweighted
        else:
            band = weights * epsilon  # b_i = λ_i ε, Eq. 19
            outcome = _finished(
                solve(system, unweighted.origin_mm, unweighted.direction, band, settings)
            )
    return _result(
        system,
        outcome,
        method,
        epsilon,
        weights,
        edges,
        counts,
        n_samples=n_given,
        band_mm=band,
    )


def _check_options(range_mm: tuple[float, float], epsilon_mm: float | None) -> tuple[float, float]:
    """The window (min ≤ max) [mm] and ε (finite, ≥ 0, or None) of one fit."""
    low_mm, high_mm = float(range_mm[0]), float(range_mm[1])
    if not low_mm <= high_mm:
        raise ValueError(f"range_mm must be (min, max) with min ≤ max, got {range_mm!r}")
    if epsilon_mm is not None and not (math.isfinite(epsilon_mm) and epsilon_mm >= 0.0):
        raise ValueError(f"epsilon_mm must be a finite number ≥ 0 or None, got {epsilon_mm!r}")
    return low_mm, high_mm


def _check_samples(
    normals: ArrayLike, offsets_mm: ArrayLike, delta_mm: ArrayLike, *, unit: bool = True
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Shapes and finiteness of the samples (one reduction per array), and with ``unit`` the
    unit normals (:func:`_check_unit`; calibrate checks them from its cached products)."""
    normal_array = np.asarray(normals, dtype=np.float64)
    offsets = np.asarray(offsets_mm, dtype=np.float64)
    delta = np.asarray(delta_mm, dtype=np.float64)
    if normal_array.ndim != 2 or normal_array.shape[1] != 3:
        raise ValueError(f"normals must have shape (n, 3), got {normal_array.shape}")
    n = normal_array.shape[0]
    for name, values in (("offsets_mm", offsets), ("delta_mm", delta)):
        if values.shape != (n,):
            raise ValueError(f"{name} must have shape ({n},), got {values.shape}")
    for name, values in (("normals", normal_array), ("offsets_mm", offsets), ("delta_mm", delta)):
        if math.isfinite(float(np.sum(values))):  # one reduction; a NaN or ±inf propagates
            continue
        bad = int(np.count_nonzero(~np.isfinite(values).reshape(n, -1).all(axis=1)))
        if bad:
            raise ValueError(f"{name} has {bad} samples with NaN or infinite values")
    if unit:
        _check_unit(np.einsum("ij,ij->i", normal_array, normal_array))
    return normal_array, offsets, delta


def _check_unit(squared: NDArray[np.float64]) -> None:
    """‖n_i‖², shape (n,): every normal a unit vector within UNIT_TOLERANCE."""
    worst = (  # max |‖n‖ − 1| from the extremes of ‖n‖² (the square root is monotonic)
        max(math.sqrt(float(squared.max())) - 1.0, 1.0 - math.sqrt(float(squared.min())))
        if squared.size
        else 0.0
    )
    if worst > UNIT_TOLERANCE:
        raise ValueError(f"normals must be unit vectors: | ‖n‖ − 1 | reaches {worst:.3g}")


def _check_seed(
    seed: tuple[ArrayLike, ArrayLike],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    origin = np.asarray(seed[0], dtype=np.float64)
    direction = np.asarray(seed[1], dtype=np.float64)
    if origin.shape != (3,) or direction.shape != (3,):
        raise ValueError(
            f"seed must be (origin_mm (3,), direction (3,)), got shapes {origin.shape}, "
            f"{direction.shape}"
        )
    norm = float(np.linalg.norm(direction))
    if not (np.all(np.isfinite(origin)) and math.isfinite(norm) and norm > 0.0):
        raise ValueError(f"seed must be finite with a non-zero direction, got {seed!r}")
    return origin, direction / norm


def _least_squares(
    system: ConstraintSystem,
    seed: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
    settings: SolverSettings,
) -> SolverOutcome:
    """The global least-squares optimum of Eq. 15 on ‖t‖ = 1 (ε = 0).

    From the moment matrix in closed form (closed_form.py: O eliminated, the secular equation
    for ‖t‖ = 1, one Newton step on the residuals), which needs no start; the seed is then not
    used. Only in the hard case of that equation (exactly degenerate data) Levenberg–Marquardt
    runs, from the seed if one is given, checked to be the global optimum and restarted from
    the linear solution of Eq. 15 when the seed led to the other local minimum.
    """
    closed = sphere_least_squares(system)
    if closed is not None:
        return SolverOutcome(
            closed.origin_mm,
            closed.direction,
            closed.cost_mm2,
            closed.steps,
            True,
            "least squares in closed form from the moment matrix (secular equation for "
            f"‖t‖ = 1, {closed.steps} Newton steps)",
        )
    work = Workspace(system.n_samples)
    origin0, direction0 = linear_start(system) if seed is None else seed
    unweighted = _global(
        system, _finished(solve(system, origin0, direction0, None, settings, work))
    )
    if unweighted is None and seed is not None:  # the seed led to a local minimum: restart
        restarted = _global(
            system, _finished(solve(system, *linear_start(system), None, settings, work))
        )
        if restarted is not None:
            unweighted = replace(
                restarted,
                message=restarted.message + "; the seed led to a "
                "local minimum, restarted from the linear solution of Eq. 15",
            )
    if unweighted is None:
        raise CalibrationError(
            "optimizer exited unsuccessfully: it stopped at a local minimum of Σ f², not the "
            "global least-squares solution (multiplier of ‖t‖ = 1 above λ_min)"
        )
    return unweighted


def _global(system: ConstraintSystem, outcome: SolverOutcome) -> SolverOutcome | None:
    """The outcome if it is the global least-squares optimum (is_global_minimum), else None."""
    residuals = system.residuals_mm(outcome.origin_mm, outcome.direction)
    return (
        outcome
        if is_global_minimum(system, outcome.origin_mm, outcome.direction, residuals)
        else None
    )


def _finished(outcome: SolverOutcome) -> SolverOutcome:
    if not outcome.converged:
        raise CalibrationError(f"optimizer exited unsuccessfully: {outcome.message}")
    return outcome


def _result(
    system: ConstraintSystem,
    outcome: SolverOutcome,
    method: Method,
    epsilon_mm: float,
    weights: NDArray[np.float64],
    edges_mm: NDArray[np.float64],
    counts: NDArray[np.int64],
    *,
    n_samples: int,
    band_mm: NDArray[np.float64] | None = None,
) -> CalibrationResult:
    # f evaluated afresh at the solution (f + Δf from the last step differs in the last bits,
    # which the residual-structure terms of the budget and the dead band's active set see).
    residuals_mm = system.residuals_mm(outcome.origin_mm, outcome.direction)
    jacobian_map = expansion(outcome.direction)
    hessian = jacobian_map.T @ system.moment_matrix() @ jacobian_map  # JᵀJ of f, 5 × 5
    rank, condition = scaled_spectrum(hessian)
    if rank < 5 or condition > MAX_CONDITION:
        raise ObservabilityError(
            f"the 5-DOF Jacobian at the solution has rank {rank} of 5, condition number "
            f"{condition:.3g} (columns scaled to unit norm; limit {MAX_CONDITION:.0e})"
        )
    weights = np.asarray(weights, dtype=np.float64)  # the caller's own array: not copied
    covariance, effective, multiplier = _type_a_covariance(
        system,
        residuals_mm,
        jacobian_map,
        hessian,
        band_mm,
        outcome.direction,
        weights if method == "unweighted" else None,
    )
    covariance = jacobian_map @ covariance @ jacobian_map.T  # (O, t), 6 × 6
    covariance = 0.5 * (covariance + covariance.T)  # exactly symmetric
    residuals_um = residuals_mm * 1e3
    sum_squares_um2 = float(residuals_um @ residuals_um)
    return CalibrationResult(
        method=method,
        origin_mm=outcome.origin_mm.copy(),
        direction=outcome.direction.copy(),
        epsilon_mm=float(epsilon_mm),
        delta_mm=system.delta_mm.copy(),
        weights=weights,
        bin_edges_mm=edges_mm,
        bin_counts=counts,
        residuals_um=residuals_um,
        residual_rms_um=math.sqrt(sum_squares_um2 / residuals_um.size),
        n_samples=n_samples,
        n_filtered=n_samples - system.n_samples,
        iterations=outcome.iterations,
        converged=outcome.converged,
        message=outcome.message,
        jacobian_rank=rank,
        condition_number=condition,
        covariance=covariance,
        effective_weights=effective,
        multiplier_mm2=multiplier,
    )


def _type_a_covariance(
    system: ConstraintSystem,
    residuals_mm: NDArray[np.float64],
    jacobian_map: NDArray[np.float64],
    hessian: NDArray[np.float64],
    band_mm: NDArray[np.float64] | None,
    direction: NDArray[np.float64],
    ones: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """Type A covariance of (O, u), 5 × 5, the effective weights W = ψ′(f_i) and μ.

    Least squares (no band): σ² (JᵀJ)⁻¹, σ² = Σ f² / (n − 5). Dead band (Eq. 19): the sandwich
    n/(n − 5) A⁻¹ B A⁻¹ with A = Jᵀ diag(ψ′) J, B = Jᵀ diag(ψ²) J, ψ the signed dead-band
    residual, ψ′ its active mask (pipelines.geometry.covariance); with fewer than 5 independent
    active samples (A singular) the least-squares formula is kept. A and B are moment matrices
    (no (n, 5) Jacobian is stored).

    Both use the expected information (no curvature term): the realised multiplier
    μ = Σ ψ_i δ_i n_i · t of ‖t‖ = 1 is itself random about zero, and over repeated runs the
    covariance without it is the one that covers. μ is returned for the Type B sensitivities,
    which are exact local derivatives for this data set (A − μ I_u; pipelines.uncertainty.budget).
    ``ones``, when given, is an all-ones (n,) array to return as W (not another allocation).
    """
    n = system.n_samples
    if band_mm is not None:
        psi, mask = dead_band(residuals_mm, band_mm)
        active = np.ones(n) if mask is None else mask
        multiplier = float(system.moment_vector(psi)[3:] @ direction)
        bread = jacobian_map.T @ system.moment_matrix(active) @ jacobian_map
        meat = jacobian_map.T @ system.moment_matrix(psi * psi) @ jacobian_map
        try:
            return sandwich_from_moments(bread, meat, n), active, multiplier
        except ValueError:
            pass
    multiplier = float(system.moment_vector(residuals_mm)[3:] @ direction)
    variance_mm2 = float(residuals_mm @ residuals_mm) / (n - 5)  # σ²
    return variance_mm2 * scaled_inverse(hessian), np.ones(n) if ones is None else ones, multiplier
