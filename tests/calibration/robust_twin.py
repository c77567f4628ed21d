"""One sensor's calibration samples with the systematic errors of issue 10, for the robust tests.

A design with large tilts, generated directly (the planner is issue 9's): α, β, γ uniform within
±ROTATION_LIMIT_DEG, l, m within ±1 mm, and n chosen so that the nominal reading is uniform over
the measurable window. The truth is the paper's first sensor of Table 2 (CPCS); the plane is
+Z at pose 0, placed so pose 0 reads mid-range; CMM points on a 9 × 9 grid of ±50 mm.
"""

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pipelines.calibration.robust import Geometry
from pipelines.calibration.surface import fit_surface
from pipelines.geometry import Plane, fit_plane
from pipelines.geometry.planes import transport_plane
from pipelines.geometry.rotation import rotation_matrices
from pipelines.simulation.instruments import probe_output_mm, surface_readings_mm
from pipelines.simulation.systematic import glitch_offsets_mm, make_plane_form

ORIGIN_MM = np.array([18.351, -132.296, 131.764])
DIRECTION = np.array([-0.001, 0.307, -0.949]) / np.linalg.norm([-0.001, 0.307, -0.949])
PROBE_RANGE_MM = (0.0, 4.0)
WINDOW_MM = (0.4, 3.6)
ROTATION_LIMIT_DEG = 3.0
PATCH_HALF_MM = 50.0
PATCH_POINTS = 9  # per side: 9 × 9 CMM points of the plane


@dataclass(frozen=True)
class Samples:
    normals: NDArray[np.float64]
    offsets_mm: NDArray[np.float64]
    delta_mm: NDArray[np.float64]
    geometry: Geometry  # with the surface fitted to the CMM points (None when form is off)
    flat_geometry: Geometry
    glitched: NDArray[np.bool_]
    points_mm: NDArray[np.float64]
    plane: Plane


def large_tilt_samples(
    seed: int,
    *,
    n_poses: int = 400,
    nonlinearity_um: float = 0.0,
    form_um: float = 0.0,
    sigma_um: float = 2.0,
    glitch_fraction: float = 0.0,
    cmm_sigma_um: float = 0.3,
    rotation_limit_deg: float = ROTATION_LIMIT_DEG,
    translate_normal: bool = True,
) -> Samples:
    rng = np.random.default_rng(seed)
    normal0 = np.array([0.0, 0.0, 1.0])
    spot = ORIGIN_MM + 2.0 * DIRECTION
    true_plane = Plane(normal0, float(-normal0 @ spot))
    e1, e2 = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    form = make_plane_form(rng, form_um, spot, (e1, e2), PATCH_HALF_MM) if form_um else None
    grid = np.linspace(-PATCH_HALF_MM, PATCH_HALF_MM, PATCH_POINTS)
    u, v = (g.ravel() for g in np.meshgrid(grid, grid, indexing="ij"))
    points = spot + u[:, None] * e1 + v[:, None] * e2
    if form is not None:
        points = points + form.height_mm(points)[:, None] * normal0
    points = points + rng.normal(0.0, cmm_sigma_um * 1e-3, size=points.shape)
    angles = rng.uniform(-rotation_limit_deg, rotation_limit_deg, size=(n_poses, 3))
    rotations = rotation_matrices(np.deg2rad(angles))
    moves = np.zeros((n_poses, 3))
    moves[:, :2] = rng.uniform(-1.0, 1.0, size=(n_poses, 2))
    target = rng.uniform(WINDOW_MM[0] + 0.05, WINDOW_MM[1] - 0.05, size=n_poses)
    normals = rotations @ normal0
    base = true_plane.offset_mm - np.einsum("ij,ij->i", normals, moves)
    if translate_normal:  # n so that the flat plane reads the target
        moves[:, 2] = (base + normals @ ORIGIN_MM + target * (normals @ DIRECTION)) / normals[:, 2]
    true_delta = surface_readings_mm(
        ORIGIN_MM, DIRECTION, true_plane, rotations, moves, np.zeros(3), form
    )
    delta = probe_output_mm(
        true_delta,
        rng,
        sigma_um=sigma_um,
        nonlinearity_um=nonlinearity_um,
        nonlinearity_phase_rad=0.0,
        probe_range_mm=PROBE_RANGE_MM,
        saturation=False,
        nonlinearity_shape="cubic",
    )
    glitched = np.zeros(n_poses, dtype=bool)
    if glitch_fraction:
        offsets, glitched = glitch_offsets_mm(
            n_poses, rng, fraction=glitch_fraction, range_um=(50.0, 300.0)
        )
        delta = delta + offsets
    plane = fit_plane(points)
    if plane.normal @ normal0 < 0:
        plane = Plane(-plane.normal, -plane.offset_mm)
    fit_normals, fit_offsets = transport_plane(plane, rotations, moves, np.zeros(3))
    surface = fit_surface(points, plane) if form_um else None
    return Samples(
        normals=fit_normals,
        offsets_mm=fit_offsets,
        delta_mm=delta,
        geometry=Geometry(rotations, moves, np.zeros(3), surface),
        flat_geometry=Geometry(rotations, moves, np.zeros(3), None),
        glitched=glitched,
        points_mm=points,
        plane=plane,
    )


def errors(
    origin_mm: NDArray[np.float64], direction: NDArray[np.float64]
) -> tuple[NDArray[np.float64], float]:
    """O error per axis [µm] and the angle of t to the truth [deg]."""
    angle = float(np.degrees(np.arccos(np.clip(direction @ DIRECTION, -1.0, 1.0))))
    return (origin_mm - ORIGIN_MM) * 1e3, angle
