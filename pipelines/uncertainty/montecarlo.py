"""Monte Carlo validation of the linearised uncertainty (JCGM 101 §7–8).

Each trial re-simulates one calibration run from its fitted model and the stated input
uncertainties, and refits it with the same method:

- the actual pose of every logged pose drawn about the logged one (hexapod u, per pose, shared by
  the pose's samples);
- the pose-0 plane tilted about the calibration spot and shifted along its normal (CMM u);
- the hexapod pivot drawn about the logged one (its u per axis): the actual planes turn about it;
- the readings computed exactly from the fitted (O, t) on the actual planes, plus a reading error:
  the fit's own residuals with random signs (a wild bootstrap: the distribution Type A is
  estimated from), the linearity shapes P_0 … P_3 each drawn uniform in ±a, the plane form's
  modes each uniform within its bound (the rectangular Type B inputs, the same
  :func:`pipelines.uncertainty.budget.systematics` the linear budget propagates), and the
  residual structure's fitted shapes with a random sign and their standard error;
- when registered, the tracker's hole positions drawn about R s + T (their u_mm) and the CPCS
  holes about s (cmm_point_um), and the registration refitted.

The trials' SD of every component of O (and the RMS angle of t about its mean) is compared with
the linearised u; the JCGM 101 §8 check compares the GUM interval y ± 1.96 u with the MC
shortest-symmetric (2.5 %, 97.5 %) interval: d_low = |y − U − y_low|, d_high = |y + U − y_high|,
validated when both ≤ δ, δ = ½ · 10^l with u written to n_dig = 1 significant digit as c · 10^l
(with a few hundred trials the MC end points are not stable to 2 digits: JCGM 101 7.9 asks for
about 10⁴ · (1 − p)⁻¹ trials for that).
"""

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pipelines.calibration import calibrate, pose_planes, tangent_basis
from pipelines.calibration.result import CalibrationResult
from pipelines.errors import CalibrationError
from pipelines.geometry.planes import Plane
from pipelines.geometry.rigid import fit_rigid
from pipelines.registration.station import Registration
from pipelines.simulation.forward import exact_readings_mm
from pipelines.uncertainty.budget import (
    READING_SHAPE_ORDER,
    STRUCTURE_SHAPE_ORDER,
    RunGeometry,
    TypeBInputs,
    reading_shapes,
    shape_bounds,
    systematics,
)

Array = NDArray[np.float64]
#: Refits one trial's samples: (normals (n, 3), offsets (n,) [mm], readings (n,) [mm]) → result.
Refit = Callable[[Array, Array, Array], CalibrationResult]
COVERAGE_95 = 1.96
#: Share of trials whose refit may fail (it stops at a local minimum: on the paper's grid a
#: draw of the systematics at their bounds can leave Σ f² two minima) and be drawn again.
MAX_FAILED_SHARE = 0.2
SIGNIFICANT_DIGITS = 1


@dataclass(frozen=True)
class HoleModel:
    """A station's registration to re-simulate: holes in CPCS, its transform and the u."""

    registration: Registration
    holes_cpcs_mm: Array
    u_tracker_mm: Array
    u_cpcs_mm: float


@dataclass(frozen=True)
class Agreement:
    """One component: linearised u against the Monte Carlo SD, and the JCGM 101 §8 check."""

    u_linear: float
    u_mc: float
    d_low: float
    d_high: float
    delta: float

    @property
    def ratio(self) -> float:
        """u_mc / u_linear."""
        return self.u_mc / self.u_linear if self.u_linear > 0 else math.nan

    @property
    def agrees(self) -> bool:
        """JCGM 101 §8: both end-point differences within the numerical tolerance δ."""
        return self.d_low <= self.delta and self.d_high <= self.delta


def numerical_tolerance(u: float, digits: int = SIGNIFICANT_DIGITS) -> float:
    """δ = ½ · 10^l for u written with `digits` significant digits as c · 10^l (JCGM 101 7.9.2)."""
    if not (math.isfinite(u) and u > 0):
        return math.nan
    exponent = math.floor(math.log10(u)) - (digits - 1)
    return 0.5 * 10.0**exponent


