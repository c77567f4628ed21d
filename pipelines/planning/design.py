"""Plan the calibration poses of one sensor: candidates, D-optimal exchange, spread share, order.

Steps (docs/planning.md):

1. Tilts (α, β) on a grid over the tilt cap (γ = 0: about the plane's normal a turn changes
   nothing for a flat plane).
2. Per tilt, the robust reading interval: the nominal readings δ whose reading stays inside
   [range_min + margin, range_max − margin] for every sensor within origin_error_mm and
   direction_error_deg of the nominal (kinematics.reading_bounds_mm, solved by bisection).
   Candidate readings are levels through that interval, ends included.
3. Each (tilt, reading) becomes a pose that rotates about the nominal beam spot
   (kinematics.spot_poses), or, where that breaks the hexapod's travel, one that rotates about
   the pivot and moves the plane along its normal (kinematics.normal_poses); candidates that
   break a limit either way are dropped.
4. A share `spread_fraction` of the poses is spread through the tilt square and the robust
   reading interval (stratified random, seeded), so linearity stays identifiable and lack of
   fit shows; the rest is the exact optimal design on top of it (exchange.py) for the
   criterion of criterion.py: by default L-optimal on the scaled variances across the beam and
   of t, with the information of robust's model (O, t and the characteristic's p coefficients).
5. The distinct poses are ordered for short hexapod moves (order.py); replicated poses follow
   each other.

Pure numpy.
"""

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.calibration.poses import pose_planes
from pipelines.geometry.planes import Plane
from pipelines.planning.criterion import (
    BALANCE_PASSES,
    DesignCriterion,
    balanced,
    criterion_weights,
    scaled_variances,
)
from pipelines.planning.exchange import d_optimal_counts, l_fedorov_exchange, l_optimal_counts
from pipelines.planning.grid import paper_pose_grid
from pipelines.planning.hexapod import strut_margin_mm
from pipelines.planning.information import (
    NoiseModel,
    PredictedPrecision,
    characteristic_columns,
    fisher_information,
    information_rows,
    marginal_information,
    predicted_precision,
    sample_variances_mm2,
)
from pipelines.planning.kinematics import (
    normal_poses,
    reading_bounds_mm,
    readings_mm,
    spot_poses,
)
from pipelines.planning.limits import (
    PlanError,
    PlanLimits,
    check_pose_limits,
    check_readings,
)
from pipelines.planning.order import move_lengths_mm, short_tour

TILT_GRID_POINTS = 9  # per tilt axis, ends included
READING_LEVELS = 7  # candidate readings per tilt, ends included
SPOT_BLEND_STEPS = 20  # λ grid of build_poses
DEFAULT_SPREAD_FRACTION = 0.2


@dataclass(frozen=True)
class SensorNominal:
    """What the planner knows of one sensor before its calibration.

    Attributes
    ----------
    sensor_id : str
    origin_mm : array, shape (3,)
        Nominal O in CPCS [mm].
    direction : array, shape (3,)
        Nominal unit t in CPCS [-].
    plane0 : Plane
        The calibration plane at pose 0 for this station, CPCS.
    range_mm : tuple of float
        (range_min_mm, range_max_mm) of sensors.csv [mm].
    error_ball : tuple of float or None
        (origin_error_mm, direction_error_deg) this sensor's plan must be robust to, when it
        comes from the nominal's own stated uncertainty (k = 3, each part at most what the
        CAD tolerance bounds); None = the request's.
    ball_note : str or None
        Why the ball is smaller than k × the stated uncertainty (plan.json warns), else None.
    """

    sensor_id: str
    origin_mm: NDArray[np.float64]
    direction: NDArray[np.float64]
    plane0: Plane
    range_mm: tuple[float, float]
    error_ball: tuple[float, float] | None = None
    ball_note: str | None = None


