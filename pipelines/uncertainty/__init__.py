"""Uncertainty of every result (GUM, JCGM 100; JCGM 101 for the Monte Carlo check).

Pure numpy/scipy: no files, no polars, no prefect.

- :mod:`pipelines.geometry.covariance` (below calibration, re-exported here) — the Type A
  sandwich covariance of an M-estimator and the linear propagation C_y = S C_x Sᵀ (JCGM 100 §5,
  JCGM 102 §6).
- :mod:`.jacobian` — the 5-DOF point-to-plane Jacobian of Eq. 15, shared with the calibration.
"""

from pipelines.geometry.covariance import propagate, sandwich_covariance
from pipelines.uncertainty.jacobian import point_to_plane_jacobian

__all__ = ["point_to_plane_jacobian", "propagate", "sandwich_covariance"]
