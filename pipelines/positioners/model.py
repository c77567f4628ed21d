"""A positioner's small rigid motion from the readings of the sensors that watch it (method.md §9).

Sensor j reads along its beam O_j + δ t_j a target face on the positioner through the point
P_j = O_j + δ_j t_j (δ_j its baseline reading) with unit normal n_j. A small rigid motion of the
positioner, translation u of its reference point r and rotation θ about r, moves the face point
by u + θ × (P_j − r); the face's new intersection with the beam changes the reading by Δδ_j with

    Δδ_j (n_j · t_j) = n_j · (u + θ × (P_j − r))                              (P1)

to first order in the motion. Each sensor gives one row of the linear system Δδ = A x, with
x = (u [µm], θ [µrad]) and the row

    A_j = [n_j, 10⁻³ (P_j − r) × n_j] / (n_j · t_j)                           (P2)

(θ · ((P − r) × n) = n · (θ × (P − r)); the 10⁻³ turns µrad · mm into µm). The ``translation``
model keeps the first three columns (θ = 0, 3 to 5 sensors); ``rigid`` keeps all six (6 or more
sensors). Weighted least squares, W = diag(1/σ_j²),

    x̂ = (Aᵀ W A)⁻¹ Aᵀ W Δδ = M Δδ                                             (P3)

and with redundancy (m > p sensors) the consistency statistic

    χ² = Σ_j (Δδ_j − A_j x̂)² / σ_j²,  m − p degrees of freedom                 (P4)

A layout is refused when A cannot determine x: its column-normalised condition number above
:data:`MAX_CONDITION`, or its GDOP (√trace of the translation block of (AᵀA)⁻¹, µm of motion per
µm of reading) above :data:`MAX_GDOP`.

All functions are pure numpy; series are solved for every sample at once (no loop per sample).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.errors import MicrodispError
from pipelines.geometry.rigid import readonly_array

Model = Literal["translation", "rigid"]

#: Components of the motion, in the order of x (units in the names).
COMPONENTS: tuple[str, ...] = ("dx_um", "dy_um", "dz_um", "rx_urad", "ry_urad", "rz_urad")
#: Fewest sensors for each model; 3–5 sensors give a translation, 6 or more a rigid motion.
MIN_TRANSLATION = 3
MIN_RIGID = 6
#: Largest accepted condition number of the column-normalised design matrix [-].
MAX_CONDITION = 100.0
#: Largest accepted GDOP: √trace of the translation block of (AᵀA)⁻¹ [µm per µm of reading].
MAX_GDOP = 10.0
#: |n · t| below this is a face seen edge-on: the reading does not follow it [-].
MIN_INCIDENCE = 0.2
#: p-value below which the χ² test says the sensors disagree [-].
CONSISTENCY_ALPHA = 0.01
#: µrad · mm → µm.
UM_PER_URAD_MM = 1e-3


class LayoutError(MicrodispError):
    """The sensors of a positioner cannot determine its motion (the message says why)."""


@dataclass(frozen=True)
class SensorGeometry:
    """One sensor as the positioner solve sees it (WCS).

    Attributes
    ----------
    sensor_id : str
    origin_mm : array, shape (3,)
        O [mm].
    direction : array, shape (3,)
        Unit t [-].
    normal : array, shape (3,)
        Unit normal n of the target face the beam reads [-] (default −t).
    baseline_mm : float
        δ_ref, the baseline reading [mm]: P = O + δ_ref t.
    """

    sensor_id: str
    origin_mm: NDArray[np.float64]
    direction: NDArray[np.float64]
    normal: NDArray[np.float64]
    baseline_mm: float

    def __post_init__(self) -> None:
        for name in ("origin_mm", "direction", "normal"):
            object.__setattr__(self, name, readonly_array(getattr(self, name)))

    @property
    def point_mm(self) -> NDArray[np.float64]:
        """P = O + δ_ref t [mm]."""
        return np.asarray(self.origin_mm + self.baseline_mm * self.direction)


@dataclass(frozen=True)
class Layout:
    """A positioner's sensors, checked: its design matrix and how well it sees the motion.

    Attributes
    ----------
    positioner : str
    model : {"translation", "rigid"}
    sensors : tuple of SensorGeometry
    reference_mm : array, shape (3,)
        r, the point whose motion is reported [mm].
    design : array, shape (m, p)
        A of (P2) [µm/µm, µm/µrad]; p = 3 (translation) or 6 (rigid).
    condition : float
        Condition number of A with unit-norm columns [-].
    gdop : float
        √trace of the translation block of (AᵀA)⁻¹ [µm of motion per µm of reading].
    """

    positioner: str
    model: Model
    sensors: tuple[SensorGeometry, ...]
    reference_mm: NDArray[np.float64]
    design: NDArray[np.float64]
    condition: float
    gdop: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "reference_mm", readonly_array(self.reference_mm))
        object.__setattr__(self, "design", readonly_array(self.design))

    @property
    def n_parameters(self) -> int:
        return int(self.design.shape[1])

    @property
    def components(self) -> tuple[str, ...]:
        return COMPONENTS[: self.n_parameters]

    @property
    def sensor_ids(self) -> tuple[str, ...]:
        return tuple(s.sensor_id for s in self.sensors)


def _unit(vector: ArrayLike, what: str) -> NDArray[np.float64]:
    v = np.asarray(vector, dtype=np.float64)
    norm = float(np.linalg.norm(v)) if v.shape == (3,) else math.nan
    if not (math.isfinite(norm) and norm > 0.0):
        raise ValueError(f"{what} must be 3 finite numbers, not all zero, got {v.tolist()!r}")
    return v / norm


def design_matrix(
    sensors: tuple[SensorGeometry, ...], reference_mm: ArrayLike, model: Model
) -> NDArray[np.float64]:
    """A of (P2), shape (m, 3) for translation or (m, 6) for rigid [µm/µm, µm/µrad]."""
    r = np.asarray(reference_mm, dtype=np.float64)
    normals = np.array([s.normal for s in sensors])
    directions = np.array([s.direction for s in sensors])
    points = np.array([s.point_mm for s in sensors])
    incidence = np.einsum("ij,ij->i", normals, directions)  # n · t
    rows = normals
    if model == "rigid":
        lever = np.cross(points - r, normals) * UM_PER_URAD_MM  # (P − r) × n  (P2)
        rows = np.hstack([normals, lever])
    return np.asarray(rows / incidence[:, np.newaxis])


def model_for(n_sensors: int) -> Model:
    """``translation`` for 3–5 sensors, ``rigid`` for 6 or more; LayoutError below 3."""
    if n_sensors < MIN_TRANSLATION:
        raise LayoutError(
            f"{n_sensors} sensor(s): at least {MIN_TRANSLATION} are needed for a translation"
        )
    return "translation" if n_sensors < MIN_RIGID else "rigid"


def _describe(vector: NDArray[np.float64], components: tuple[str, ...]) -> str:
    """'0.71 dx_um − 0.71 ry_urad': the combination of components a layout does not see."""
    order = np.argsort(-np.abs(vector))
    parts = [f"{vector[i]:+.2f} {components[i]}" for i in order if abs(vector[i]) >= 0.1]
    return " ".join(parts).lstrip("+")


def check_layout(
    positioner: str,
    sensors: tuple[SensorGeometry, ...] | list[SensorGeometry],
    reference_mm: ArrayLike | None = None,
    *,
    model: Model | None = None,
) -> Layout:
    """Check that the sensors determine the positioner's motion; build its design matrix.

    Parameters
    ----------
    positioner : str
    sensors : sequence of SensorGeometry
        Its sensors (WCS), at least 3.
    reference_mm : array, shape (3,), optional
        r [mm]; default the centroid of the sensors' points P_j.
    model : {"translation", "rigid"}, optional
        Default by the sensor count (:func:`model_for`).

    Raises
    ------
    LayoutError
        Too few sensors, a face seen edge-on (|n · t| < MIN_INCIDENCE), a condition number above
        MAX_CONDITION or a GDOP above MAX_GDOP; the message names the positioner and the
        combination of components the layout cannot see.
    """
    checked = tuple(sensors)
    where = f"positioner {positioner!r}"
    try:
        chosen = model or model_for(len(checked))
    except LayoutError as error:
        raise LayoutError(f"{where}: {error}") from None
    if chosen == "rigid" and len(checked) < MIN_RIGID:
        raise LayoutError(
            f"{where}: {len(checked)} sensors cannot determine a rigid motion (6 are needed)"
        )
    for s in checked:
        incidence = abs(float(s.normal @ s.direction))
        if incidence < MIN_INCIDENCE:
            raise LayoutError(
                f"{where}: sensor {s.sensor_id} sees its target face edge-on (|n · t| = "
                f"{incidence:.3f} < {MIN_INCIDENCE}): its reading does not follow the face"
            )
    points = np.array([s.point_mm for s in checked])
    r = points.mean(axis=0) if reference_mm is None else np.asarray(reference_mm, dtype=float)
    design = design_matrix(checked, r, chosen)
    components = COMPONENTS[: design.shape[1]]
    norms = np.linalg.norm(design, axis=0)
    scaled = design / np.where(norms > 0.0, norms, 1.0)  # a zero column stays zero: unseen
    singular, vt = np.linalg.svd(scaled, full_matrices=False)[1:]
    condition = float(singular[0] / singular[-1]) if singular[-1] > 0 else math.inf
    if not condition <= MAX_CONDITION:
        raise LayoutError(
            f"{where}: the layout does not determine the {chosen} motion: condition number "
            f"{condition:.3g} > {MAX_CONDITION:g} (the sensors do not see "
            f"{_describe(vt[-1], components)}; e.g. parallel beams or beams through one line)"
        )
    gdop = float(np.sqrt(np.trace(np.linalg.pinv(design.T @ design)[:3, :3])))
    if not gdop <= MAX_GDOP:
        raise LayoutError(
            f"{where}: the layout sees the {chosen} motion too weakly: GDOP {gdop:.3g} > "
            f"{MAX_GDOP:g} (µm of motion per µm of reading)"
        )
    return Layout(positioner, chosen, checked, r, design, condition, gdop)


@dataclass(frozen=True)
class Solution:
    """(P3–P4) for a batch of observation vectors (a stage, or every sample of a series).

    Attributes
    ----------
    motion : array, shape (n, p)
        x̂ per observation vector [µm, µrad].
    residuals_um : array, shape (n, m)
        Δδ − A x̂ [µm].
    chi2 : array, shape (n,)
        (P4) (NaN without redundancy).
    dof : int
        m − p.
    p_value : array, shape (n,)
        P(χ²_dof ≥ χ²) (NaN without redundancy).
    standardised : array, shape (n, m)
        r_j / (σ_j √(1 − h_jj)), h the hat matrix's diagonal (NaN where h_jj = 1).
    gain : array, shape (p, m)
        M of (P3).
    """

    motion: NDArray[np.float64]
    residuals_um: NDArray[np.float64]
    chi2: NDArray[np.float64]
    dof: int
    p_value: NDArray[np.float64]
    standardised: NDArray[np.float64]
    gain: NDArray[np.float64]

    def __post_init__(self) -> None:
        for name in ("motion", "residuals_um", "chi2", "p_value", "standardised", "gain"):
            object.__setattr__(self, name, readonly_array(getattr(self, name)))


def gain_matrix(design: NDArray[np.float64], sigma_um: NDArray[np.float64]) -> NDArray[np.float64]:
    """M = (Aᵀ W A)⁻¹ Aᵀ W of (P3), W = diag(1/σ²), shape (p, m)."""
    weights = 1.0 / np.square(sigma_um)
    normal = design.T @ (design * weights[:, np.newaxis])
    return np.asarray(np.linalg.solve(normal, design.T * weights))


def solve(layout: Layout, offsets_um: ArrayLike, sigma_um: ArrayLike) -> Solution:
    """Weighted least squares of (P3) and the χ² of (P4), for every row of ``offsets_um``.

    Parameters
    ----------
    layout : Layout
    offsets_um : array, shape (m,) or (n, m)
        Δδ_j = δ_j − δ_ref,j per sensor (layout order) [µm], one row per stage or sample.
    sigma_um : array, shape (m,)
        Standard uncertainty of each Δδ_j [µm], > 0; the weights.

    Returns
    -------
    Solution
    """
    design = layout.design
    m, p = design.shape
    y = np.atleast_2d(np.asarray(offsets_um, dtype=np.float64))
    sigma = np.asarray(sigma_um, dtype=np.float64).reshape(-1)
    if y.shape[1] != m or sigma.shape != (m,):
        raise ValueError(
            f"offsets_um must have {m} columns and sigma_um {m} values (the layout's sensors), "
            f"got {y.shape} and {sigma.shape}"
        )
    if not np.all(np.isfinite(sigma) & (sigma > 0)):
        raise ValueError(f"sigma_um must be finite and > 0, got {sigma.tolist()!r}")
    gain = gain_matrix(design, sigma)
    motion = y @ gain.T  # x̂ = M Δδ  (P3), every row at once
    residuals = y - motion @ design.T
    dof = m - p
    hat = np.einsum("ij,ji->i", design, gain)  # diag(A M)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = sigma * np.sqrt(np.clip(1.0 - hat, 0.0, None))
        standardised = np.where(scale > 1e-12 * sigma, residuals / scale, np.nan)
    if dof > 0:
        chi2 = np.sum(np.square(residuals / sigma), axis=1)  # (P4)
        from scipy import special  # here, not at import: scipy.special imports scipy.linalg

        p_value = special.chdtrc(dof, chi2)  # χ²_dof survival function
    else:
        chi2 = np.full(y.shape[0], np.nan)
        p_value = np.full(y.shape[0], np.nan)
    return Solution(motion, residuals, chi2, dof, np.asarray(p_value), standardised, gain)


def disagreeing_sensor(
    layout: Layout, solution: Solution, row: int = 0, alpha: float = CONSISTENCY_ALPHA
) -> str | None:
    """The sensor the χ² test blames for one observation vector, or None when consistent.

    The sensor with the largest |standardised residual| (the single-outlier likelihood test).
    With one degree of freedom every standardised residual has the same size: then the message
    says the sensors disagree but the layout cannot tell which one.
    """
    p_value = float(solution.p_value[row])
    if not (math.isfinite(p_value) and p_value < alpha):
        return None
    scores = np.abs(solution.standardised[row])
    if not np.any(np.isfinite(scores)):
        return None
    order = np.argsort(-np.nan_to_num(scores, nan=-1.0))
    first, second = float(scores[order[0]]), float(scores[order[1]])
    ids = layout.sensor_ids
    if math.isfinite(second) and second > 0.98 * first:
        return f"{ids[order[0]]} or {ids[order[1]]} (the layout cannot tell which)"
    return str(ids[int(order[0])])
