"""Rotations (Eq. 6), planes and their transport by the hexapod (Eq. 13), rigid fits. numpy only."""

from pipelines.geometry.planes import Plane, fit_plane, transport_plane
from pipelines.geometry.rotation import rotation_matrices

__all__ = ["Plane", "fit_plane", "rotation_matrices", "transport_plane"]