@dataclass(frozen=True)
class PlanSettings:
    """How to plan.

    Attributes
    ----------
    n_poses : int
        Poses per calibration run (the tilt cap is in PlanLimits).
    spread_fraction : float
        Share of poses spread through the ranges (0 … 1).
    seed : int
        Seed of the spread share.
    noise : NoiseModel
    tilt_grid_points, reading_levels : int
        Candidate set resolution.
    n_validation_poses, validation_readings_per_pose : int
        Validation design (validation.py).
    criterion : DesignCriterion
        The model and figure the exchange optimises (criterion.py).
    """

    n_poses: int = 2500
    spread_fraction: float = DEFAULT_SPREAD_FRACTION
    seed: int = 0
    noise: NoiseModel = field(default_factory=NoiseModel)
    tilt_grid_points: int = TILT_GRID_POINTS
    reading_levels: int = READING_LEVELS
    n_validation_poses: int = 8
    validation_readings_per_pose: int = 5
    criterion: DesignCriterion = field(default_factory=DesignCriterion)

    def __post_init__(self) -> None:
        if self.n_poses < 12:
            raise PlanError(f"poses must be at least 12 per run, got {self.n_poses}")
        if not 0.0 <= self.spread_fraction <= 1.0:
            raise PlanError(f"spread_fraction must be within [0, 1], got {self.spread_fraction}")
        if self.tilt_grid_points < 3 or self.reading_levels < 2:
            raise PlanError("the candidate grid needs ≥ 3 tilts per axis and ≥ 2 reading levels")


@dataclass(frozen=True)
class SensorPlan:
    """The planned poses of one sensor, in acquisition order, and what they promise.

    Attributes
    ----------
    sensor_id : str
    poses : array, shape (n, 6)
        (α, β, γ [°], l, m, n [mm]) in the dataset's pivot convention.
    expected_delta_mm : array, shape (n,)
        Nominal readings (Eq. 13 with pivot, Eq. 15).
    about_spot : array, shape (n,)
        λ of design.build_poses: 1 where the pose rotates about the nominal beam spot, 0 where
        about the pivot (moving the plane along its normal), between for a blend.
    spread : array of bool, shape (n,)
        True for the poses of the spread share.
    reading_low_mm, reading_high_mm : arrays, shape (n,)
        Reading bounds over the nominal's error ball.
    precision : PredictedPrecision
        Cramér–Rao bound of one run of this plan for the criterion's model (with the
        characteristic marginalised when its order is > 0: what the robust method can reach).
    grid_precision : PredictedPrecision
        The same for the paper's grid at the same number of samples.
    worst_precision : PredictedPrecision
        The worst (largest across-beam SD) over the perturbed nominals (robustness).
    paper_model_precision : PredictedPrecision or None
        The bound of the paper's five degrees of freedom (no characteristic: the weighted and
        unweighted fits on a linear probe); None when the criterion's model is that one.
    move_length_mm : float
        Total hexapod move cost of one run (order.py).
    exchanges : int
        Fedorov swaps made.
    strut_margin_mm : float or None
        The smallest strut margin over the poses (hexapod.py) [mm]; None without a geometry.
    """

    sensor_id: str
    poses: NDArray[np.float64]
    expected_delta_mm: NDArray[np.float64]
    about_spot: NDArray[np.float64]
    spread: NDArray[np.bool_]
    reading_low_mm: NDArray[np.float64]
    reading_high_mm: NDArray[np.float64]
    precision: PredictedPrecision
    grid_precision: PredictedPrecision
    worst_precision: PredictedPrecision
    move_length_mm: float
    exchanges: int
    strut_margin_mm: float | None = None
    paper_model_precision: PredictedPrecision | None = None


def tilt_grid(max_tilt_deg: float, points: int) -> NDArray[np.float64]:
    """(α, β, 0) on a points × points grid over [−A, A]², shape (points², 3) [°]."""
    axis = np.linspace(-max_tilt_deg, max_tilt_deg, points)
    alpha, beta = np.meshgrid(axis, axis, indexing="ij")
    return np.column_stack([alpha.ravel(), beta.ravel(), np.zeros(alpha.size)])


