"""Registration of one station, CPCS → WCS, from datum holes (method.md §5, paper Section 4).

The datum holes of the calibration end effector are known in CPCS; at each sensor's station the
laser tracker measures them in WCS. A rigid transform (R_w, T_w) without scale is fitted by
weighted least squares over the holes, and the calibrated O and t are carried into WCS.
"""

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.geometry.rigid import (
    RigidTransform,
    check_points,
    check_positive,
    fit_rigid,
    readonly_array,
)
from pipelines.geometry.rigid_anisotropic import (
    check_covariances,
    fit_rigid_anisotropic,
    is_isotropic,
    per_axis_covariance,
)
from pipelines.registration.blunder import MIN_HOLES, HoleCheck, check_holes
from pipelines.registration.uncertainty import (
    LayoutCondition,
    check_layout,
    layout_condition,
    registration_covariance,
)

UM_PER_MM = 1000.0


@dataclass(frozen=True)
class Registration:
    """The CPCS → WCS transform of one station and its fit residuals (arrays read-only).

    Attributes
    ----------
    cpcs2wcs : RigidTransform
        x^W = R_w x^CP + T_w [mm].
    hole_ids : tuple of str, length n
        The datum holes used, in the order of the residual rows.
    residuals_um : array, shape (n, 3)
        Measured WCS position minus transformed CPCS position, per hole, WCS components [µm].
    residual_norm_um : array, shape (n,)
        ‖residual‖ per hole [µm].
    rms_um : float
        sqrt(mean(residual_norm_um²)): the RMS of the 3-D residual norms, unweighted, over the
        n holes (no correction for the 6 fitted degrees of freedom) [µm].
    covariance : array, shape (6, 6), or None
        Covariance of the transform's small rotation ω [rad] (R' = exp([ω]×) R) and translation
        T [mm] (pipelines.registration.uncertainty); from the holes' u (plus the CPCS holes' u)
        when given, else from the residual scatter (σ² = Σ‖r‖² / (3n − 6)); None without
        either (3 holes, no u).
    layout : LayoutCondition or None
        How well the hole layout determines the rotation (condition number, weak axis).
    u_source : str
        Where the hole variances came from: "u_mm" (isotropic u per hole), "u_xyz_mm" (per-axis
        u or a covariance per hole), "residuals" or "none".
    hole_check : HoleCheck or None
        The leave-one-out datum-hole test (pipelines.registration.blunder); None with < 4 holes.
    without_blunder : Registration or None
        The registration without the flagged blunder hole (≥ 3 good holes left), which every
        method uses; None when no hole was flagged.
    """

    cpcs2wcs: RigidTransform
    hole_ids: tuple[str, ...]
    residuals_um: NDArray[np.float64]
    residual_norm_um: NDArray[np.float64]
    rms_um: float
    covariance: NDArray[np.float64] | None = None
    layout: LayoutCondition | None = None
    u_source: str = "none"
    hole_check: "HoleCheck | None" = None
    without_blunder: "Registration | None" = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "residuals_um", readonly_array(self.residuals_um))
        object.__setattr__(self, "residual_norm_um", readonly_array(self.residual_norm_um))
        if self.covariance is not None:
            object.__setattr__(self, "covariance", readonly_array(self.covariance))

    @property
    def n_holes(self) -> int:
        """Number of datum holes in the fit."""
        return len(self.hole_ids)


def check_uncertainties(u_mm: ArrayLike, n_holes: int) -> NDArray[np.float64]:
    """Standard uncertainties u per hole, shape (n,) (a scalar is broadcast), positive, finite."""
    u = np.asarray(u_mm, dtype=np.float64)
    if u.ndim == 0:
        u = np.full(n_holes, float(u))
    if u.shape != (n_holes,):
        raise ValueError(f"u_mm must be a number or have shape ({n_holes},), got {u.shape}")
    return check_positive(u, n_holes, "u_mm")


def hole_covariances(
    u_mm: ArrayLike | None, cov_mm2: ArrayLike | None, n_holes: int
) -> NDArray[np.float64] | None:
    """Each tracker hole's covariance, shape (n, 3, 3) [mm²], or None (no u given).

    ``u_mm`` of shape (n,) (or a scalar) is isotropic, u² I; of shape (n, 3) per axis,
    diag(u_x², u_y², u_z²); of shape (n, 3, 3), or ``cov_mm2`` (exclusive with u_mm), a full
    covariance per hole [mm²].
    """
    if u_mm is not None and cov_mm2 is not None:
        raise ValueError("give u_mm or cov_mm2, not both")
    if cov_mm2 is not None:
        return check_covariances(cov_mm2, n_holes)
    if u_mm is None:
        return None
    u = np.asarray(u_mm, dtype=np.float64)
    if u.ndim == 3:  # covariances given as u (pipelines.run.stages.tracker_u_mm)
        return check_covariances(u, n_holes)
    if u.ndim == 2:
        if u.shape != (n_holes, 3):
            raise ValueError(f"per-axis u_mm must have shape ({n_holes}, 3), got {u.shape}")
        check_positive(u.ravel(), 3 * n_holes, "u_mm")
        return per_axis_covariance(u)
    return check_uncertainties(u, n_holes)[:, np.newaxis, np.newaxis] ** 2 * np.eye(3)


