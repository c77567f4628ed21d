"""The paper's pose grid (Section 5.1): the reference every plan is compared with.

A pose is a row (α_deg, β_deg, γ_deg, l_mm, m_mm, n_mm) in the order of method.md §2.
"""

import numpy as np
from numpy.typing import NDArray


def paper_pose_grid(
    rotation_step_deg: float = 0.3,
    rotation_limit_deg: float = 0.6,
    translation_step_mm: float = 0.1,
    translation_limit_mm: float = 1.0,
) -> NDArray[np.float64]:
    """The paper's design: tilts in 0.3° steps within ±0.6°, normal moves in 0.1 mm steps, ±1 mm.

    α and β run over the rotation grid, n over the translation grid; γ, l and m stay 0 (they do not
    change the reading of a flat plane when the pivot lies on the rotation axes). With the defaults
    that is 5 × 5 × 21 = 525 poses.

    Returns
    -------
    array, shape (n_poses, 6)
        (α_deg, β_deg, γ_deg, l_mm, m_mm, n_mm).
    """
    tilts = _symmetric_grid(rotation_step_deg, rotation_limit_deg)
    moves = _symmetric_grid(translation_step_mm, translation_limit_mm)
    alpha, beta, n = np.meshgrid(tilts, tilts, moves, indexing="ij")
    zeros = np.zeros(alpha.size)
    return np.column_stack([alpha.ravel(), beta.ravel(), zeros, zeros, zeros, n.ravel()])


def _symmetric_grid(step: float, limit: float) -> NDArray[np.float64]:
    count = round(limit / step)
    return step * np.arange(-count, count + 1, dtype=np.float64)
