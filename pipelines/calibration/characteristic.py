"""The sensor characteristic: the true distance as a polynomial correction of the reading.

    δ_true = δ + Σ_{k=1..p} c_k (δ − δ_c)^k                      (robust method, docs/robust.md)

δ_c is the centre of the sensor's measurable window. There is no c_0: a constant error of the
reading is a shift of O along t (P = O + δ_true t, Eq. 4) and cannot be told apart from it, so
O is defined by a reading that is exact at δ_c. c_1 is the gain error, c_2 … c_p the shape.
"""

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

UM_PER_MM = 1000.0


def powers(delta_mm: NDArray[np.float64], centre_mm: float, order: int) -> NDArray[np.float64]:
    """Columns (δ − δ_c)^k, k = 1..order, shape (n, order) [mm^k]."""
    offset = delta_mm - centre_mm
    out = np.empty((delta_mm.shape[0], order))
    if order:
        out[:, 0] = offset
        for k in range(1, order):
            np.multiply(out[:, k - 1], offset, out=out[:, k])
    return out


@dataclass(frozen=True)
class Characteristic:
    """A fitted characteristic with its uncertainty.

    Attributes
    ----------
    centre_mm : float
        δ_c [mm].
    coefficients : array, shape (p,)
        c_1 … c_p [mm^(1−k)]; empty for p = 0 (the reading is taken as true).
    covariance : array, shape (p, p)
        Covariance of the coefficients (marginal over O and t).
    max_order : int
        Largest order that was considered (the setting).
    bic : dict of int to float
        Bayesian information criterion n ln(RSS/n) + (5 + p) ln n per order tried [-].
    refused : tuple of str
        Orders the poses cannot identify, with the reason.
    """

    centre_mm: float
    coefficients: NDArray[np.float64]
    covariance: NDArray[np.float64]
    max_order: int
    bic: dict[int, float] = field(default_factory=dict)
    refused: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        self.coefficients.setflags(write=False)
        self.covariance.setflags(write=False)

    @property
    def order(self) -> int:
        """p, the chosen order."""
        return int(self.coefficients.shape[0])

    def correction_mm(self, delta_mm: ArrayLike) -> NDArray[np.float64]:
        """Σ c_k (δ − δ_c)^k [mm]: what is added to a reading to get the true distance."""
        delta = np.atleast_1d(np.asarray(delta_mm, dtype=np.float64))
        return np.asarray(powers(delta, self.centre_mm, self.order) @ self.coefficients)

    def error_um(self, delta_mm: ArrayLike) -> NDArray[np.float64]:
        """Reading error e = δ − δ_true = −correction [µm] (the vendor sheets' sign)."""
        return -self.correction_mm(delta_mm) * UM_PER_MM

    def error_sd_um(self, delta_mm: ArrayLike) -> NDArray[np.float64]:
        """Standard uncertainty of error_um at the given readings [µm]."""
        delta = np.atleast_1d(np.asarray(delta_mm, dtype=np.float64))
        basis = powers(delta, self.centre_mm, self.order)
        variance = np.einsum("ij,jk,ik->i", basis, self.covariance, basis)
        return np.asarray(np.sqrt(np.maximum(variance, 0.0)) * UM_PER_MM)

    @property
    def sd_coefficients(self) -> NDArray[np.float64]:
        """Standard uncertainties of c_1 … c_p."""
        return np.asarray(np.sqrt(np.maximum(np.diag(self.covariance), 0.0)))
