"""Uncertainty of a positioner's motion (method.md §9): readings, sensor geometry, face normals,
temperature.

Each sensor's observation Δδ_j enters (P3) with an effective variance, the sum of what moves
the reading or the row A_j x̂ that predicts it (first order, sensors independent):

    v_j = u²(Δδ_j) + g_jᵀ Cov(O_j, t_j) g_j + u²_n ‖∂h_j/∂n‖²_⊥ + (c_j u(ΔT))²      (P5)

with h_j(O, t, n) = n · (u + θ × (O + δ_ref t − r)) / (n · t) the predicted reading change,
g_j = (∂h/∂O, ∂h/∂t) = (10⁻³ n × θ / s, 10⁻³ δ_ref n × θ / s − h n / s) [µm/mm, µm],
∂h/∂n = v / s − h t / s (v = u + θ × (P − r), s = n · t) projected on the plane ⊥ n (the normal's
u is an isotropic tilt u_n [rad]), and c_j the thermal sensitivity of the reading [µm/K]. Then

    Cov(x̂) = M diag(v) Mᵀ,  M of (P3) with W = diag(1/v)                    (P6)

so the weights are the effective variances (two passes: the first with u(Δδ) and the thermal
term, the second with v of the first motion).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.geometry.rigid import readonly_array
from pipelines.positioners.model import (
    UM_PER_URAD_MM,
    Layout,
    Model,
    disagreeing_sensor,
    gain_matrix,
    solve,
)

#: The smallest effective σ of an observation [µm]: keeps the weights finite for exact data.
SIGMA_FLOOR_UM = 1e-3


@dataclass(frozen=True)
class SensorInputs:
    """What is uncertain about each sensor of a layout (layout order).

    Attributes
    ----------
    covariance_ot : array, shape (m, 6, 6)
        Cov(O, t) in the WCS [mm², mm, -] (zeros when unknown).
    normal_u_rad : array, shape (m,)
        u of each target normal, an isotropic tilt [rad].
    thermal_u_um : array, shape (m,)
        u of each reading's temperature correction, c_j u(ΔT) [µm].
    """

    covariance_ot: NDArray[np.float64]
    normal_u_rad: NDArray[np.float64]
    thermal_u_um: NDArray[np.float64]

    @classmethod
    def none(cls, m: int) -> SensorInputs:
        """No uncertainty but the readings'."""
        return cls(np.zeros((m, 6, 6)), np.zeros(m), np.zeros(m))


#: The sources of (P5), in the order of :attr:`MotionEstimate.contributions`.
SOURCES: tuple[str, ...] = ("readings", "sensor_geometry", "target_normals", "temperature")


def geometry_variance_um2(
    layout: Layout, motion: ArrayLike, inputs: SensorInputs
) -> NDArray[np.float64]:
    """The geometry terms of (P5) per sensor (O, t and n) at a motion [µm²], shape (m,)."""
    var_ot, var_n = geometry_terms_um2(layout, motion, inputs)
    return np.asarray(var_ot + var_n)


