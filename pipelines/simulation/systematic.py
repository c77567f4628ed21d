"""Systematic error sources of the twin: cubic non-linearity, plane form, glitches, blunders.

Every source is off at its default (amplitude or fraction 0), and none draws a random number
when it is off, so existing scenarios stay byte-identical.

- Cubic non-linearity: e(u) = A (u³ − 3u/5) / (2/5), u = 2 (δ − δ_mid) / (r1 − r0) ∈ [−1, 1].
  u³ − 3u/5 is what is left of u³ after its least-squares straight line over the range (slope
  ∫u⁴/∫u² = 3/5), so e has zero mean and zero slope over the range, e(δ_mid) = 0 and |e| ≤ A
  with e(r0) = −A, e(r1) = +A: a vendor's "linearity ±A" (±0.25 % FS = ±10 µm over 4 mm).
- Plane form: a smooth bivariate polynomial of degrees 2 and 3 in the plane's own frame (axes
  e1, e2 in the plane at pose 0, about a centre near the beam's spot), scaled to a peak |h| of A
  over the CMM's patch. Degrees 0 and 1 are left out: they are a plane, which the CMM fit absorbs.
- Glitches: a fraction of readings offset by ± U(a, b) µm (probe spikes, EMI).
- Blunder datum hole: one hole's tracker reading displaced by a fixed length in a random
  direction at every station (a mis-seated target).
"""

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

UM_PER_MM = 1000.0
#: Monomials (a, b) of u^a v^b in the plane-form polynomial.
FORM_MONOMIALS: tuple[tuple[int, int], ...] = (
    (2, 0),
    (1, 1),
    (0, 2),
    (3, 0),
    (2, 1),
    (1, 2),
    (0, 3),
)
#: Seeded centre of the form polynomial: uniform within ± this of the beam's spot [mm].
FORM_CENTRE_SPREAD_MM = 20.0


def cubic_nonlinearity_mm(
    delta_mm: NDArray[np.float64], *, amplitude_um: float, probe_range_mm: tuple[float, float]
) -> NDArray[np.float64]:
    """e(δ) = A (u³ − 3u/5) / (2/5), u = 2 (δ − δ_mid) / (r1 − r0) [mm] (module docstring)."""
    low, high = probe_range_mm
    u = (2.0 * delta_mm - (low + high)) / (high - low)
    return np.asarray((amplitude_um / UM_PER_MM) * (u**3 - 0.6 * u) / 0.4)


@dataclass(frozen=True)
class PlaneForm:
    """Smooth form error of one station's plane: h = Σ c_ab (u/s)^a (v/s)^b along the normal.

    u = (p − centre) · e1, v = (p − centre) · e2 for a point p at pose 0 (CPCS), s the scale.

    Attributes
    ----------
    centre_mm : tuple of float
        Centre of the polynomial in CPCS at pose 0 [mm].
    axes : tuple of tuple of float
        e1, e2: orthonormal in-plane axes [-].
    scale_mm : float
        s [mm].
    coefficients_mm : tuple of float
        c_ab for FORM_MONOMIALS [mm].
    """

    centre_mm: tuple[float, float, float]
    axes: tuple[tuple[float, float, float], tuple[float, float, float]]
    scale_mm: float
    coefficients_mm: tuple[float, ...]

    @classmethod
    def from_truth(cls, entry: dict[str, Any]) -> "PlaneForm":
        """Rebuild from its truth.json entry (dataclasses.asdict of a PlaneForm)."""
        c, (e1, e2) = entry["centre_mm"], entry["axes"]
        return cls(
            centre_mm=(float(c[0]), float(c[1]), float(c[2])),
            axes=(
                (float(e1[0]), float(e1[1]), float(e1[2])),
                (float(e2[0]), float(e2[1]), float(e2[2])),
            ),
            scale_mm=float(entry["scale_mm"]),
            coefficients_mm=tuple(float(v) for v in entry["coefficients_mm"]),
        )

    @property
    def is_flat(self) -> bool:
        """Whether h ≡ 0."""
        return not any(self.coefficients_mm)

    def height_mm(self, points_body_mm: NDArray[np.float64]) -> NDArray[np.float64]:
        """h at body points of shape (..., 3) [mm] → shape (...) [mm]."""
        relative = points_body_mm - np.asarray(self.centre_mm)
        u = relative @ np.asarray(self.axes[0]) / self.scale_mm
        v = relative @ np.asarray(self.axes[1]) / self.scale_mm
        height = np.zeros(u.shape)
        for (a, b), c in zip(FORM_MONOMIALS, self.coefficients_mm, strict=True):
            height = height + c * u**a * v**b
        return height


