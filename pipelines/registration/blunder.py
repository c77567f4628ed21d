"""A robust check of a station's datum holes: leave-one-out residuals and a calibrated test.

For each hole i the rigid transform is fitted to the other holes (docs/method.md, weights 1/u²),
and the hole's leave-one-out residual r_i = x_i^W − (R_w x_i^CP + T_w) is tested by

    T_i = r_iᵀ C_i⁻¹ r_i,   C_i = v_i I₃ + J_i Σ_(i) J_iᵀ,   J_i = [−[R_w x_i^CP]×, I₃]   (Eq. B1)

v_i = u_i² + u_CP² the hole's variance (tracker u per axis, u_mm, plus the CMM's), Σ_(i) the
covariance of (ω, T) of the fit without hole i (pipelines.registration.uncertainty): the exact
covariance of the leave-one-out residual of the linearised Gaussian model, so T_i ~ χ²₃ for a
good hole. The station is tested by the largest T_i at a family-wise false-alarm rate
FALSE_ALARM (0.5 %): per hole α = 1 − (1 − FALSE_ALARM)^(1/n) (Šidák), the threshold the χ²₃
quantile at 1 − α (16.7 for 5 holes). Without u_mm, v_i is the others' residual variance
s² = Σ‖r‖² / (3(n − 1) − 6) of the fit without hole i (externally studentised: a blunder
cannot inflate it) and T_i / 3 ~ F(3, 3(n − 1) − 6). At least four holes are needed (each
fit keeps three).
"""

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.errors import MicrodispError
from pipelines.geometry.rigid import check_points, fit_rigid
from pipelines.registration.uncertainty import registration_covariance

#: Family-wise false-alarm rate of the station's test (a blunder-free station flagged).
FALSE_ALARM = 0.005
SD_FLOOR_MM = 1e-7  # an exact tracker: residuals are rounding [mm]
MIN_HOLES = 4
UM_PER_MM = 1000.0


@dataclass(frozen=True)
class HoleCheck:
    """The datum-hole check of one station.

    Attributes
    ----------
    hole_ids : tuple of str
    loo_residuals_um : array (n, 3)
        Leave-one-out residual per hole, WCS [µm].
    statistic : array (n,)
        T_i of Eq. B1 [-].
    loo_covariance_um2 : array (n, 3, 3)
        C_i of Eq. B1, the covariance of each leave-one-out residual for a good hole [µm²].
    threshold : float
        The quantile the largest T_i is tested against (module docstring) [-].
    blunder : str or None
        The hole flagged as a blunder, or None.
    """

    hole_ids: tuple[str, ...]
    loo_residuals_um: NDArray[np.float64]
    statistic: NDArray[np.float64]
    loo_covariance_um2: NDArray[np.float64]
    threshold: float
    blunder: str | None

    def message(self) -> str:
        """One sentence for run.json and the report."""
        if self.blunder is None:
            return (
                f"datum holes consistent (largest normalised residual "
                f"{self.statistic.max():.3g} ≤ {self.threshold:.3g})"
            )
        i = self.hole_ids.index(self.blunder)
        norm = float(np.linalg.norm(self.loo_residuals_um[i]))
        return (
            f"datum hole {self.blunder} is a blunder: {norm:.0f} µm from the other holes' fit "
            f"(normalised residual {self.statistic[i]:.3g} > {self.threshold:.3g})"
        )


def hole_threshold(n_holes: int, dof: int | None = None) -> float:
    """The threshold of the largest T_i (module docstring): χ²₃ at 1 − α with known u, else
    3 F(3, dof) at 1 − α; α = 1 − (1 − FALSE_ALARM)^(1/n)."""
    from scipy import special  # here, not at import: scipy.special imports scipy.linalg

    alpha = 1.0 - (1.0 - FALSE_ALARM) ** (1.0 / n_holes)
    if dof is None:
        return float(special.chdtri(3, alpha))  # χ²₃ inverse survival function
    return float(3.0 * special.fdtri(3, dof, 1.0 - alpha))  # F(3, dof) quantile at 1 − α


def check_holes(
    holes_cpcs_mm: ArrayLike,
    holes_wcs_mm: ArrayLike,
    *,
    hole_ids: Sequence[str],
    u_mm: ArrayLike | None = None,
    u_cpcs_mm: float = 0.0,
) -> HoleCheck:
    """Leave-one-out test of every datum hole (module docstring, Eq. B1).

    Raises
    ------
    MicrodispError
        Fewer than MIN_HOLES holes.
    """
    cpcs = check_points(holes_cpcs_mm, "holes_cpcs_mm")
    wcs = check_points(holes_wcs_mm, "holes_wcs_mm")
    n = cpcs.shape[0]
    if n < MIN_HOLES:
        raise MicrodispError(f"the datum-hole check needs at least {MIN_HOLES} holes, got {n}")
    u = None if u_mm is None else np.broadcast_to(np.asarray(u_mm, dtype=np.float64), (n,))
    variances = None if u is None else u**2 + float(u_cpcs_mm) ** 2
    dof = 3 * (n - 1) - 6
    residuals = np.empty((n, 3))
    statistic = np.empty(n)
    covariances = np.empty((n, 3, 3))
    for i in range(n):  # n ≤ 8 holes: one small fit each
        keep = np.arange(n) != i
        weights = None if variances is None else 1.0 / variances[keep]
        transform = fit_rigid(cpcs[keep], wcs[keep], weights=weights)
        residuals[i] = wcs[i] - transform.apply_points(cpcs[i : i + 1])[0]
        if variances is None:  # externally studentised: s² of the others' residuals
            rest = wcs[keep] - transform.apply_points(cpcs[keep])
            s2 = max(float(np.sum(rest**2)) / max(dof, 1), SD_FLOOR_MM**2)
            own, others = s2, np.full(n - 1, s2)
        else:
            own, others = float(variances[i]), variances[keep]
        fit = registration_covariance(cpcs[keep], transform, others)
        point = transform.rotation @ cpcs[i]
        row = np.hstack([-_skew(point), np.eye(3)])
        covariance = own * np.eye(3) + row @ fit @ row.T  # Eq. B1
        statistic[i] = float(residuals[i] @ np.linalg.solve(covariance, residuals[i]))
        covariances[i] = covariance
    threshold = hole_threshold(n) if variances is not None else hole_threshold(n, max(dof, 1))
    worst = int(np.argmax(statistic))
    ids = tuple(str(h) for h in hole_ids)
    return HoleCheck(
        hole_ids=ids,
        loo_residuals_um=residuals * UM_PER_MM,
        statistic=statistic,
        loo_covariance_um2=covariances * UM_PER_MM**2,
        threshold=threshold,
        blunder=ids[worst] if statistic[worst] > threshold else None,
    )


def _skew(v: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