def geometry_terms_um2(
    layout: Layout, motion: ArrayLike, inputs: SensorInputs
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The O/t term and the normal term of (P5) per sensor at a motion [µm²], each (m,)."""
    x = np.asarray(motion, dtype=np.float64)
    u_um = x[:3]
    theta = x[3:6] if x.shape[0] >= 6 and layout.model == "rigid" else np.zeros(3)
    sensors = layout.sensors
    n = np.array([s.normal for s in sensors])
    t = np.array([s.direction for s in sensors])
    base = np.array([s.baseline_mm for s in sensors])
    lever = np.array([s.point_mm for s in sensors]) - layout.reference_mm
    s = np.einsum("ij,ij->i", n, t)
    v = u_um + UM_PER_URAD_MM * np.cross(theta, lever)  # u + θ × (P − r) [µm]
    h = np.einsum("ij,ij->i", n, v) / s
    g_o = UM_PER_URAD_MM * np.cross(n, theta) / s[:, None]  # ∂h/∂O [µm/mm] (θ in µrad)
    g_t = base[:, None] * g_o - (h / s)[:, None] * n
    g = np.hstack([g_o, g_t])
    var_ot = np.einsum("ij,ijk,ik->i", g, inputs.covariance_ot, g)
    g_n = v / s[:, None] - (h / s)[:, None] * t
    g_n_perp = g_n - np.einsum("ij,ij->i", g_n, n)[:, None] * n
    var_n = np.square(inputs.normal_u_rad) * np.einsum("ij,ij->i", g_n_perp, g_n_perp)
    return np.asarray(np.clip(var_ot, 0.0, None)), np.asarray(var_n)


@dataclass(frozen=True)
class MotionEstimate:
    """One positioner's motion for one observation vector (a stage), with its uncertainty.

    Attributes
    ----------
    model : {"translation", "rigid"}
    motion : array, shape (6,)
        dx, dy, dz [µm], rx, ry, rz [µrad] (rotations NaN for ``translation``).
    u : array, shape (6,)
        Standard uncertainties in the same units (NaN where the motion is).
    covariance : array, shape (p, p)
        Cov(x̂) of (P6).
    n_sensors : int
    gdop, chi2, p_value : float
        The layout's GDOP; (P4) and its p-value (NaN without redundancy).
    disagreeing : str or None
        The sensor the χ² test blames (None when consistent or without redundancy).
    sigma_um : array, shape (m,)
        √v_j of (P5), the weights' σ [µm].
    contributions : dict of str to array, shape (p, p)
        Cov(x̂) of (P6) split by the source of (P5) (:data:`SOURCES`): M diag(v_source) Mᵀ,
        summing to ``covariance``.
    """

    model: Model
    motion: NDArray[np.float64]
    u: NDArray[np.float64]
    covariance: NDArray[np.float64]
    n_sensors: int
    gdop: float
    chi2: float
    p_value: float
    disagreeing: str | None
    sigma_um: NDArray[np.float64]
    contributions: dict[str, NDArray[np.float64]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("motion", "u", "covariance", "sigma_um"):
            object.__setattr__(self, name, readonly_array(getattr(self, name)))
        object.__setattr__(
            self,
            "contributions",
            {k: readonly_array(v) for k, v in self.contributions.items()},
        )


def _padded(values: NDArray[np.float64]) -> NDArray[np.float64]:
    out = np.full(6, math.nan)
    out[: values.shape[0]] = values
    return out


def estimate(
    layout: Layout,
    offsets_um: ArrayLike,
    reading_u_um: ArrayLike,
    inputs: SensorInputs | None = None,
) -> MotionEstimate:
    """Motion (P3), χ² (P4) and Cov (P5–P6) of one observation vector.

    Parameters
    ----------
    layout : Layout
    offsets_um : array, shape (m,)
        Δδ_j, temperature-corrected [µm].
    reading_u_um : array, shape (m,)
        u(Δδ_j) from the readings' noise [µm].
    inputs : SensorInputs, optional
        Geometry, normal and temperature uncertainties (default none).
    """
    y = np.asarray(offsets_um, dtype=np.float64).reshape(-1)
    m = y.shape[0]
    given = inputs or SensorInputs.none(m)
    var_reading = np.square(np.asarray(reading_u_um, dtype=np.float64))
    var_thermal = np.square(given.thermal_u_um)
    base_var = var_reading + var_thermal
    sigma = np.sqrt(np.maximum(base_var, SIGMA_FLOOR_UM**2))
    first = solve(layout, y, sigma)
    var_ot, var_n = geometry_terms_um2(layout, first.motion[0], given)
    variance = base_var + var_ot + var_n  # (P5)
    sigma = np.sqrt(np.maximum(variance, SIGMA_FLOOR_UM**2))
    final = solve(layout, y, sigma)
    gain = gain_matrix(layout.design, sigma)
    covariance = gain @ np.diag(np.square(sigma)) @ gain.T  # (P6)
    # the floor (exact data) is the readings' share
    floor = np.square(sigma) - variance
    parts = (var_reading + floor, var_ot, var_n, var_thermal)
    contributions = {
        name: gain @ np.diag(part) @ gain.T for name, part in zip(SOURCES, parts, strict=True)
    }
    return MotionEstimate(
        model=layout.model,
        motion=_padded(final.motion[0]),
        u=_padded(np.sqrt(np.clip(np.diag(covariance), 0.0, None))),
        covariance=covariance,
        n_sensors=m,
        gdop=layout.gdop,
        chi2=float(final.chi2[0]),
        p_value=float(final.p_value[0]),
        disagreeing=disagreeing_sensor(layout, final),
        sigma_um=sigma,
        contributions=contributions,
    )


def predicted_u(layout: Layout, reading_u_um: ArrayLike) -> NDArray[np.float64]:
    """u of every component from the readings' u alone, before any data (a layout check), (6,)."""
    sigma = np.maximum(np.asarray(reading_u_um, dtype=np.float64).reshape(-1), SIGMA_FLOOR_UM)
    gain = gain_matrix(layout.design, sigma)
    covariance = gain @ np.diag(np.square(sigma)) @ gain.T
    return _padded(np.sqrt(np.clip(np.diag(covariance), 0.0, None)))
