"""Error budget for absolute positions in the WCS (method.md §7, the paper's Section 5.3).

The paper combines the 3-D monitoring error (±15 µm) with the WCS error of the laser tracker
(±57 µm over the 7 m working range, MPE 15 µm + 6 µm/m) by a linear sum: ±72 µm against the
±76 µm requirement for assembly tooling inspection. The root-sum-square is shown beside it, as the
combination a GUM-minded reader expects for independent contributions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pipelines.settings import (
    DEFAULT_TOLERANCE_UM,
    DEFAULT_TRACKER_MPE_UM,
    DEFAULT_WORKING_RANGE_M,
)


@dataclass(frozen=True)
class ErrorBudget:
    """The combined error of absolute positions in the WCS, against a tolerance.

    Attributes
    ----------
    monitoring_um : float
        Worst |accuracy error| of the weighted method over the sensors [µm].
    tracker_um : float or None
        WCS error of the laser tracker, ``mpe_constant_um + mpe_per_m_um * working_range_m``
        [µm]; None when the results stay in CPCS (no tracker term applies).
    mpe_constant_um, mpe_per_m_um : float
        The tracker's MPE terms [µm], [µm/m].
    working_range_m : float
        The working range the tracker covers [m].
    linear_um : float
        Linear sum of the terms (the paper's convention) [µm].
    rss_um : float
        Root-sum-square of the terms [µm].
    tolerance_um : float
        The requirement, ± [µm].
    """

    monitoring_um: float
    tracker_um: float | None
    mpe_constant_um: float
    mpe_per_m_um: float
    working_range_m: float
    linear_um: float
    rss_um: float
    tolerance_um: float

    @property
    def linear_passes(self) -> bool:
        """True when the linear sum is within the tolerance."""
        return self.linear_um <= self.tolerance_um

    @property
    def rss_passes(self) -> bool:
        """True when the root-sum-square is within the tolerance."""
        return self.rss_um <= self.tolerance_um


def tracker_error_um(mpe_um: tuple[float, float], working_range_m: float) -> float:
    """Laser-tracker WCS error over a working range: ``a + b × L``.

    Parameters
    ----------
    mpe_um : (float, float)
        Constant term [µm] and length-proportional term [µm/m] of the MPE.
    working_range_m : float
        Working range L [m].

    Returns
    -------
    float
        The error [µm]; 15 + 6 × 7 = 57 µm for the paper's set-up.
    """
    constant_um, per_m_um = mpe_um
    return constant_um + per_m_um * working_range_m


def error_budget(
    monitoring_um: float,
    *,
    tolerance_um: float = DEFAULT_TOLERANCE_UM,
    tracker_mpe_um: tuple[float, float] = DEFAULT_TRACKER_MPE_UM,
    working_range_m: float = DEFAULT_WORKING_RANGE_M,
    include_tracker: bool = True,
) -> ErrorBudget:
    """Combine the monitoring error with the tracker's WCS error.

    Parameters
    ----------
    monitoring_um : float
        Worst |accuracy error| of the weighted method [µm], ≥ 0.
    tolerance_um : float
        The requirement, ± [µm], > 0.
    tracker_mpe_um : (float, float)
        Tracker MPE: constant [µm] and per metre [µm/m].
    working_range_m : float
        Working range [m], ≥ 0.
    include_tracker : bool
        False when results stay in CPCS: the budget is then the monitoring error alone.

    Returns
    -------
    ErrorBudget
        The terms, their linear sum and root-sum-square.

    Raises
    ------
    ValueError
        For a negative or non-finite error, range or a non-positive tolerance, quoting it.
    """
    for name, value in (("monitoring_um", monitoring_um), ("working_range_m", working_range_m)):
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    if not math.isfinite(tolerance_um) or tolerance_um <= 0:
        raise ValueError(f"tolerance_um must be finite and > 0, got {tolerance_um!r}")
    tracker_um = tracker_error_um(tracker_mpe_um, working_range_m) if include_tracker else None
    terms = [monitoring_um] + ([tracker_um] if tracker_um is not None else [])
    return ErrorBudget(
        monitoring_um=monitoring_um,
        tracker_um=tracker_um,
        mpe_constant_um=tracker_mpe_um[0],
        mpe_per_m_um=tracker_mpe_um[1],
        working_range_m=working_range_m,
        linear_um=sum(terms),
        rss_um=math.sqrt(sum(term * term for term in terms)),
        tolerance_um=tolerance_um,
    )