def agreement(estimate: float, u_linear: float, samples: Array) -> Agreement:
    """Compare y ± 1.96 u with the MC 95 % probabilistically symmetric interval of samples."""
    low, high = np.quantile(samples, [0.025, 0.975])
    expanded = COVERAGE_95 * u_linear
    return Agreement(
        u_linear=u_linear,
        u_mc=float(np.std(samples, ddof=1)),
        d_low=abs(estimate - expanded - float(low)),
        d_high=abs(estimate + expanded - float(high)),
        delta=numerical_tolerance(u_linear),
    )


def simulate_trials(
    result: CalibrationResult,
    geometry: RunGeometry,
    inputs: TypeBInputs,
    trials: int,
    rng: np.random.Generator,
    holes: HoleModel | None = None,
    advance: Callable[[], None] | None = None,
    refit: Refit | None = None,
) -> tuple[Array, Array | None]:
    """Refitted (O, t) of each trial, shape (trials, 6), in CPCS and (when holes) WCS.

    ``refit(normals, offsets_mm, delta_mm)`` refits one trial's samples; default the paper's
    method of ``result`` (:func:`pipelines.calibration.calibrate` with its ε). Method robust
    passes its own (its characteristic, loss and surface need the run's poses)."""
    angles = np.asarray(geometry.angles_deg)
    moves = np.asarray(geometry.translations_mm)
    pivot = np.asarray(geometry.pivot_mm)
    plane = geometry.plane0
    logged_normals, logged_offsets = pose_planes(plane, angles, moves, pivot)
    n = angles.shape[0]
    rows = np.hstack([angles, moves])
    _, pose_index = np.unique(rows, axis=0, return_inverse=True)
    pose_index = pose_index.reshape(-1)
    n_poses = int(pose_index.max()) + 1
    residuals_mm = np.asarray(result.residuals_um) * 1e-3
    origin, direction = np.asarray(result.origin_mm), np.asarray(result.direction)
    spot = origin + float(np.median(result.delta_mm)) * direction
    spot = spot - plane.signed_distance_mm(spot[np.newaxis])[0] * plane.normal
    basis = tangent_basis(plane.normal)
    tilt_root, offset_sd, about = _plane_draw(geometry, inputs, spot)
    found = systematics(result, geometry, inputs)
    structure = list(found.structure_orders)
    method = result.method
    epsilon = result.epsilon_mm if method == "weighted" else None
    cpcs = np.empty((trials, 6))
    wcs = np.empty((trials, 6)) if holes is not None else None
    trial = 0
    failed = 0
    while trial < trials:  # trials, not samples: each refit is vectorised
        actual_angles = (
            angles
            + np.degrees(rng.normal(0.0, inputs.hexapod_rotation_urad * 1e-6, (n_poses, 3)))[
                pose_index
            ]
        )
        actual_moves = (
            moves + rng.normal(0.0, inputs.hexapod_translation_um * 1e-3, (n_poses, 3))[pose_index]
        )
        tilt = tilt_root @ rng.normal(0.0, 1.0, 2)
        normal = plane.normal + basis @ tilt
        normal /= np.linalg.norm(normal)
        shift = rng.normal(0.0, offset_sd)
        true_plane = Plane(normal=normal, offset_mm=float(-normal @ (about + shift * plane.normal)))
        actual_pivot = pivot + rng.normal(0.0, 1.0, 3) * found.pivot_sd_mm
        true_normals, true_offsets = pose_planes(
            true_plane, actual_angles, actual_moves, actual_pivot
        )
        delta = exact_readings_mm(origin, direction, true_normals, true_offsets)
        along = true_normals @ direction
        shapes = rng.uniform(-1.0, 1.0, READING_SHAPE_ORDER + 1) * shape_bounds()
        shapes = shapes * found.linearity_mm
        reading = reading_shapes(delta, found.window_mm) @ shapes
        if structure:
            error = reading_shapes(delta, found.structure_span_mm, STRUCTURE_SHAPE_ORDER)
            signs = rng.choice((-1.0, 1.0), len(structure))
            size = np.abs(found.structure_mm) + rng.normal(0.0, 1.0, len(structure)) * (
                found.structure_sd_mm
            )
            reading = reading + error[:, structure] @ (signs * size)
        modes = found.form_modes_mm
        form = modes @ rng.uniform(-1.0, 1.0, modes.shape[1])
        delta = delta + reading + form / along
        # Reading noise: a wild bootstrap of the fit's own residuals (Rademacher signs), the
        # distribution the Type A estimate (least squares or sandwich) is computed from.
        delta = delta + residuals_mm * rng.choice((-1.0, 1.0), n) / along
        try:
            if refit is None:
                fitted = calibrate(
                    logged_normals, logged_offsets, delta, method=method, epsilon_mm=epsilon
                )
            else:
                fitted = refit(logged_normals, logged_offsets, delta)
        except CalibrationError:
            # A draw whose refit stops at a local minimum is drawn again (at most
            # MAX_FAILED_SHARE of the trials: beyond that the run's u is not Gaussian).
            failed += 1
            if failed > MAX_FAILED_SHARE * trials + 2:
                raise
            continue
        cpcs[trial] = np.hstack([fitted.origin_mm, fitted.direction])
        if holes is not None and wcs is not None:
            wcs[trial] = _wcs_trial(holes, fitted, rng)
        if advance is not None:
            advance()
        trial += 1
    return cpcs, wcs


