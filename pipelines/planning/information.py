"""Fisher information of a pose set for the 5-DOF point-to-plane model, and predicted SDs.

The model is Eq. 15, f_i = n_i · (O + δ_i t) + d_i, with the five degrees of freedom of
pipelines/calibration/constraint.py: O (3) and a tangent-plane step u (2) of t, so the Jacobian
row of sample i is j_i = [n_i, δ_i n_iᵀ B] (B = tangent_basis(t)). With independent errors of
variance σ_i² on f_i the Fisher information is

    F = Σ_i j_i j_iᵀ / σ_i² = Eᵀ (Σ_i a_i a_iᵀ / σ_i²) E,

    a_i = [n_i, δ_i n_i],  E = blockdiag(I, B)

(the moment matrix of ConstraintSystem, weighted), and the Cramér–Rao bound of (O, t) is
E F⁻¹ Eᵀ. σ_i² has three parts (method.md §1–2):

- reading noise σ_δ along the beam moves the point by σ_δ t, so f by (n_i · t) σ_δ;
- hexapod translation noise σ_T per axis moves the plane by n_i · τ: variance σ_T²;
- hexapod rotation noise σ_R per axis about the pivot c moves the plane at the beam point P by
  ω × (P − c): variance σ_R² ‖(P − c) × n_i‖².

Pure numpy.
"""

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.calibration.constraint import ConstraintSystem, expansion

UM_PER_MM = 1000.0


