"""A small simulator with only declared error sources, for coverage tests of the budget.

Reading noise (Type A), hexapod pose noise per pose (shared by that pose's samples), and a CMM
error of the pose-0 plane (tilts about the calibration spot and a shift along the normal) drawn
from the declared standard uncertainties: the truth is known, so coverage can be counted.
"""

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pipelines.calibration import calibrate, tangent_basis
from pipelines.calibration.poses import pose_planes
from pipelines.calibration.result import CalibrationResult, Method
from pipelines.geometry.planes import Plane
from pipelines.geometry.rigid import RigidTransform
from pipelines.registration import Registration
from pipelines.simulation.forward import exact_readings_mm
from pipelines.simulation.poses import random_pose_design
from pipelines.uncertainty.budget import Budget, RunGeometry, TypeBInputs, run_budget

Array = NDArray[np.float64]

ORIGIN_MM = np.array([18.351, -132.296, 131.764])
DIRECTION = np.array([-0.001, 0.307, -0.949]) / np.linalg.norm([-0.001, 0.307, -0.949])
READING_SIGMA_MM = 2e-3
INPUTS = TypeBInputs(
    hexapod_rotation_urad=20.0,
    hexapod_translation_um=1.0,
    plane_normal_urad=40.0,
    plane_offset_um=1.5,
)


@dataclass(frozen=True)
class Trial:
    result: CalibrationResult
    budget: Budget
    geometry: RunGeometry


def true_plane() -> Plane:
    spot = ORIGIN_MM + 2.0 * DIRECTION
    return Plane.from_coefficients([0.0, 0.0, 1.0], -spot[2])


def run_trial(
    rng: np.random.Generator,
    method: Method,
    *,
    poses: int = 60,
    samples_per_pose: int = 3,
    inputs: TypeBInputs = INPUTS,
) -> Trial:
    plane = true_plane()
    design = random_pose_design(poses, rng)
    logged = np.repeat(design, samples_per_pose, axis=0)
    u_rot = inputs.hexapod_rotation_urad * 1e-6
    u_tr = inputs.hexapod_translation_um * 1e-3
    actual = design + np.hstack(
        [np.degrees(rng.normal(0, u_rot, (poses, 3))), rng.normal(0, u_tr, (poses, 3))]
    )
    actual = np.repeat(actual, samples_per_pose, axis=0)
    true_normals, true_offsets = pose_planes(plane, actual[:, :3], actual[:, 3:])
    delta = exact_readings_mm(ORIGIN_MM, DIRECTION, true_normals, true_offsets)
    delta = delta + rng.normal(0, READING_SIGMA_MM, delta.shape)
    # The CMM's plane: tilted about the spot and shifted along n by the declared u.
    spot = ORIGIN_MM + 2.0 * DIRECTION
    basis = tangent_basis(plane.normal)
    tilt = rng.normal(0, inputs.plane_normal_urad * 1e-6, 2)
    normal = plane.normal + basis @ tilt
    normal /= np.linalg.norm(normal)
    shift = rng.normal(0, inputs.plane_offset_um * 1e-3)
    measured = Plane(normal=normal, offset_mm=float(-normal @ (spot + shift * plane.normal)))
    normals, offsets = pose_planes(measured, logged[:, :3], logged[:, 3:])
    result = calibrate(normals, offsets, delta, method=method)
    geometry = RunGeometry(
        plane0=measured,
        angles_deg=logged[:, :3],
        translations_mm=logged[:, 3:],
        pivot_mm=np.zeros(3),
        reading_window_mm=(0.0, 4.0),
    )
    return Trial(result, run_budget(result, geometry, inputs), geometry)


HOLES_CPCS_MM = np.array(
    [
        (-150.0, -200.0, 20.0),
        (150.0, -200.0, 35.0),
        (150.0, 200.0, 10.0),
        (-150.0, 200.0, 40.0),
        (0.0, 0.0, 80.0),
    ]
)
TRACKER_U_MM = 0.0216  # σ = (15 µm + 6 µm/m · 1.1 m) / 2 … the twin's tracker rule at ~4.7 m
CMM_POINT_MM = 1e-3


def true_transform() -> RigidTransform:
    from scipy.spatial.transform import Rotation

    from pipelines.geometry.rigid import RigidTransform

    rotation = Rotation.from_euler("zyx", [30.0, -4.0, 2.0], degrees=True).as_matrix()
    return RigidTransform(rotation=rotation, translation_mm=np.array([2500.0, -800.0, 1200.0]))


def register_trial(rng: np.random.Generator) -> Registration:
    from pipelines.registration import register_station

    truth = true_transform()
    cpcs = HOLES_CPCS_MM + rng.normal(0, CMM_POINT_MM, HOLES_CPCS_MM.shape)
    wcs = truth.apply_points(HOLES_CPCS_MM) + rng.normal(0, TRACKER_U_MM, HOLES_CPCS_MM.shape)
    return register_station(
        cpcs,
        wcs,
        hole_ids=[f"H{i}" for i in range(len(cpcs))],
        u_mm=np.full(len(cpcs), TRACKER_U_MM),
        u_cpcs_mm=CMM_POINT_MM,
    )