def _plane_draw(
    geometry: RunGeometry, inputs: TypeBInputs, spot: Array
) -> tuple[Array, float, Array]:
    """How a trial draws the plane: the Cholesky root of its tilts' covariance [rad], its offset
    SD [mm] and the point on the plane the tilts turn about [mm]. From its CMM points when the
    geometry carries them (about their centroid), else the declared u per tilt axis and along
    the normal (at the spot)."""
    plane = geometry.plane0
    tilt_root = np.eye(2) * inputs.plane_normal_urad * 1e-6
    offset_sd, about = inputs.plane_offset_um * 1e-3, spot
    if geometry.plane_tilt_covariance_rad2 is not None:
        tilt_root = np.linalg.cholesky(np.asarray(geometry.plane_tilt_covariance_rad2))
    if geometry.plane_offset_sd_mm is not None:
        offset_sd = geometry.plane_offset_sd_mm
    if geometry.plane_reference_mm is not None:
        about = np.asarray(geometry.plane_reference_mm, dtype=np.float64)
        about = about - plane.signed_distance_mm(about[np.newaxis])[0] * plane.normal
    return tilt_root, float(offset_sd), about


def _wcs_trial(holes: HoleModel, fitted: CalibrationResult, rng: np.random.Generator) -> Array:
    """One trial's (O, t) in WCS: the datum holes drawn in CPCS (CMM) and WCS (tracker) about
    the run's registration, the station registered again, the trial's fit carried through it."""
    truth = holes.registration.cpcs2wcs
    source = holes.holes_cpcs_mm + rng.normal(0.0, holes.u_cpcs_mm, holes.holes_cpcs_mm.shape)
    target = (
        truth.apply_points(holes.holes_cpcs_mm)
        + rng.normal(0.0, 1.0, holes.holes_cpcs_mm.shape) * holes.u_tracker_mm[:, np.newaxis]
    )
    transform = fit_rigid(source, target, weights=1.0 / holes.u_tracker_mm**2)
    return np.hstack(
        [transform.apply_points(fitted.origin_mm), transform.apply_directions(fitted.direction)]
    )


def compare(estimate: Array, covariance: Array, samples: Array) -> dict[str, Agreement]:
    """Per component (o_x, o_y, o_z in µm; t as the RMS angle in degrees) the agreement."""
    out: dict[str, Agreement] = {}
    for index, name in enumerate(("o_x", "o_y", "o_z")):
        out[name] = agreement(
            float(estimate[index]) * 1e3,
            math.sqrt(max(float(covariance[index, index]), 0.0)) * 1e3,
            samples[:, index] * 1e3,
        )
    mean_t = samples[:, 3:].mean(axis=0)
    mean_t /= np.linalg.norm(mean_t)
    basis = tangent_basis(mean_t)
    tangent = samples[:, 3:] @ basis  # small-angle components about the mean [rad]
    rms_deg = math.degrees(math.sqrt(float(np.mean(np.sum((tangent - tangent.mean(0)) ** 2, 1)))))
    u_t_deg = math.degrees(math.sqrt(max(float(np.trace(covariance[3:, 3:])), 0.0)))
    # t has no symmetric interval on the line: compare the SDs (d = |u_mc − u_linear|).
    difference = abs(u_t_deg - rms_deg)
    out["t"] = Agreement(
        u_linear=u_t_deg,
        u_mc=rms_deg,
        d_low=difference,
        d_high=difference,
        delta=numerical_tolerance(u_t_deg),
    )
    return out
