"""The design criterion: which model the information is of, and which figure the design minimises.

Model. The paper's fits estimate the five degrees of freedom (O, u) of Eq. 15; the robust method
(calibration/robust.py, docs/robust.md) also fits the sensor characteristic
δ* = δ + Σ_{k=1..p} c_k (δ − δ_c)^k. Its Jacobian adds the columns ∂f_i/∂c_k = (δ_i − δ_c)^k
(n_i · t), so the information of (O, u, c) is (5 + p) × (5 + p), and the bound of (O, u) is its
inverse's leading 5 × 5 block — the characteristic marginalised (the Schur complement
F_aa − F_ab F_bb⁻¹ F_ba of information.marginal_information). A design chosen on the 5 × 5 model
alone can make O across the beam and t nearly confounded with the characteristic (a design that
only reads at the window's two ends cannot tell a gain error from a tilt of t).

Figure. ``"weakest"`` (the default) is the L-optimal (linear, scaled A-optimal) criterion

    φ = tr(W F⁻¹),   W = blockdiag(P / s_O², I₂ / s_t², diag(h^{2k}) / s_c²) + (t tᵀ) / s_along²

with P = I − t tᵀ: the predicted variance across the beam and of t, each in units of its goal
s_O, s_t ([plan] target_sd_um, target_t_deg; defaults DEFAULT_TARGET_SD_UM, DEFAULT_TARGET_T_DEG:
2 µm and 0.04°, the ratio tuned on the twin's tuning seeds, where t's error exceeds its bound
more than O's does and 3 µm / 0.08° left stage 2's t at 0.054°),
and O along the beam at a loose ALONG_SCALE × s_O so that it stays determined. The characteristic
enters through its terms' uncertainty at the window's edge, u(c_k) h^k (h the largest
|δ − δ_c| of the candidates), in units of s_c = TERM_SCALE_UM: the robust method refuses an
order whose term is uncertain by more than 2 µm there (calibration/robust.py MAX_TERM_U_MM) and
then fits a lower one, biased by the non-linearity it no longer models; s_c at half that limit
keeps the characteristic identifiable, and a term well inside it adds little to φ.
Minimising the sum of the scaled variances puts the design's effort where the scaled SD is
largest instead of on the volume of the confidence ellipsoid (``"d-optimal"``, the earlier
criterion, which can buy a small volume with one long axis). To protect the weakest direction
of the two, BALANCE_PASSES further exchanges reweigh the across-beam and the t block by their
scaled variances (:func:`balanced`): the weights move towards those of
min max(SD across / s_O, SD t / s_t).
The exchange is in exchange.py (l_optimal_counts, l_fedorov_exchange, d_optimal_counts).

Pure numpy.
"""

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from pipelines.settings import DEFAULT_CHARACTERISTIC_MAX_ORDER

UM_PER_MM = 1000.0
DEFAULT_TARGET_SD_UM = 2.0
DEFAULT_TARGET_T_DEG = 0.04
ALONG_SCALE = 10.0
BALANCE_PASSES = 3
TERM_SCALE_UM = 1.0

CriterionKind = Literal["weakest", "d-optimal"]
CRITERIA: tuple[CriterionKind, ...] = ("weakest", "d-optimal")


@dataclass(frozen=True)
class DesignCriterion:
    """What the exchange optimises.

    Attributes
    ----------
    kind : {"weakest", "d-optimal"}
        L-optimal on the scaled variances across the beam and of t (module docstring), or
        D-optimal (log det of the information).
    characteristic_order : int
        p, the order of the characteristic the information includes (robust's max_order,
        default 3); 0 = the paper's five degrees of freedom only.
    target_sd_um, target_t_deg : float
        s_O [µm] and s_t [°] of W.
    """

    kind: CriterionKind = "weakest"
    characteristic_order: int = DEFAULT_CHARACTERISTIC_MAX_ORDER
    target_sd_um: float = DEFAULT_TARGET_SD_UM
    target_t_deg: float = DEFAULT_TARGET_T_DEG

    def __post_init__(self) -> None:
        if self.kind not in CRITERIA:
            raise ValueError(f"criterion must be one of {CRITERIA}, got {self.kind!r}")
        if not 0 <= self.characteristic_order <= 6:
            raise ValueError(
                f"characteristic_order must be within 0 … 6, got {self.characteristic_order}"
            )
        for name in ("target_sd_um", "target_t_deg"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0.0:
                raise ValueError(f"{name} must be finite and > 0, got {value}")

    @property
    def parameters(self) -> int:
        """5 + p, the size of the information."""
        return 5 + self.characteristic_order


def criterion_weights(
    direction: NDArray[np.float64],
    criterion: DesignCriterion,
    balance: tuple[float, float] = (1.0, 1.0),
    half_width_mm: float = 1.0,
) -> NDArray[np.float64]:
    """W of the module docstring for the (O [mm], u [rad], c) parameters, shape (5+p, 5+p).

    The u coordinates are the tangent basis's (pipelines.calibration.constraint.tangent_basis),
    orthonormal, so I₂ / s_t² weighs the variance of the angle of t [rad²]. `balance` multiplies
    the across-beam and the t block (:func:`balanced`); `half_width_mm` is h [mm].
    """
    t = np.asarray(direction, dtype=np.float64).reshape(3)
    t = t / np.linalg.norm(t)
    s_o = criterion.target_sd_um / UM_PER_MM
    s_t = np.radians(criterion.target_t_deg)
    along = np.outer(t, t)
    weights = np.zeros((criterion.parameters, criterion.parameters))
    weights[:3, :3] = balance[0] * (np.eye(3) - along) / s_o**2 + along / (ALONG_SCALE * s_o) ** 2
    weights[3:5, 3:5] = balance[1] * np.eye(2) / s_t**2
    k = np.arange(1, criterion.characteristic_order + 1)
    weights[5:, 5:] = np.diag(half_width_mm ** (2 * k) / (TERM_SCALE_UM / UM_PER_MM) ** 2)
    return weights


def scaled_variances(
    covariance: NDArray[np.float64], direction: NDArray[np.float64], criterion: DesignCriterion
) -> tuple[float, float]:
    """(SD across / s_O)² and (SD of t / s_t)² of a (5+p)-parameter covariance [-]."""
    t = np.asarray(direction, dtype=np.float64).reshape(3)
    t = t / np.linalg.norm(t)
    origin = covariance[:3, :3]
    across = float(np.trace(origin) - t @ origin @ t)
    angle = float(np.trace(covariance[3:5, 3:5]))
    return (
        across / (criterion.target_sd_um / UM_PER_MM) ** 2,
        angle / np.radians(criterion.target_t_deg) ** 2,
    )


def balanced(balance: tuple[float, float], variances: tuple[float, float]) -> tuple[float, float]:
    """The next balance of the weakest-direction passes: each block's factor times its scaled
    variance over their mean, so the block further from its goal weighs more (the weighted sum
    moves towards min max of the two scaled SDs)."""
    mean = 0.5 * (variances[0] + variances[1])
    if not mean > 0.0:
        return balance
    return balance[0] * variances[0] / mean, balance[1] * variances[1] / mean
