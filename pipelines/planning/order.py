"""A pose order that keeps hexapod moves short: greedy nearest neighbour, then 2-opt.

The cost of a move between poses is √(‖ΔT‖² + (L Δθ)²) [mm], ΔT the change of (l, m, n) [mm],
Δθ the change of (α, β, γ) [rad] and L = MOVE_LEVER_MM, the lever that turns a rotation into
leg strokes of comparable size. The tour starts at the home pose (all zero) and does not return.
Pure numpy.
"""

import numpy as np
from numpy.typing import NDArray

MOVE_LEVER_MM = 200.0


def _scaled(poses: NDArray[np.float64]) -> NDArray[np.float64]:
    scaled = poses.astype(np.float64, copy=True)
    scaled[:, :3] = np.radians(scaled[:, :3]) * MOVE_LEVER_MM
    return scaled


def move_lengths_mm(poses: NDArray[np.float64]) -> NDArray[np.float64]:
    """Cost of each move along the given order, starting from home, shape (n,) [mm]."""
    scaled = _scaled(poses)
    path = np.vstack([np.zeros((1, 6)), scaled])
    lengths: NDArray[np.float64] = np.linalg.norm(np.diff(path, axis=0), axis=1)
    return lengths


def short_tour(poses: NDArray[np.float64], max_passes: int = 10) -> NDArray[np.int64]:
    """Order of distinct poses (n, 6) for short moves: nearest neighbour from home + 2-opt."""
    n = poses.shape[0]
    if n <= 2:
        return np.arange(n, dtype=np.int64)
    points = np.vstack([np.zeros((1, 6)), _scaled(poses)])  # node 0 = home
    squared = np.einsum("ij,ij->i", points, points)
    distance = np.sqrt(
        np.maximum(squared[:, np.newaxis] + squared[np.newaxis, :] - 2.0 * points @ points.T, 0.0)
    )
    # Greedy nearest neighbour from home.
    path = np.empty(n + 1, dtype=np.int64)
    path[0] = 0
    free = np.ones(n + 1, dtype=bool)
    free[0] = False
    for step in range(1, n + 1):
        row = np.where(free, distance[path[step - 1]], np.inf)
        path[step] = int(np.argmin(row))
        free[path[step]] = False
    # 2-opt on the open path: reverse path[i : j + 1] when
    # d(p[i−1], p[i]) + d(p[j], p[j+1]) > d(p[i−1], p[j]) + d(p[i], p[j+1]) (no edge after j = n).
    for _ in range(max_passes):
        improved = False
        for i in range(1, n):
            ends = path[i : n + 1]
            following = np.append(path[i + 1 : n + 1], -1)
            has_next = following >= 0
            nxt = np.where(has_next, following, 0)
            old = distance[path[i - 1], path[i]] + np.where(has_next, distance[ends, nxt], 0.0)
            new = distance[path[i - 1], ends] + np.where(has_next, distance[path[i], nxt], 0.0)
            gain = old - new
            gain[0] = 0.0
            j_local = int(np.argmax(gain))
            if gain[j_local] > 1e-9:
                j = i + j_local
                path[i : j + 1] = path[i : j + 1][::-1].copy()
                improved = True
        if not improved:
            break
    order: NDArray[np.int64] = path[1:] - 1
    return order
