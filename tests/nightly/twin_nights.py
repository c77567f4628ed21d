"""The twin's error budget of the nightly drift tests: quiet enough that a 30 µm move of a
station (or 8 µm of a mount) stands far outside the night-to-night u."""

from __future__ import annotations

import dataclasses

from pipelines import simulation

QUIET_NIGHT_ERRORS = dataclasses.replace(
    simulation.ErrorBudget(),
    sensor_sigma_um=0.1,
    pose_translation_sigma_um=0.05,
    pose_rotation_sigma_urad=1.0,
    cmm_sigma_um=0.2,
    nonlinearity_um=0.0,
    flatness_pv_um=0.0,
    saturation=False,
    tracker_mpe_um=(1.0, 0.5),
)
