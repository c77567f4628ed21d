"""A robust check of a station's datum holes: leave-one-out residuals and a normalised test.

For each hole i the rigid transform is fitted to the other holes (docs/method.md, weights 1/u²),
and the hole's leave-one-out residual r_i = x_i^W − (R_w x_i^CP + T_w) is tested by

    T_i = ‖r_i‖² / (u_i² (1 + 2/(n − 1)))  ~  χ²₃  for a good hole,

u_i the tracker's per-axis standard uncertainty (u_mm) and the factor (1 + 2/(n − 1)) an
allowance for the uncertainty of a fit to n − 1 holes at the hole (translation and rotation
lever, approximate). The hole with the largest T_i is a blunder when T_i exceeds the χ²₃
quantile at 1 − ALPHA (16.27 for ALPHA = 0.001). Without u_mm, u_i is the per-axis standard
deviation of the other holes' residuals in the fit without hole i (3(n − 1) − 6 degrees of
freedom): an externally studentised residual, which a blunder cannot inflate. At least four
holes are needed (each fit keeps three).
"""

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.errors import MicrodispError
from pipelines.geometry.rigid import check_points, fit_rigid

ALPHA = 1e-3
CHI2_3_THRESHOLD = 16.266236196238129  # χ²₃ quantile at 1 − ALPHA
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
        T_i of the module docstring [-].
    threshold : float
        χ²₃ quantile the largest T_i is tested against [-].
    blunder : str or None
        The hole flagged as a blunder, or None.
    """

    hole_ids: tuple[str, ...]
    loo_residuals_um: NDArray[np.float64]
    statistic: NDArray[np.float64]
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


def check_holes(
    holes_cpcs_mm: ArrayLike,
    holes_wcs_mm: ArrayLike,
    *,
    hole_ids: Sequence[str],
    u_mm: ArrayLike | None = None,
) -> HoleCheck:
    """Leave-one-out test of every datum hole (module docstring).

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
    residuals = np.empty((n, 3))
    others_sd = np.empty(n)
    for i in range(n):  # n ≤ 8 holes: one small fit each
        keep = np.arange(n) != i
        weights = None if u is None else 1.0 / u[keep] ** 2
        transform = fit_rigid(cpcs[keep], wcs[keep], weights=weights)
        residuals[i] = wcs[i] - transform.apply_points(cpcs[i : i + 1])[0]
        rest = wcs[keep] - transform.apply_points(cpcs[keep])
        dof = max(3 * (n - 1) - 6, 1)
        others_sd[i] = max(float(np.sqrt(np.sum(rest**2) / dof)), SD_FLOOR_MM)
    norms = np.linalg.norm(residuals, axis=1)
    sd = others_sd if u is None else u  # externally studentised without u
    statistic = norms**2 / (sd**2 * (1.0 + 2.0 / (n - 1)))
    worst = int(np.argmax(statistic))
    ids = tuple(str(h) for h in hole_ids)
    return HoleCheck(
        hole_ids=ids,
        loo_residuals_um=residuals * UM_PER_MM,
        statistic=statistic,
        threshold=CHI2_3_THRESHOLD,
        blunder=ids[worst] if statistic[worst] > CHI2_3_THRESHOLD else None,
    )
