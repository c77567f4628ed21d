"""Robust losses for iteratively reweighted least squares (IRLS), and the MAD scale.

For standardised residuals z = r / s (Huber 1981, *Robust Statistics*; Hampel et al. 1986):

- Huber:  ψ(z) = z for |z| ≤ k, k sign(z) otherwise;            w = ψ(z)/z = min(1, k/|z|).
- Tukey's biweight: ψ(z) = z (1 − (z/c)²)² for |z| ≤ c, else 0;  w = (1 − (z/c)²)² inside.

k = 1.345 and c = 4.685 give 95 % efficiency at the Gaussian. The scale is the normalised median
absolute deviation s = 1.4826 · median |r − median r| (consistent for the Gaussian σ). IRLS solves
Σ w_i J_iᵀ r_i = 0 with w from the previous iterate; for these ρ it decreases Σ ρ(r/s) at every
step (it is a majorise–minimise iteration, Huber 1981 §7.8).
"""

from typing import Literal

import numpy as np
from numpy.typing import NDArray

Loss = Literal["huber", "tukey"]
HUBER_K = 1.345
TUKEY_C = 4.685
MAD_TO_SIGMA = 1.482602218505602  # 1 / Φ⁻¹(3/4)
SCALE_FLOOR_MM = 1e-7
"""Smallest scale used [mm] (0.1 nm): below it the residuals are rounding, not noise."""


def mad_scale_mm(residuals_mm: NDArray[np.float64]) -> float:
    """s = 1.4826 · median |r − median r| [mm], floored at SCALE_FLOOR_MM."""
    centre = median(residuals_mm)
    deviations = residuals_mm - centre
    np.abs(deviations, out=deviations)
    return max(MAD_TO_SIGMA * median(deviations), SCALE_FLOOR_MM)


def median(values: NDArray[np.float64]) -> float:
    """np.median of a 1-d array of finite values, bit for bit, from one partition: the upper
    middle value by selection, the lower one (even n) as the largest value below it; their mean
    is (a + b) / 2 as np.median takes it. About 5× faster than np.median, which selects both."""
    size = values.shape[0]
    if size == 0:
        return float("nan")
    middle = size // 2
    parted = np.partition(values, middle)
    upper = parted[middle]
    if size % 2:
        return float(upper)
    return float((parted[:middle].max() + upper) / 2.0)


def tuning_constant(loss: Loss) -> float:
    """k of Huber or c of Tukey for 95 % Gaussian efficiency."""
    return HUBER_K if loss == "huber" else TUKEY_C


def weights(z: NDArray[np.float64], loss: Loss) -> NDArray[np.float64]:
    """IRLS weights w = ψ(z)/z for standardised residuals z, shape (n,) [-]."""
    a = np.abs(z)
    if loss == "huber":
        return np.asarray(np.minimum(1.0, HUBER_K / np.maximum(a, 1e-300)))
    inside = a < TUKEY_C
    return np.where(inside, (1.0 - (z / TUKEY_C) ** 2) ** 2, 0.0)


def psi(z: NDArray[np.float64], loss: Loss) -> NDArray[np.float64]:
    """ψ(z), shape (n,)."""
    return np.asarray(weights(z, loss) * z)


def psi_prime(z: NDArray[np.float64], loss: Loss) -> NDArray[np.float64]:
    """dψ/dz, shape (n,): 1 inside Huber's k, 0 outside; (1 − u)(1 − 5u), u = (z/c)², for Tukey."""
    if loss == "huber":
        return np.where(np.abs(z) <= HUBER_K, 1.0, 0.0)
    u = (z / TUKEY_C) ** 2
    return np.where(u < 1.0, (1.0 - u) * (1.0 - 5.0 * u), 0.0)


def rho(z: NDArray[np.float64], loss: Loss) -> NDArray[np.float64]:
    """ρ(z) with ρ' = ψ, shape (n,)."""
    a = np.abs(z)
    if loss == "huber":
        return np.where(a <= HUBER_K, 0.5 * z**2, HUBER_K * a - 0.5 * HUBER_K**2)
    rest = z / TUKEY_C
    rest *= rest
    np.minimum(rest, 1.0, out=rest)
    np.subtract(1.0, rest, out=rest)  # 1 − u, u = min((z/c)², 1)
    cube = rest * rest
    cube *= rest
    return np.asarray(TUKEY_C**2 / 6.0 * (1.0 - cube))