@dataclass(frozen=True)
class NoiseModel:
    """Random errors per sample that the design sees (standard deviations).

    Attributes
    ----------
    reading_sigma_um : float
        σ of the sensor reading [µm] (the twin's default: 2 µm).
    translation_sigma_um : float
        σ per axis of the hexapod translation about the commanded one [µm].
    rotation_sigma_urad : float
        σ per axis of the hexapod rotation about the commanded one [µrad].
    """

    reading_sigma_um: float = 2.0
    translation_sigma_um: float = 0.15
    rotation_sigma_urad: float = 3.0

    def __post_init__(self) -> None:
        for name in ("reading_sigma_um", "translation_sigma_um", "rotation_sigma_urad"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0.0:
                raise ValueError(f"{name} must be finite and ≥ 0, got {value}")
        if self.reading_sigma_um == 0.0 and self.translation_sigma_um == 0.0:
            raise ValueError("reading_sigma_um and translation_sigma_um are both 0: no noise")


@dataclass(frozen=True)
class PredictedPrecision:
    """Cramér–Rao bound of one calibration run of a design.

    Attributes
    ----------
    sd_origin_um : array, shape (3,)
        Predicted standard deviation of O per CPCS axis [µm].
    sd_direction_deg : float
        Predicted RMS angle of t about the truth [°] (√ trace of its covariance, as
        CalibrationResult.sd_direction_deg).
    sd_across_um : float
        RMS of the O SD across the beam [µm]: √(trace(Cov O) − tᵀ Cov O t).
    covariance : array, shape (6, 6)
        Covariance of (O, t) [mm², mm, -].
    n_samples : int
        Samples of the run.
    """

    sd_origin_um: NDArray[np.float64]
    sd_direction_deg: float
    sd_across_um: float
    covariance: NDArray[np.float64]
    n_samples: int

    def as_dict(self) -> dict[str, float | int]:
        """JSON-ready figures (µm, °)."""
        return {
            "n_samples": self.n_samples,
            "sd_o_x_um": float(self.sd_origin_um[0]),
            "sd_o_y_um": float(self.sd_origin_um[1]),
            "sd_o_z_um": float(self.sd_origin_um[2]),
            "sd_o_across_um": self.sd_across_um,
            "sd_t_deg": self.sd_direction_deg,
        }


def sample_variances_mm2(
    normals: NDArray[np.float64],
    delta_mm: NDArray[np.float64],
    origin_mm: NDArray[np.float64],
    direction: NDArray[np.float64],
    pivot_mm: ArrayLike,
    noise: NoiseModel,
) -> NDArray[np.float64]:
    """σ_i² of f_i per sample [mm²] (module docstring), shape (n,)."""
    pivot = np.asarray(pivot_mm, dtype=np.float64).reshape(3)
    along = normals @ direction
    points = origin_mm + delta_mm[:, np.newaxis] * direction  # Eq. 4
    lever = np.cross(points - pivot, normals)
    reading = (noise.reading_sigma_um / UM_PER_MM) ** 2 * along**2
    translation = (noise.translation_sigma_um / UM_PER_MM) ** 2
    rotation = (noise.rotation_sigma_urad * 1e-6) ** 2 * np.einsum("ij,ij->i", lever, lever)
    variances: NDArray[np.float64] = reading + translation + rotation
    return variances


def information_rows(
    normals: NDArray[np.float64], delta_mm: NDArray[np.float64], direction: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Jacobian rows j_i = [n_i, δ_i n_iᵀ B] of the 5-DOF model, shape (n, 5)."""
    basis = expansion(direction)[3:, 3:]  # B, (3, 2)
    rows = np.empty((normals.shape[0], 5))
    rows[:, :3] = normals
    rows[:, 3:] = delta_mm[:, np.newaxis] * (normals @ basis)
    return rows


def fisher_information(
    normals: NDArray[np.float64],
    delta_mm: NDArray[np.float64],
    origin_mm: ArrayLike,
    direction: ArrayLike,
    *,
    pivot_mm: ArrayLike = (0.0, 0.0, 0.0),
    noise: NoiseModel | None = None,
    counts: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """F = Eᵀ (Σ_i c_i a_i a_iᵀ / σ_i²) E of the 5-DOF model, shape (5, 5) [1/mm², …].

    Built from ConstraintSystem.moment_matrix (the calibration's own normal equations) with
    weights c_i / σ_i²; `counts` c_i (default 1) lets one row stand for repeated samples.
    """
    origin = np.asarray(origin_mm, dtype=np.float64).reshape(3)
    t = np.asarray(direction, dtype=np.float64).reshape(3)
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    delta = np.asarray(delta_mm, dtype=np.float64).reshape(-1)
    if delta.shape[0] != normals.shape[0]:
        raise ValueError(f"delta_mm has {delta.shape[0]} samples, normals {normals.shape[0]}")
    variances = sample_variances_mm2(normals, delta, origin, t, pivot_mm, noise or NoiseModel())
    weights = 1.0 / variances
    if counts is not None:
        weights = weights * np.asarray(counts, dtype=np.float64).reshape(-1)
    system = ConstraintSystem.build(normals, np.zeros(delta.shape[0]), delta)
    moments = system.moment_matrix(weights)
    jacobian_map = expansion(t)
    information: NDArray[np.float64] = jacobian_map.T @ moments @ jacobian_map
    return information


def predicted_precision(
    information: NDArray[np.float64], direction: ArrayLike, n_samples: int
) -> PredictedPrecision:
    """The Cramér–Rao bound E F⁻¹ Eᵀ of (O, t) as SDs; inf when F is singular."""
    t = np.asarray(direction, dtype=np.float64).reshape(3)
    jacobian_map = expansion(t)
    try:
        scale = np.sqrt(np.diag(information))
        if np.any(scale <= 0.0):
            raise np.linalg.LinAlgError("zero column")
        scaled = information / np.outer(scale, scale)
        if np.linalg.cond(scaled) > 1e12:
            raise np.linalg.LinAlgError("singular")
        covariance5 = np.linalg.inv(scaled) / np.outer(scale, scale)
    except np.linalg.LinAlgError:
        covariance = np.full((6, 6), np.inf)
        return PredictedPrecision(
            np.full(3, np.inf), float("inf"), float("inf"), covariance, n_samples
        )
    covariance = jacobian_map @ covariance5 @ jacobian_map.T
    origin_block = covariance[:3, :3]
    across = float(np.trace(origin_block) - t @ origin_block @ t)
    return PredictedPrecision(
        sd_origin_um=np.sqrt(np.diag(origin_block)) * UM_PER_MM,
        sd_direction_deg=float(np.degrees(np.sqrt(np.trace(covariance[3:, 3:])))),
        sd_across_um=float(np.sqrt(max(across, 0.0))) * UM_PER_MM,
        covariance=covariance,
        n_samples=n_samples,
    )


def characteristic_columns(
    delta_mm: NDArray[np.float64],
    along: NDArray[np.float64],
    centre_mm: float,
    order: int,
) -> NDArray[np.float64]:
    """Jacobian columns ∂f_i/∂c_k = (δ_i − δ_c)^k (n_i · t), k = 1..order, shape (n, order).

    The characteristic of the robust method (calibration/characteristic.py; planning/criterion.py).
    """
    offset = (delta_mm - centre_mm)[:, np.newaxis]
    exponents = np.arange(1, order + 1)[np.newaxis, :]
    columns: NDArray[np.float64] = offset**exponents * along[:, np.newaxis]
    return columns


def marginal_information(information: NDArray[np.float64], keep: int = 5) -> NDArray[np.float64]:
    """The information of the first `keep` parameters with the others marginalised.

    Schur complement F_aa − F_ab F_bb⁻¹ F_ba (the inverse of the leading block of F⁻¹); the
    nuisance block F_bb is column-scaled before it is solved. A singular F_bb (a characteristic
    the design cannot identify) gives a zero matrix, so predicted_precision reports inf.
    """
    if information.shape[0] == keep:
        return information
    a = information[:keep, :keep]
    b = information[:keep, keep:]
    nuisance = information[keep:, keep:]
    scale = np.sqrt(np.diag(nuisance))
    if np.any(~(scale > 0.0)):
        return np.zeros((keep, keep))
    scaled = nuisance / np.outer(scale, scale)
    if np.linalg.cond(scaled) > 1e12:
        return np.zeros((keep, keep))
    solved = np.linalg.solve(scaled, (b / scale).T) / scale[:, np.newaxis]
    marginal: NDArray[np.float64] = a - b @ solved
    return marginal
