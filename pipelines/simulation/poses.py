"""Pose designs for the hexapod: the paper's grid (Section 5.1) and random designs.

A pose is a row (α_deg, β_deg, γ_deg, l_mm, m_mm, n_mm) in the order of method.md §2.
"""

import numpy as np
from numpy.typing import NDArray

from pipelines.planning.grid import paper_pose_grid

__all__ = ["paper_pose_grid", "random_pose_design"]


def random_pose_design(
    n_poses: int,
    rng: np.random.Generator,
    rotation_limit_deg: float = 0.6,
    translation_limit_mm: float = 1.0,
) -> NDArray[np.float64]:
    """Uniformly random poses in the same box as the paper's grid, all six axes moving."""
    rotations = rng.uniform(-rotation_limit_deg, rotation_limit_deg, size=(n_poses, 3))
    translations = rng.uniform(-translation_limit_mm, translation_limit_mm, size=(n_poses, 3))
    return np.column_stack([rotations, translations])
