"""The twin bench: a hexapod and the calibration stations of the digital twin, pose by pose.

The twin controller (gcs_server) holds one :class:`TwinBench`. A move draws where the platform
really goes (commanded pose + the hexapod's repeatability error, as ``simulate`` does); a read
gives what a sensor reports at that actual pose: the beam O + δ t meets the station's real
surface (Eq. 4 into Eq. 13, instruments.surface_readings_mm), plus non-linearity and noise.
The controller reports the commanded pose on ``POS?`` (its encoders are on target): the
repeatability error is what the controller cannot see, as on a real hexapod.

Axis order is PI's (X, Y, Z, U, V, W) = (l, m, n, α, β, γ) (planning/gcs.py).
"""

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pipelines.geometry.rotation import rotation_matrices
from pipelines.simulation import Scenario, station_truths
from pipelines.simulation.instruments import actual_poses, probe_output_mm, surface_readings_mm

AXES = ("X", "Y", "Z", "U", "V", "W")


def dataset_pose(xyzuvw: NDArray[np.float64]) -> NDArray[np.float64]:
    """(α, β, γ, l, m, n) from PI's (X, Y, Z, U, V, W); shape (..., 6) both."""
    return np.concatenate([xyzuvw[..., 3:], xyzuvw[..., :3]], axis=-1)


def pi_pose(pose: NDArray[np.float64]) -> NDArray[np.float64]:
    """PI's (X, Y, Z, U, V, W) from a dataset pose (α, β, γ, l, m, n); shape (..., 6) both."""
    return np.concatenate([pose[..., 3:], pose[..., :3]], axis=-1)


@dataclass(frozen=True)
class ActualPose:
    """Where the platform really is: rotations [rad] and translation [mm] (Eq. 6, Eq. 13)."""

    angles_rad: NDArray[np.float64]
    translation_mm: NDArray[np.float64]


class TwinBench:
    """The twin's hexapod and stations for one scenario and seed (module docstring).

    Parameters
    ----------
    scenario : Scenario
    seed : int
        The seed of the request the plan was made for: the same truths as ``simulate``.
    pivot_mm : array, shape (3,)
        The pivot the hexapod rotates about until ``SPI`` changes it.
    noise_seed : int
        Seed of the move and reading noise (independent of the truths).
    """

    def __init__(
        self, scenario: Scenario, seed: int, pivot_mm: NDArray[np.float64], noise_seed: int = 0
    ) -> None:
        self.scenario = scenario
        self.truths = station_truths(scenario, seed)
        self.sensor_ids = tuple(s.sensor_id for s in self.truths.sensors)
        self.pivot_mm = np.asarray(pivot_mm, dtype=np.float64).copy()
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, noise_seed, 19]))
        self.target = np.zeros(6)  # X Y Z U V W, commanded
        self.actual = ActualPose(np.zeros(3), np.zeros(3))

    def move(self, target_xyzuvw: NDArray[np.float64]) -> None:
        """Go to a commanded pose; the actual pose carries the repeatability error."""
        self.target = np.asarray(target_xyzuvw, dtype=np.float64).copy()
        pose = dataset_pose(self.target)[None]
        errors = self.scenario.errors
        angles, translations = actual_poses(
            pose[:, :3],
            pose[:, 3:],
            self.rng,
            rotation_sigma_urad=errors.pose_rotation_sigma_urad,
            translation_sigma_um=errors.pose_translation_sigma_um,
        )
        self.actual = ActualPose(angles[0], translations[0])

    def read_mm(self, channel: int) -> float:
        """The reading of sensor number ``channel`` (1-based, sensors.csv order) at the pose."""
        if not 1 <= channel <= len(self.sensor_ids):
            raise ValueError(f"channel {channel} is not 1 … {len(self.sensor_ids)}")
        k = channel - 1
        sensor = self.truths.sensors[k]
        true = surface_readings_mm(
            sensor.origin_cpcs_mm,
            sensor.direction_cpcs,
            self.truths.planes[k],
            rotation_matrices(self.actual.angles_rad[None]),  # Eq. 6
            self.actual.translation_mm[None],
            self.pivot_mm,
            self.truths.surfaces[k],
        )
        errors = self.scenario.errors
        reading = probe_output_mm(
            true,
            self.rng,
            sigma_um=errors.sensor_sigma_um,
            nonlinearity_um=errors.nonlinearity_um,
            nonlinearity_phase_rad=float(self.truths.phases_rad[k]),
            probe_range_mm=self.scenario.probe_range_mm,
            saturation=errors.saturation,
            nonlinearity_shape=errors.nonlinearity_shape,
        )
        return float(reading[0])
