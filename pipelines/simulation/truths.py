"""The chosen truths: six sensors with O/t in CPCS and WCS and one station transform each.

WCS values are the paper's Table 3 (t normalised); CPCS values follow Table 2 (the probes sit
≈ 132 mm above the hexapod origin and look down, t ≈ (0, 0.3, −0.95)), varied per sensor. The
station transform cpcs2wcs is the rigid motion that carries (O^CP, t^CP) onto (O^W, t^W)
(method.md §5): the rotation taking t^CP to t^W composed with a seeded spin about t^CP, and the
translation T = O^W − R O^CP.
"""

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

# Paper Table 3: sensor, positioner, O^W [mm], t^W (printed to 3 decimals, normalised below).
Vector3 = tuple[float, float, float]
PAPER_TABLE3: tuple[tuple[str, str, Vector3, Vector3], ...] = (
    ("SP1", "SP 1", (-1680.845, -748.645, 123.805), (-0.028, 0.910, -0.414)),
    ("AP1", "AP 1", (-1871.246, -480.598, 109.775), (0.326, -0.197, -0.925)),
    ("AP2", "AP 2", (-1742.015, -469.605, 106.003), (-0.116, 0.993, 0.021)),
    ("HP1", "HP 1", (-1870.849, -229.299, 115.794), (0.007, -0.210, -0.978)),
    ("HP2", "HP 2", (-1717.989, -209.531, 81.399), (0.279, 0.946, -0.163)),
    ("SP2", "SP 2", (-1672.594, 571.228, 113.139), (0.080, 0.992, -0.096)),
)

# Nominal CPCS O [mm] / t per sensor: Table 2's four poses, then two more in the same pattern.
NOMINAL_CPCS: tuple[tuple[Vector3, Vector3], ...] = (
    ((18.351, -132.296, 131.764), (-0.001, 0.307, -0.949)),
    ((-28.151, -135.772, 133.268), (-0.031, 0.282, -0.955)),
    ((29.461, 90.590, 132.799), (0.037, 0.307, -0.951)),
    ((-19.378, 91.536, 131.732), (-0.053, 0.233, -0.971)),
    ((22.640, -20.118, 132.310), (0.021, 0.295, -0.955)),
    ((-24.905, 24.377, 132.045), (-0.018, 0.261, -0.965)),
)


@dataclass(frozen=True)
class SensorTruth:
    """The true extrinsics of one sensor and the rigid transform of its station.

    Attributes
    ----------
    sensor_id, positioner : str
        Identifier (sensors.csv) and the positioner it watches.
    nominal_origin_cpcs_mm : array, shape (3,)
        Nominal O^CP written to sensors.csv as a starting guess [mm].
    nominal_direction_cpcs : array, shape (3,)
        Nominal unit t^CP [-].
    origin_cpcs_mm, direction_cpcs : array, shape (3,)
        True O^CP [mm] and unit t^CP [-].
    origin_wcs_mm, direction_wcs : array, shape (3,)
        True O^W [mm] and unit t^W [-].
    cpcs2wcs_rotation : array, shape (3, 3)
        R_w of the station (det +1).
    cpcs2wcs_translation_mm : array, shape (3,)
        T_w of the station [mm]: p^W = R_w p^CP + T_w.
    """

    sensor_id: str
    positioner: str
    nominal_origin_cpcs_mm: NDArray[np.float64]
    nominal_direction_cpcs: NDArray[np.float64]
    origin_cpcs_mm: NDArray[np.float64]
    direction_cpcs: NDArray[np.float64]
    origin_wcs_mm: NDArray[np.float64]
    direction_wcs: NDArray[np.float64]
    cpcs2wcs_rotation: NDArray[np.float64]
    cpcs2wcs_translation_mm: NDArray[np.float64]

    def to_wcs_points(self, points_cpcs_mm: ArrayLike) -> NDArray[np.float64]:
        """p^W = R_w p^CP + T_w for points of shape (n, 3) [mm] (method.md §5)."""
        points = np.asarray(points_cpcs_mm, dtype=np.float64).reshape(-1, 3)
        return points @ self.cpcs2wcs_rotation.T + self.cpcs2wcs_translation_mm


def unit(vector: ArrayLike) -> NDArray[np.float64]:
    """The vector divided by its norm; raises ValueError for a zero vector."""
    v = np.asarray(vector, dtype=np.float64)
    norm = float(np.linalg.norm(v))
    if norm == 0.0:
        raise ValueError(f"cannot normalise a zero vector, got {v!r}")
    return v / norm