def _checked_holes(
    holes_cpcs_mm: ArrayLike, holes_wcs_mm: ArrayLike, hole_ids: Sequence[str]
) -> tuple[NDArray[np.float64], NDArray[np.float64], tuple[str, ...]]:
    """The two hole sets (n, 3) [mm] and their ids, checked: same shape, one unique id each."""
    holes_cpcs = check_points(holes_cpcs_mm, "holes_cpcs_mm")
    holes_wcs = check_points(holes_wcs_mm, "holes_wcs_mm")
    if holes_cpcs.shape != holes_wcs.shape:
        raise ValueError(
            "holes_cpcs_mm and holes_wcs_mm must have the same shape, got "
            f"{holes_cpcs.shape} and {holes_wcs.shape}"
        )
    ids = tuple(str(hole) for hole in hole_ids)
    if len(ids) != holes_cpcs.shape[0]:
        raise ValueError(f"hole_ids must have {holes_cpcs.shape[0]} entries, got {len(ids)}")
    duplicates = sorted({hole for hole in ids if ids.count(hole) > 1})
    if duplicates:
        raise ValueError(f"hole_ids must be unique, got duplicates {duplicates}")
    return holes_cpcs, holes_wcs, ids


def _hole_variances(
    anisotropic_cov: NDArray[np.float64] | None,
    weights: NDArray[np.float64] | None,
    residuals_mm: NDArray[np.float64],
    u_cpcs_mm: float,
) -> tuple[NDArray[np.float64] | None, str]:
    """Each tracker point's variance for the registration's covariance [mm²] and its source:
    the per-axis covariance, the declared u, or the residuals' scatter (3n − 6 degrees of
    freedom); the CMM's u² of the CPCS holes is added to each."""
    n_holes = residuals_mm.shape[0]
    if anisotropic_cov is not None:
        return anisotropic_cov + float(u_cpcs_mm) ** 2 * np.eye(3), "u_xyz_mm"
    if weights is not None:
        return 1.0 / weights + float(u_cpcs_mm) ** 2, "u_mm"
    if 3 * n_holes > 6:
        sigma2 = float(np.sum(residuals_mm**2)) / (3 * n_holes - 6)
        return np.full(n_holes, sigma2 + float(u_cpcs_mm) ** 2), "residuals"
    return None, "none"


