"""Error models of the instruments: hexapod, probe, calibration surface, laser tracker, CMM.

All functions are vectorised over samples and take the random generator explicitly. The mapping
from instrument specifications to σ is documented in :mod:`pipelines.simulation.scenarios`.
"""

from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.geometry.planes import Plane
from pipelines.simulation.systematic import cubic_nonlinearity_mm

UM_PER_MM = 1000.0
#: Range of the flatness wavelengths [mm]: low-order form (bow, twist) of a lapped plate.
FLATNESS_WAVELENGTH_MM = (80.0, 200.0)
NonlinearityShape = Literal["sine", "cubic"]


class SurfaceError(Protocol):
    """A height model of the real calibration surface along its normal, in its body frame."""

    @property
    def is_flat(self) -> bool:
        """Whether the height is zero everywhere."""
        ...

    def height_mm(self, points_body_mm: NDArray[np.float64]) -> NDArray[np.float64]:
        """Height at body points of shape (..., 3) [mm] → shape (...) [mm]."""
        ...


def actual_poses(
    angles_deg: NDArray[np.float64],
    translations_mm: NDArray[np.float64],
    rng: np.random.Generator,
    *,
    rotation_sigma_urad: float,
    translation_sigma_um: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Where the hexapod really goes: commanded pose + Gaussian repeatability error per axis.

    Parameters
    ----------
    angles_deg : array, shape (n, 3)
        Commanded (α, β, γ) [°].
    translations_mm : array, shape (n, 3)
        Commanded (l, m, n) [mm].
    rotation_sigma_urad, translation_sigma_um : float
        σ per axis [µrad], [µm].

    Returns
    -------
    angles_rad : array, shape (n, 3)
        Actual rotations [rad].
    translations_mm : array, shape (n, 3)
        Actual translations [mm].
    """
    angles = np.deg2rad(angles_deg) + rng.normal(0.0, 1.0, size=angles_deg.shape) * (
        rotation_sigma_urad * 1e-6
    )
    translations = translations_mm + rng.normal(0.0, 1.0, size=translations_mm.shape) * (
        translation_sigma_um / UM_PER_MM
    )
    return angles, translations


@dataclass(frozen=True)
class Flatness:
    """Smooth form error of the calibration plane, along its normal, in its body frame.

    h(x, y) = (pv / 2) · sin(2π x / λx + φx) · sin(2π y / λy + φy), (x, y) the CPCS coordinates
    of the surface point at pose 0, so |h| ≤ pv / 2 and the peak-to-valley is at most pv.

    Attributes
    ----------
    pv_mm : float
        Peak-to-valley bound [mm].
    wavelengths_mm : tuple of float
        (λx, λy) [mm].
    phases_rad : tuple of float
        (φx, φy) [rad].
    """

    pv_mm: float
    wavelengths_mm: tuple[float, float]
    phases_rad: tuple[float, float]

    @property
    def is_flat(self) -> bool:
        """Whether h ≡ 0 (pv = 0)."""
        return self.pv_mm == 0.0

    def height_mm(self, points_body_mm: NDArray[np.float64]) -> NDArray[np.float64]:
        """h at body points of shape (..., 3) [mm] → shape (...) [mm]."""
        x = points_body_mm[..., 0]
        y = points_body_mm[..., 1]
        return (
            0.5
            * self.pv_mm
            * np.sin(2.0 * np.pi * x / self.wavelengths_mm[0] + self.phases_rad[0])
            * np.sin(2.0 * np.pi * y / self.wavelengths_mm[1] + self.phases_rad[1])
        )


def make_flatness(rng: np.random.Generator, pv_um: float) -> Flatness:
    """A seeded smooth surface error with peak-to-valley at most ``pv_um`` [µm]."""
    wavelengths = rng.uniform(FLATNESS_WAVELENGTH_MM[0], FLATNESS_WAVELENGTH_MM[1], size=2)
    phases = rng.uniform(0.0, 2.0 * np.pi, size=2)
    return Flatness(
        pv_mm=pv_um / UM_PER_MM,
        wavelengths_mm=(float(wavelengths[0]), float(wavelengths[1])),
        phases_rad=(float(phases[0]), float(phases[1])),
    )


def surface_readings_mm(
    origin_mm: NDArray[np.float64],
    direction: NDArray[np.float64],
    plane0: Plane,
    rotations: NDArray[np.float64],
    translations_mm: NDArray[np.float64],
    pivot_mm: NDArray[np.float64],
    flatness: SurfaceError | None,
) -> NDArray[np.float64]:
    """True distance along the beam to the real (slightly non-flat) surface at every pose.

    The nominal plane at pose i is n_i · p + d_i = 0 (Eq. 13 with pivot, method.md §2); the real
    surface is n_i · p + d_i = h(p_0), p_0 = Rᵀ (p − c − T) + c the body point at pose 0. The
    beam O + δ t (Eq. 4) meets it where δ = (h − n_i · O − d_i) / (n_i · t); h is evaluated by
    fixed-point iteration (three steps: the error left is far below 1e-9 mm for µm-size h).

    Parameters
    ----------
    origin_mm, direction : array, shape (3,)
        True O [mm] and unit t [-] in CPCS.
    plane0 : Plane
        Nominal plane at pose 0 in CPCS.
    rotations : array, shape (n, 3, 3)
        Actual R of Eq. 6 per pose.
    translations_mm : array, shape (n, 3)
        Actual T per pose [mm].
    pivot_mm : array, shape (3,)
        Rotation centre c [mm].
    flatness : SurfaceError or None
        Surface error (Flatness, a plane form, or their sum); None = perfectly flat.

    Returns
    -------
    array, shape (n,)
        True distance δ [mm].
    """
    normals = rotations @ plane0.normal  # n_i = R n_0 (Eq. 13)
    offsets = (
        plane0.offset_mm
        + plane0.normal @ pivot_mm
        - np.einsum("ij,ij->i", normals, pivot_mm + translations_mm)
    )  # d_i = d_0 + n_0·c − n_i·(c + T)
    along = normals @ direction
    delta: NDArray[np.float64] = -(normals @ origin_mm + offsets) / along  # Eq. 15 for δ
    if flatness is None or flatness.is_flat:
        return delta
    exact = delta
    for _ in range(3):
        points = origin_mm + delta[:, np.newaxis] * direction  # Eq. 4
        body = np.einsum("nji,nj->ni", rotations, points - pivot_mm - translations_mm) + pivot_mm
        delta = exact + flatness.height_mm(body) / along
    return delta


def nonlinearity_mm(
    delta_mm: NDArray[np.float64],
    *,
    amplitude_um: float,
    phase_rad: float,
    probe_range_mm: tuple[float, float],
) -> NDArray[np.float64]:
    """Smooth reading-dependent error A · sin(2π (δ − r0) / (r1 − r0) + φ) [mm]."""
    low, high = probe_range_mm
    return (amplitude_um / UM_PER_MM) * np.sin(
        2.0 * np.pi * (delta_mm - low) / (high - low) + phase_rad
    )


def probe_output_mm(
    true_delta_mm: NDArray[np.float64],
    rng: np.random.Generator,
    *,
    sigma_um: float,
    nonlinearity_um: float,
    nonlinearity_phase_rad: float,
    probe_range_mm: tuple[float, float],
    saturation: bool,
    nonlinearity_shape: NonlinearityShape = "sine",
) -> NDArray[np.float64]:
    """What the probe reports for true distances: + non-linearity + noise, then clipping.

    Parameters
    ----------
    true_delta_mm : array, shape (n,)
        True distance along the beam [mm].
    sigma_um : float
        Gaussian reading noise σ [µm].
    nonlinearity_um, nonlinearity_phase_rad : float
        See :func:`nonlinearity_mm` (the phase is unused by the cubic).
    probe_range_mm : tuple of float
        Physical range (r0, r1) [mm].
    saturation : bool
        Clip the output to [r0, r1].
    nonlinearity_shape : {"sine", "cubic"}
        :func:`nonlinearity_mm` or :func:`~pipelines.simulation.systematic.cubic_nonlinearity_mm`.

    Returns
    -------
    array, shape (n,)
        Reported reading [mm].
    """
    if nonlinearity_shape == "cubic":
        reading = true_delta_mm + cubic_nonlinearity_mm(
            true_delta_mm, amplitude_um=nonlinearity_um, probe_range_mm=probe_range_mm
        )
    else:
        reading = true_delta_mm + nonlinearity_mm(
            true_delta_mm,
            amplitude_um=nonlinearity_um,
            phase_rad=nonlinearity_phase_rad,
            probe_range_mm=probe_range_mm,
        )
    reading = reading + rng.normal(0.0, 1.0, size=reading.shape) * (sigma_um / UM_PER_MM)
    if saturation:
        reading = np.clip(reading, probe_range_mm[0], probe_range_mm[1])
    return reading


def tracker_sigma_mm(
    points_wcs_mm: NDArray[np.float64],
    tracker_position_wcs_mm: ArrayLike,
    mpe_um: tuple[float, float],
) -> NDArray[np.float64]:
    """Per-axis σ of a laser-tracker point: σ = (a + b · L) / 2, L the distance in m.

    The MPE ±(a + b·L) is read as a ≈95 % bound, MPE ≈ 2σ (see scenarios module docstring).

    Parameters
    ----------
    points_wcs_mm : array, shape (n, 3)
        Measured points in WCS [mm].
    tracker_position_wcs_mm : array, shape (3,)
        Tracker head position in WCS [mm].
    mpe_um : tuple of float
        (a [µm], b [µm/m]).

    Returns
    -------
    array, shape (n,)
        σ per axis [mm].
    """
    distance_m = (
        np.linalg.norm(points_wcs_mm - np.asarray(tracker_position_wcs_mm), axis=-1) / 1000.0
    )
    constant_um, per_metre_um = mpe_um
    sigma_mm: NDArray[np.float64] = 0.5 * (constant_um + per_metre_um * distance_m) / UM_PER_MM
    return sigma_mm


def tracker_measure_mm(
    points_wcs_mm: NDArray[np.float64],
    rng: np.random.Generator,
    *,
    tracker_position_wcs_mm: ArrayLike,
    mpe_um: tuple[float, float],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Tracker readings of true WCS points: isotropic Gaussian of σ(L) per axis.

    Returns
    -------
    measured_wcs_mm : array, shape (n, 3)
    sigma_mm : array, shape (n,)
        The per-axis σ used, written to tracker/datum_holes.csv as ``u_mm``.
    """
    sigma = tracker_sigma_mm(points_wcs_mm, tracker_position_wcs_mm, mpe_um)
    noise = rng.normal(0.0, 1.0, size=points_wcs_mm.shape) * sigma[:, np.newaxis]
    return points_wcs_mm + noise, sigma


def cmm_measure_mm(
    points_mm: NDArray[np.float64], rng: np.random.Generator, *, sigma_um: float
) -> NDArray[np.float64]:
    """CMM readings of true points: Gaussian noise of σ [µm] per coordinate, any shape (..., 3)."""
    return points_mm + rng.normal(0.0, 1.0, size=points_mm.shape) * (sigma_um / UM_PER_MM)