def make_plane_form(
    rng: np.random.Generator,
    amplitude_um: float,
    spot_mm: NDArray[np.float64],
    axes: tuple[NDArray[np.float64], NDArray[np.float64]],
    half_size_mm: float,
) -> PlaneForm:
    """A seeded form of peak |h| = amplitude over the patch spot ± half_size along e1, e2."""
    centre = spot_mm + rng.uniform(
        -FORM_CENTRE_SPREAD_MM, FORM_CENTRE_SPREAD_MM, size=2
    ) @ np.stack(axes)
    raw = PlaneForm(
        centre_mm=(float(centre[0]), float(centre[1]), float(centre[2])),
        axes=(
            (float(axes[0][0]), float(axes[0][1]), float(axes[0][2])),
            (float(axes[1][0]), float(axes[1][1]), float(axes[1][2])),
        ),
        scale_mm=half_size_mm,
        coefficients_mm=tuple(float(c) for c in rng.normal(0.0, 1.0, size=len(FORM_MONOMIALS))),
    )
    grid = np.linspace(-half_size_mm, half_size_mm, 41)
    u, v = (g.ravel() for g in np.meshgrid(grid, grid, indexing="ij"))
    patch = spot_mm + u[:, None] * axes[0] + v[:, None] * axes[1]
    peak = float(np.max(np.abs(raw.height_mm(patch))))
    factor = amplitude_um / UM_PER_MM / peak
    return PlaneForm(
        centre_mm=raw.centre_mm,
        axes=raw.axes,
        scale_mm=raw.scale_mm,
        coefficients_mm=tuple(c * factor for c in raw.coefficients_mm),
    )


def glitch_offsets_mm(
    n_samples: int, rng: np.random.Generator, *, fraction: float, range_um: tuple[float, float]
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Offsets ± U(a, b) µm on a random fraction of n readings, and the mask of glitched ones."""
    mask = rng.random(n_samples) < fraction
    sizes = rng.uniform(range_um[0], range_um[1], size=n_samples)
    signs = np.where(rng.random(n_samples) < 0.5, -1.0, 1.0)
    return np.where(mask, signs * sizes / UM_PER_MM, 0.0), mask


def blunder_offset_mm(rng: np.random.Generator, length_mm: float) -> NDArray[np.float64]:
    """A displacement of the given length in a uniformly random direction, shape (3,) [mm]."""
    direction = rng.normal(0.0, 1.0, size=3)
    return np.asarray(length_mm * direction / np.linalg.norm(direction))


@dataclass(frozen=True)
class SurfaceSum:
    """The real surface error of a station: the sum of two height models along the normal."""

    first: "HeightModel"
    second: "HeightModel"

    @property
    def is_flat(self) -> bool:
        """Whether both parts are flat."""
        return self.first.is_flat and self.second.is_flat

    def height_mm(self, points_body_mm: NDArray[np.float64]) -> NDArray[np.float64]:
        """Sum of the parts' heights at body points (..., 3) [mm]."""
        return np.asarray(
            self.first.height_mm(points_body_mm) + self.second.height_mm(points_body_mm)
        )


class HeightModel(Protocol):
    """Anything with a height along the normal (Flatness, PlaneForm, SurfaceSum)."""

    @property
    def is_flat(self) -> bool:
        """Whether the height is zero everywhere."""
        ...

    def height_mm(self, points_body_mm: NDArray[np.float64]) -> NDArray[np.float64]:
        """Height at body points (..., 3) [mm]."""
        ...