def register_station(
    holes_cpcs_mm: ArrayLike,
    holes_wcs_mm: ArrayLike,
    *,
    hole_ids: Sequence[str],
    u_mm: ArrayLike | None = None,
    u_cpcs_mm: float = 0.0,
    cov_mm2: ArrayLike | None = None,
) -> Registration:
    """Fit the CPCS → WCS rigid transform of one station from its datum holes.

    Parameters
    ----------
    holes_cpcs_mm : array, shape (n, 3)
        Datum holes in CPCS, row i is ``hole_ids[i]`` [mm].
    holes_wcs_mm : array, shape (n, 3)
        The same holes measured by the laser tracker in WCS, same row order [mm].
    hole_ids : sequence of str, length n
        Unique hole names, kept for the residual table.
    u_mm : float or array, shape (n,) or (n, 3), optional
        Standard uncertainty of each tracker point [mm]: one per hole (weights 1/u², method.md
        §5), or per axis (u_x, u_y, u_z), which weights each residual component by 1/u_a²
        (generalised least squares, pipelines.geometry.rigid_anisotropic). None weighs all
        holes equally.
    u_cpcs_mm : float
        Standard uncertainty of each CPCS hole coordinate (the CMM) [mm]; adds to u² in the
        registration's covariance (not to the weights).
    cov_mm2 : array, shape (n, 3, 3), optional
        A full covariance of each tracker point [mm²] instead of ``u_mm``.

    Returns
    -------
    Registration

    Raises
    ------
    DegenerateGeometryError
        Fewer than 3 holes, collinear holes, or a layout whose rotational inertia has a
        condition number above ROTATION_CONDITION_REFUSE (nearly collinear holes).
    ValueError
        Mismatched shapes or hole ids, duplicate ids, non-finite coordinates, bad u.
    """
    holes_cpcs, holes_wcs, ids = _checked_holes(holes_cpcs_mm, holes_wcs_mm, hole_ids)
    weights = None
    n_holes = holes_cpcs.shape[0]
    cov = hole_covariances(u_mm, cov_mm2, n_holes)
    anisotropic = cov is not None and not is_isotropic(cov)
    if anisotropic:
        assert cov is not None  # per axis: the isotropic equivalent 3 / tr Σ (layout, blunder)
        weights = 3.0 / np.trace(cov, axis1=1, axis2=2)
    elif cov is not None:
        weights = 1.0 / cov[:, 0, 0]  # w = 1/u² (§5)

    if anisotropic:
        assert cov is not None
        cpcs2wcs = fit_rigid_anisotropic(holes_cpcs, holes_wcs, cov)
    else:
        cpcs2wcs = fit_rigid(holes_cpcs, holes_wcs, weights=weights)
    residuals_mm = holes_wcs - cpcs2wcs.apply_points(holes_cpcs)
    residuals_um = residuals_mm * UM_PER_MM
    norms_um = np.linalg.norm(residuals_um, axis=1)
    variances, source = _hole_variances(
        cov if anisotropic else None, weights, residuals_mm, u_cpcs_mm
    )
    layout = layout_condition(holes_cpcs, np.ones(n_holes) if weights is None else 1.0 / weights)
    check_layout(layout)
    covariance = None
    if variances is not None and (anisotropic or np.all(variances > 0)):  # Σ checked > 0
        covariance = registration_covariance(holes_cpcs, cpcs2wcs, variances)
    check = without = None
    if len(ids) >= MIN_HOLES:
        # the blunder test takes one u per hole: per axis, the RMS of the three
        u = None if weights is None else np.sqrt(1.0 / weights)
        if u_mm is not None and not anisotropic and np.ndim(u_mm) <= 1:
            u = check_uncertainties(u_mm, len(ids))  # as given (bit for bit)
        check = check_holes(holes_cpcs, holes_wcs, hole_ids=ids, u_mm=u, u_cpcs_mm=u_cpcs_mm)
        if check.blunder is not None:  # ≥ 3 good holes remain (MIN_HOLES − 1)
            keep = [i for i, h in enumerate(ids) if h != check.blunder]
            without = register_station(
                holes_cpcs[keep],
                holes_wcs[keep],
                hole_ids=[ids[i] for i in keep],
                u_mm=None if u is None or anisotropic else u[keep],
                cov_mm2=cov[keep] if anisotropic and cov is not None else None,
                u_cpcs_mm=u_cpcs_mm,
            )
            without = replace(without, hole_check=None, without_blunder=None)
    return Registration(
        cpcs2wcs=cpcs2wcs,
        hole_ids=ids,
        residuals_um=residuals_um,
        residual_norm_um=norms_um,
        rms_um=float(np.sqrt(np.mean(norms_um**2))),
        covariance=covariance,
        layout=layout,
        u_source=source,
        hole_check=check,
        without_blunder=without,
    )


def to_wcs(
    origin_cpcs_mm: ArrayLike, direction_cpcs: ArrayLike, registration: Registration
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Carry a sensor's calibrated (O, t) from CPCS into WCS (method.md §5).

    Parameters
    ----------
    origin_cpcs_mm : array, shape (3,)
        Probe base point O^CP [mm].
    direction_cpcs : array, shape (3,)
        Unit displacement vector t^CP [-].
    registration : Registration
        The station's CPCS → WCS registration.

    Returns
    -------
    origin_wcs_mm : array, shape (3,)
        O^W = R_w O^CP + T_w [mm].
    direction_wcs : array, shape (3,)
        t^W = R_w t^CP [-] (a rotation keeps ‖t‖ = 1; no renormalisation).
    """
    origin = np.asarray(origin_cpcs_mm, dtype=np.float64)
    direction = np.asarray(direction_cpcs, dtype=np.float64)
    for name, value in (("origin_cpcs_mm", origin), ("direction_cpcs", direction)):
        if value.shape != (3,) or not np.all(np.isfinite(value)):
            raise ValueError(f"{name} must be 3 finite numbers, got {value.tolist()!r}")
    transform = registration.cpcs2wcs
    return transform.apply_points(origin), transform.apply_directions(direction)


def registration_of(registration: Registration | None, method: str) -> Registration | None:
    """The registration a method's WCS result is carried with: every method leaves out a datum
    hole the leave-one-out test flagged as a blunder (pipelines.registration.blunder), never
    keeping it silently; the sensor's warnings name it. ``method`` is kept for the callers
    that ask per method."""
    del method  # the same for every method
    if registration is not None and registration.without_blunder:
        return registration.without_blunder
    return registration
