"""Known-truth sensors, a small simulator of the paper's error budget, and an independent solver
of the constrained least-squares problem, shared by the calibration tests (imported by name: the
conftest beside this file puts this folder on sys.path, as --import-mode=importlib does not)."""

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import brentq

from pipelines.calibration import pose_planes
from pipelines.geometry.planes import Plane
from pipelines.geometry.rotation import rotation_matrices
from pipelines.simulation.forward import exact_readings_mm

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Sensor:
    """A sensor's true extrinsics and a calibration plane whose readings sit mid-range (≈ 2 mm)."""

    name: str
    origin_mm: Array
    direction: Array

    @property
    def plane0(self) -> Plane:
        # Horizontal plane 2 mm down the beam from O: δ ≈ 2 mm at pose 0 (mid-range of 0–4 mm).
        hit_mm = self.origin_mm + 2.0 * self.direction
        return Plane.from_coefficients([0.0, 0.0, 1.0], -hit_mm[2])


def _unit(vector: list[float]) -> Array:
    array = np.asarray(vector, dtype=np.float64)
    return array / np.linalg.norm(array)


SENSORS = {
    # The paper's Table 2 sensor.
    "table2": Sensor(
        "table2", np.array([18.351, -132.296, 131.764]), _unit([-0.001, 0.307, -0.949])
    ),
    "tilted": Sensor("tilted", np.array([-45.0, 60.0, 140.0]), _unit([0.2, -0.1, -0.97])),
    # Exactly along −Z: the tangent basis at a pole.
    "vertical": Sensor("vertical", np.array([3.0, 4.0, 95.0]), np.array([0.0, 0.0, -1.0])),
}


@dataclass(frozen=True)
class ErrorBudget:
    """Error sources of the paper's set-up (Section 5; all standard deviations unless named)."""

    sensor_noise_mm: float = 0.0  # KD2306 repeatability class: a few µm
    pose_angle_rad: float = 0.0  # PI H-811 repeatability: 3 µrad
    pose_translation_mm: float = 0.0  # 0.15 µm
    nonlinearity_mm: float = 0.0  # amplitude of a smooth reading error over the 4 mm range
    flatness_mm: float = 0.0  # amplitude of the plane's form error (< 3 µm peak to valley)


PAPER_BUDGET = ErrorBudget(2e-3, 3e-6, 1.5e-4, 2e-3, 1.5e-3)


def simulate(
    sensor: Sensor,
    poses: Array,
    rng: np.random.Generator,
    budget: ErrorBudget = ErrorBudget(),
    pivot_mm: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> tuple[Array, Array, Array]:
    """Commanded planes and measured readings for rows (α°, β°, γ°, l, m, n mm) of poses.

    The readings come from the *actual* poses (commanded + hexapod noise), a non-flat plane, a
    non-linear noisy sensor; the planes returned are the commanded ones, as a calibration sees.
    """
    plane0 = sensor.plane0
    normals, offsets = pose_planes(plane0, poses[:, :3], poses[:, 3:], pivot_mm)
    count = poses.shape[0]
    actual_angles = poses[:, :3] + np.degrees(rng.normal(0, budget.pose_angle_rad, (count, 3)))
    actual_moves = poses[:, 3:] + rng.normal(0, budget.pose_translation_mm, (count, 3))
    true_normals, true_offsets = pose_planes(plane0, actual_angles, actual_moves, pivot_mm)
    delta = exact_readings_mm(sensor.origin_mm, sensor.direction, true_normals, true_offsets)
    if budget.flatness_mm:
        # Form error h(q) along +n at the hit point q, in plane-0 coordinates: n·p + d = h.
        hit = sensor.origin_mm + delta[:, None] * sensor.direction
        pivot = np.asarray(pivot_mm)
        rotations = rotation_matrices(np.radians(actual_angles))
        local = np.einsum("pji,pj->pi", rotations, hit - pivot - actual_moves) + pivot
        form = budget.flatness_mm * np.sin(local[:, 0] / 7.0) * np.cos(local[:, 1] / 5.0)
        delta = delta + form / (true_normals @ sensor.direction)
    delta = delta + budget.nonlinearity_mm * np.sin(np.pi * delta / 4.0)
    delta = delta + rng.normal(0, budget.sensor_noise_mm, count)
    return normals, offsets, delta


def constrained_least_squares(
    normals: Array, offsets_mm: Array, delta_mm: Array
) -> tuple[Array, Array]:
    """min ‖A s + d‖² subject to ‖t‖ = 1, s = (O, t), A = [n_i, δ_i n_i] — solved without LM.

    O is eliminated by a QR projection, leaving min ‖C t + e‖² on the unit sphere. Its Lagrange
    condition (CᵀC − μ I) t = −Cᵀe with the global minimum at μ < λ_min(CᵀC) gives the secular
    equation Σ q_k² / (λ_k − μ)² = 1 (q = Vᵀ Cᵀ e), solved for ν = λ_min − μ > 0 by a 1-D root
    find in log ν.
    """
    origin_block = normals
    direction_block = delta_mm[:, None] * normals
    q_factor, r_factor = np.linalg.qr(origin_block)
    projected = direction_block - q_factor @ (q_factor.T @ direction_block)
    rest = offsets_mm - q_factor @ (q_factor.T @ offsets_mm)
    eigenvalues, vectors = np.linalg.eigh(projected.T @ projected)
    q = vectors.T @ (projected.T @ rest)
    shifted = eigenvalues - eigenvalues[0]

    def secular(log_nu: float) -> float:
        return float(np.sum((q / (shifted + np.exp(log_nu))) ** 2) - 1.0)

    upper = np.log(np.linalg.norm(q))  # ν = ‖q‖ makes every term ≤ q_k² / ‖q‖²: φ ≤ 0
    lower = upper - 200.0
    log_nu = brentq(secular, lower, upper, xtol=1e-15, rtol=1e-15, maxiter=500)
    direction = -vectors @ (q / (shifted + np.exp(log_nu)))
    direction /= np.linalg.norm(direction)
    origin = -np.linalg.solve(r_factor, q_factor.T @ (direction_block @ direction + offsets_mm))
    return origin, direction


def angle_deg(first: Array, second: Array) -> float:
    """Angle between two directions, accurate at small angles (atan2 of |a×b| and a·b) [deg]."""
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(first, second)), first @ second)))