def robust_reading_interval(
    angles_deg: NDArray[np.float64],
    nominal: SensorNominal,
    limits: PlanLimits,
    pivot_mm: ArrayLike,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per tilt, the nominal readings [lo, hi] whose bounds stay inside the window [mm].

    A pose that reads δ for the nominal has N = δ |D_0| in kinematics.reading_bounds_mm's terms
    (sign folded), and its readings over the error ball are (δ |D_0| ± r) / d for d in
    {d_small, d_large}, each linear in δ with a positive slope. So the bounds stay inside
    [w_lo, w_hi] exactly when δ ≥ max_d (w_lo d + r) / |D_0| and δ ≤ min_d (w_hi d − r) / |D_0|
    (closed form; checked against reading_bounds_mm by the tests). NaN where no reading fits.
    """
    normals, _ = pose_planes(nominal.plane0, angles_deg, np.zeros_like(angles_deg), pivot_mm)
    window_low, window_high = limits.window_mm
    along = np.abs(normals @ nominal.direction)  # |D_0|
    angle = np.arccos(np.clip(along, 0.0, 1.0))
    theta = np.radians(limits.direction_error_deg)
    d_small = np.cos(np.minimum(angle + theta, np.pi / 2))
    d_large = np.cos(np.maximum(angle - theta, 0.0))
    r = limits.origin_error_mm
    with np.errstate(divide="ignore", invalid="ignore"):
        low_end = np.maximum(window_low * d_small + r, window_low * d_large + r) / along
        high_end = np.minimum(window_high * d_small - r, window_high * d_large - r) / along
    ok = (high_end >= low_end) & (d_small > 0.0) & np.isfinite(low_end) & np.isfinite(high_end)
    return np.where(ok, low_end, np.nan), np.where(ok, high_end, np.nan)


@dataclass(frozen=True)
class _Candidates:
    poses: NDArray[np.float64]
    targets_mm: NDArray[np.float64]
    about_spot: NDArray[np.float64]


def build_poses(
    angles_deg: NDArray[np.float64],
    targets_mm: NDArray[np.float64],
    nominal: SensorNominal,
    limits: PlanLimits,
    pivot_mm: ArrayLike,
) -> _Candidates:
    """Poses for (tilt, target reading), rotating as close to the nominal spot as travel allows.

    For a fixed rotation the reading is affine in T (Eq. 13, Eq. 15), so every blend
    T_λ = λ T_spot + (1 − λ) T_normal of the spot pose and the pivot-and-normal pose reads the
    same δ; the body point under the beam slides by (1 − λ) times the pivot pose's slide. The
    largest λ on a grid of SPOT_BLEND_STEPS + 1 values within travel is taken; poses that fit at
    no λ are dropped. `about_spot` holds λ (1 = about the spot, 0 = about the pivot).
    """
    spot = spot_poses(
        angles_deg, targets_mm, nominal.plane0, nominal.origin_mm, nominal.direction, pivot_mm
    )
    fallback = normal_poses(
        angles_deg, targets_mm, nominal.plane0, nominal.origin_mm, nominal.direction, pivot_mm
    )
    travel = np.asarray(limits.travel_mm)
    blends = np.linspace(1.0, 0.0, SPOT_BLEND_STEPS + 1)
    # (steps, n, 3) translations for every λ, and whether each fits the travel.
    translations = (
        blends[:, np.newaxis, np.newaxis] * spot[np.newaxis, :, 3:]
        + (1.0 - blends)[:, np.newaxis, np.newaxis] * fallback[np.newaxis, :, 3:]
    )
    fits = np.all(np.abs(translations) <= travel, axis=2)
    if limits.geometry is not None:  # the coupled workspace: struts by inverse kinematics
        steps, n = fits.shape
        every = np.column_stack([np.tile(angles_deg, (steps, 1)), translations.reshape(-1, 3)])
        fits &= (strut_margin_mm(limits.geometry, every, pivot_mm) >= 0.0).reshape(steps, n)
    keep = np.any(fits, axis=0)
    first = np.argmax(fits, axis=0)  # the largest λ that fits
    chosen = translations[first, np.arange(first.size)]
    poses = np.column_stack([angles_deg, chosen])
    return _Candidates(poses[keep], targets_mm[keep], blends[first][keep])


def tilt_cap_deg(limits: PlanLimits) -> float:
    """The largest |α|, |β| allowed: the cap and the hexapod's rotation limits [°]."""
    return min(limits.max_tilt_deg, *limits.tilt_limits_deg[:2])


def candidate_set(
    nominal: SensorNominal, settings: PlanSettings, limits: PlanLimits, pivot_mm: ArrayLike
) -> _Candidates:
    """The candidate poses of the exchange (steps 1–3 of the module docstring)."""
    cap = tilt_cap_deg(limits)
    tilts = tilt_grid(cap, settings.tilt_grid_points)
    low, high = robust_reading_interval(tilts, nominal, limits, pivot_mm)
    fits = np.isfinite(low)
    if not np.any(fits):
        raise PlanError(
            f"sensor {nominal.sensor_id}: no reading fits the window {limits.window_mm} mm "
            f"with the nominal within {limits.origin_error_mm} mm and "
            f"{limits.direction_error_deg}°: widen the range or trust the nominal more"
        )
    tilts, low, high = tilts[fits], low[fits], high[fits]
    fractions = np.linspace(0.0, 1.0, settings.reading_levels)
    targets = (low[:, np.newaxis] + fractions * (high - low)[:, np.newaxis]).ravel()
    angles = np.repeat(tilts, settings.reading_levels, axis=0)
    return build_poses(angles, targets, nominal, limits, pivot_mm)


def spread_share(
    n: int,
    nominal: SensorNominal,
    settings: PlanSettings,
    limits: PlanLimits,
    pivot_mm: ArrayLike,
    rng: np.random.Generator,
) -> _Candidates:
    """n poses spread through the tilt square and the robust reading interval (stratified)."""
    if n == 0:
        return _Candidates(np.empty((0, 6)), np.empty(0), np.empty(0))
    cap = tilt_cap_deg(limits)
    chosen: list[_Candidates] = []
    have = 0
    for _ in range(20):  # redraw the few that break the travel
        want = n - have
        strata = (rng.permutation(want) + rng.uniform(size=want)) / want
        tilts = np.column_stack(
            [
                ((rng.permutation(want) + rng.uniform(size=want)) / want * 2.0 - 1.0) * cap,
                ((rng.permutation(want) + rng.uniform(size=want)) / want * 2.0 - 1.0) * cap,
                np.zeros(want),
            ]
        )
        low, high = robust_reading_interval(tilts, nominal, limits, pivot_mm)
        fits = np.isfinite(low)
        targets = low + strata * (high - low)
        part = build_poses(tilts[fits], targets[fits], nominal, limits, pivot_mm)
        chosen.append(part)
        have += part.poses.shape[0]
        if have >= n:
            break
    poses = np.vstack([c.poses for c in chosen])[:n]
    return _Candidates(
        poses,
        np.concatenate([c.targets_mm for c in chosen])[:n],
        np.concatenate([c.about_spot for c in chosen])[:n],
    )


def model_rows(
    normals: NDArray[np.float64],
    delta_mm: NDArray[np.float64],
    direction: NDArray[np.float64],
    nominal: SensorNominal,
    order: int,
) -> NDArray[np.float64]:
    """Jacobian rows of (O, u, c_1 … c_p), shape (n, 5 + order): information_rows and, for
    order > 0, the characteristic's columns about δ_c = the centre of the sensor's range."""
    rows = information_rows(normals, delta_mm, direction)
    if order == 0:
        return rows
    centre = 0.5 * (nominal.range_mm[0] + nominal.range_mm[1])
    along = normals @ direction
    return np.hstack([rows, characteristic_columns(delta_mm, along, centre, order)])


def _scaled_rows(
    poses: NDArray[np.float64],
    nominal: SensorNominal,
    pivot_mm: ArrayLike,
    noise: NoiseModel,
    order: int = 0,
) -> NDArray[np.float64]:
    normals, offsets = pose_planes(nominal.plane0, poses[:, :3], poses[:, 3:], pivot_mm)
    delta = readings_mm(nominal.origin_mm, nominal.direction, normals, offsets)
    variances = sample_variances_mm2(
        normals, delta, nominal.origin_mm, nominal.direction, pivot_mm, noise
    )
    rows: NDArray[np.float64] = (
        model_rows(normals, delta, nominal.direction, nominal, order)
        / np.sqrt(variances)[:, np.newaxis]
    )
    return rows


def design_precision(
    poses: NDArray[np.float64],
    nominal: SensorNominal,
    pivot_mm: ArrayLike,
    noise: NoiseModel,
    *,
    n_samples: int | None = None,
    origin_mm: ArrayLike | None = None,
    direction: ArrayLike | None = None,
    window_mm: tuple[float, float] | None = None,
    characteristic_order: int = 0,
) -> PredictedPrecision:
    """Cramér–Rao bound of one run of `poses`, scaled to `n_samples` (default: one per pose).

    `origin_mm`/`direction` evaluate the design for another sensor than the nominal (the readings
    move); `window_mm` then drops the samples whose reading would leave the window, as ingest does.
    `characteristic_order` p > 0: the bound of (O, t) with robust's characteristic of order p
    fitted too (marginalised, criterion.py); 0 = the paper's five degrees of freedom.
    """
    origin = nominal.origin_mm if origin_mm is None else np.asarray(origin_mm, dtype=np.float64)
    t = nominal.direction if direction is None else np.asarray(direction, dtype=np.float64)
    normals, offsets = pose_planes(nominal.plane0, poses[:, :3], poses[:, 3:], pivot_mm)
    delta = readings_mm(origin, t, normals, offsets)
    keep = np.ones(delta.shape[0], dtype=bool)
    if window_mm is not None:
        keep = (delta >= window_mm[0]) & (delta <= window_mm[1])
    count = poses.shape[0] if n_samples is None else n_samples
    scale = count / poses.shape[0]
    if characteristic_order == 0:
        information = fisher_information(
            normals[keep], delta[keep], origin, t, pivot_mm=pivot_mm, noise=noise
        )
    else:
        variances = sample_variances_mm2(normals[keep], delta[keep], origin, t, pivot_mm, noise)
        rows = model_rows(normals[keep], delta[keep], t, nominal, characteristic_order)
        information = marginal_information((rows.T / variances) @ rows)
    return predicted_precision(information * scale, t, round(float(keep.sum()) * scale))


def perturbed_nominals(
    origin_mm: NDArray[np.float64],
    direction: NDArray[np.float64],
    origin_error_mm: float,
    direction_error_deg: float,
) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """A few sensors on the edge of the error ball: O ± r along each axis, t tilted θ four ways."""
    from pipelines.calibration.constraint import tangent_basis

    basis = tangent_basis(direction)
    theta = np.radians(direction_error_deg)
    out: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            shift = np.zeros(3)
            shift[axis] = sign * origin_error_mm
            out.append((origin_mm + shift, direction))
    for k in range(4):
        phi = k * np.pi / 2
        tilted = np.cos(theta) * direction + np.sin(theta) * (
            np.cos(phi) * basis[:, 0] + np.sin(phi) * basis[:, 1]
        )
        out.append((origin_mm, tilted / np.linalg.norm(tilted)))
    return out


@dataclass(frozen=True)
class _Design:
    distinct: NDArray[np.float64]
    multiplicity: NDArray[np.int64]
    about_spot: NDArray[np.float64]
    spread: NDArray[np.bool_]
    swaps: int


def _design(
    nominal: SensorNominal, settings: PlanSettings, limits: PlanLimits, pivot: NDArray[np.float64]
) -> _Design:
    """Steps 1–4 of the module docstring: distinct poses and how often each is taken."""
    rng = np.random.default_rng(
        np.random.SeedSequence([settings.seed, _stable_hash(nominal.sensor_id)])
    )
    n_spread = round(settings.spread_fraction * settings.n_poses)
    spread = spread_share(n_spread, nominal, settings, limits, pivot, rng)
    n_spread = spread.poses.shape[0]
    candidates = candidate_set(nominal, settings, limits, pivot)
    criterion = settings.criterion
    order = criterion.characteristic_order
    rows = _scaled_rows(candidates.poses, nominal, pivot, settings.noise, order)
    base = np.zeros((criterion.parameters, criterion.parameters))
    if n_spread:
        spread_rows = _scaled_rows(spread.poses, nominal, pivot, settings.noise, order)
        base = spread_rows.T @ spread_rows
    if criterion.kind == "weakest":
        centre = 0.5 * (nominal.range_mm[0] + nominal.range_mm[1])
        half_width = float(np.max(np.abs(candidates.targets_mm - centre)))
        counts, swaps = _weakest_counts(
            rows, base, settings.n_poses - n_spread, nominal.direction, criterion, half_width
        )
    else:
        counts, swaps = d_optimal_counts(rows, base, settings.n_poses - n_spread)
    support = np.flatnonzero(counts > 0)
    return _Design(
        distinct=np.vstack([candidates.poses[support], spread.poses]),
        multiplicity=np.concatenate([counts[support], np.ones(n_spread, dtype=np.int64)]),
        about_spot=np.concatenate([candidates.about_spot[support], spread.about_spot]),
        spread=np.concatenate([np.zeros(support.size, dtype=bool), np.ones(n_spread, dtype=bool)]),
        swaps=swaps,
    )


def _weakest_counts(
    rows: NDArray[np.float64],
    base: NDArray[np.float64],
    n_units: int,
    direction: NDArray[np.float64],
    criterion: DesignCriterion,
    half_width_mm: float,
) -> tuple[NDArray[np.int64], int]:
    """L-optimal counts, then BALANCE_PASSES exchanges with the blocks reweighed (criterion.py)."""
    balance = (1.0, 1.0)
    counts, swaps = l_optimal_counts(
        rows, base, n_units, criterion_weights(direction, criterion, balance, half_width_mm)
    )
    for _ in range(BALANCE_PASSES):
        covariance = np.linalg.inv(base + (rows.T * counts) @ rows)
        balance = balanced(balance, scaled_variances(covariance, direction, criterion))
        counts, more = l_fedorov_exchange(
            rows, base, counts, criterion_weights(direction, criterion, balance, half_width_mm)
        )
        swaps += more
    return counts, swaps


def plan_sensor(
    nominal: SensorNominal,
    settings: PlanSettings,
    limits: PlanLimits,
    pivot_mm: ArrayLike = (0.0, 0.0, 0.0),
) -> SensorPlan:
    """Plan one sensor's calibration run (module docstring); every limit is checked after."""
    pivot = np.asarray(pivot_mm, dtype=np.float64).reshape(3)
    design = _design(nominal, settings, limits, pivot)
    # Distinct poses in a short tour; replicated poses follow each other.
    tour = short_tour(design.distinct)
    order = np.repeat(tour, design.multiplicity[tour])
    poses = design.distinct[order]

    normals, offsets = pose_planes(nominal.plane0, poses[:, :3], poses[:, 3:], pivot)
    expected = readings_mm(nominal.origin_mm, nominal.direction, normals, offsets)
    low, high = reading_bounds_mm(
        normals,
        offsets,
        nominal.origin_mm,
        nominal.direction,
        limits.origin_error_mm,
        limits.direction_error_deg,
    )
    check_plan_limits(poses, low, high, limits, pivot)

    p_order = settings.criterion.characteristic_order
    precision = design_precision(
        poses, nominal, pivot, settings.noise, characteristic_order=p_order
    )
    grid_precision = design_precision(
        paper_pose_grid(),
        nominal,
        pivot,
        settings.noise,
        n_samples=poses.shape[0],
        characteristic_order=p_order,
    )
    worst = precision
    for origin, direction in perturbed_nominals(
        nominal.origin_mm, nominal.direction, limits.origin_error_mm, limits.direction_error_deg
    ):
        candidate = design_precision(
            poses,
            nominal,
            pivot,
            settings.noise,
            origin_mm=origin,
            direction=direction,
            window_mm=limits.window_mm,
            characteristic_order=p_order,
        )
        if candidate.sd_across_um > worst.sd_across_um:
            worst = candidate
    return SensorPlan(
        sensor_id=nominal.sensor_id,
        poses=poses,
        expected_delta_mm=expected,
        about_spot=design.about_spot[order],
        spread=design.spread[order],
        reading_low_mm=low,
        reading_high_mm=high,
        precision=precision,
        grid_precision=grid_precision,
        worst_precision=worst,
        move_length_mm=float(move_lengths_mm(poses).sum()),
        exchanges=design.swaps,
        strut_margin_mm=None
        if limits.geometry is None
        else float(strut_margin_mm(limits.geometry, poses, pivot).min()),
        paper_model_precision=None
        if p_order == 0
        else design_precision(poses, nominal, pivot, settings.noise),
    )


def precision_at_cap(
    nominal: SensorNominal,
    settings: PlanSettings,
    limits: PlanLimits,
    pivot_mm: ArrayLike,
    max_tilt_deg: float,
) -> PredictedPrecision:
    """Predicted precision of the plan that a tilt cap of `max_tilt_deg` would give (no order)."""
    from dataclasses import replace

    pivot = np.asarray(pivot_mm, dtype=np.float64).reshape(3)
    design = _design(nominal, settings, replace(limits, max_tilt_deg=max_tilt_deg), pivot)
    poses = np.repeat(design.distinct, design.multiplicity, axis=0)
    return design_precision(
        poses,
        nominal,
        pivot,
        settings.noise,
        characteristic_order=settings.criterion.characteristic_order,
    )


def check_plan_limits(
    poses: NDArray[np.float64],
    reading_low_mm: NDArray[np.float64],
    reading_high_mm: NDArray[np.float64],
    limits: PlanLimits,
    pivot_mm: ArrayLike = (0.0, 0.0, 0.0),
) -> None:
    """Every limit of limits.py on a finished plan (raises PlanError naming the first breach)."""
    check_pose_limits(poses, limits, pivot_mm)
    check_readings(reading_low_mm, reading_high_mm, limits)


def _stable_hash(text: str) -> int:
    """A process-independent integer of a sensor id (Python's hash() is salted)."""
    return int.from_bytes(text.encode("utf-8")[:16].ljust(16, b"\0"), "little") % (2**63)