def axis_angle_matrix(axis: ArrayLike, angle_rad: float) -> NDArray[np.float64]:
    """Rodrigues rotation by ``angle_rad`` about the unit ``axis``, shape (3, 3)."""
    k = unit(axis)
    skew = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    rotation: NDArray[np.float64] = (
        np.eye(3) + np.sin(angle_rad) * skew + (1.0 - np.cos(angle_rad)) * (skew @ skew)
    )
    return rotation


def aligning_rotation(source: ArrayLike, target: ArrayLike) -> NDArray[np.float64]:
    """The smallest rotation R (3, 3) with R · unit(source) = unit(target)."""
    a = unit(source)
    b = unit(target)
    cross = np.cross(a, b)
    sin = float(np.linalg.norm(cross))
    cos = float(a @ b)
    if sin < 1e-15:
        if cos > 0.0:
            return np.eye(3)
        helper = np.eye(3)[int(np.argmin(np.abs(a)))]
        return axis_angle_matrix(np.cross(a, helper), np.pi)
    return axis_angle_matrix(cross, float(np.arctan2(sin, cos)))


def station_transform(
    origin_cpcs_mm: ArrayLike,
    direction_cpcs: ArrayLike,
    origin_wcs_mm: ArrayLike,
    direction_wcs: ArrayLike,
    spin_rad: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The station's cpcs2wcs: R = align(t^CP → t^W) · spin(t^CP, φ), T = O^W − R O^CP.

    Returns
    -------
    rotation : array, shape (3, 3)
    translation_mm : array, shape (3,)
    """
    rotation = aligning_rotation(direction_cpcs, direction_wcs) @ axis_angle_matrix(
        direction_cpcs, spin_rad
    )
    translation = np.asarray(origin_wcs_mm, dtype=np.float64) - rotation @ np.asarray(
        origin_cpcs_mm, dtype=np.float64
    )  # O^W = R_w O^CP + T_w (method.md §5)
    return rotation, translation


def tilted_direction(
    direction: NDArray[np.float64], sigma_rad: float, rng: np.random.Generator
) -> NDArray[np.float64]:
    """Tilt a unit vector (3,) by a random small angle: Gaussian tangent components of σ [rad]."""
    helper = np.eye(3)[int(np.argmin(np.abs(direction)))]
    e1 = unit(np.cross(direction, helper))
    e2 = np.cross(direction, e1)
    a, b = rng.normal(0.0, 1.0, size=2) * sigma_rad
    return unit(direction + a * e1 + b * e2)


def make_sensor_truths(
    rng: np.random.Generator, *, jitter_mm: float, jitter_deg: float
) -> tuple[SensorTruth, ...]:
    """The six paper sensors with seeded true CPCS extrinsics and station transforms.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the per-sensor jitter and spin.
    jitter_mm : float
        σ per axis of true O^CP about its nominal value [mm].
    jitter_deg : float
        σ of each tangent component of true t^CP about its nominal direction [°].
    """
    truths = []
    for (sensor_id, positioner, origin_wcs, direction_wcs), (origin_nom, direction_nom) in zip(
        PAPER_TABLE3, NOMINAL_CPCS, strict=True
    ):
        nominal_origin = np.array(origin_nom)
        nominal_direction = unit(direction_nom)
        origin_cpcs = nominal_origin + rng.normal(0.0, 1.0, size=3) * jitter_mm
        direction_cpcs = tilted_direction(nominal_direction, np.deg2rad(jitter_deg), rng)
        spin = float(rng.uniform(0.0, 2.0 * np.pi))
        t_wcs = unit(direction_wcs)
        rotation, translation = station_transform(
            origin_cpcs, direction_cpcs, origin_wcs, t_wcs, spin
        )
        truths.append(
            SensorTruth(
                sensor_id=sensor_id,
                positioner=positioner,
                nominal_origin_cpcs_mm=nominal_origin,
                nominal_direction_cpcs=nominal_direction,
                origin_cpcs_mm=origin_cpcs,
                direction_cpcs=direction_cpcs,
                origin_wcs_mm=np.array(origin_wcs),
                direction_wcs=t_wcs,
                cpcs2wcs_rotation=rotation,
                cpcs2wcs_translation_mm=translation,
            )
        )
    return tuple(truths)
