"""Temperature compensation of a reading (method.md §9): a warming bracket moves the probe.

A bracket of length L (``lever_mm``, signed: positive when its expansion carries the probe
towards the target, along +t) with expansion coefficient α (``cte_per_k``) moves the probe by
α L ΔT along the beam, which changes the reading by −α L ΔT; the probe's own zero drifts by
z ΔT (``zero_drift_um_per_k``). Against the baseline stage, ΔT = T − T_ref, the reading change
from temperature and its correction are

    e_T = (−10³ α L + z) ΔT  [µm],   Δδ_corrected = Δδ − e_T                     (P7)

T_ref is the median probe temperature over the baseline stage; a stage's ΔT uses the median over
its settled window, a series sample's the probe temperature interpolated at its time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.monitoring.stages import Stage

#: Default standard uncertainty of a probe temperature difference ΔT [K].
DEFAULT_TEMPERATURE_U_K = 0.1


@dataclass(frozen=True)
class ThermalSensor:
    """A sensor's thermal model (sensors.csv temp_probe, cte_per_k, lever_mm,
    zero_drift_um_per_k)."""

    probe_id: str
    cte_per_k: float
    lever_mm: float
    zero_drift_um_per_k: float = 0.0

    @property
    def sensitivity_um_per_k(self) -> float:
        """c of (P7): the reading change per kelvin [µm/K]."""
        return -1e3 * self.cte_per_k * self.lever_mm + self.zero_drift_um_per_k


def thermal_offset_um(sensor: ThermalSensor, delta_t_k: ArrayLike) -> NDArray[np.float64]:
    """e_T of (P7) [µm] for temperature differences ΔT [K] (any shape)."""
    return np.asarray(sensor.sensitivity_um_per_k * np.asarray(delta_t_k, dtype=np.float64))


def _windows(
    time_s: NDArray[np.float64], stages: tuple[Stage, ...], settled_fraction: float
) -> list[NDArray[np.bool_]]:
    return [
        (time_s >= s.end_s - settled_fraction * (s.end_s - s.start_s)) & (time_s <= s.end_s)
        for s in stages
    ]


def stage_temperature_rise_k(
    time_s: ArrayLike,
    temp_c: ArrayLike,
    stages: tuple[Stage, ...],
    baseline_stage: str,
    settled_fraction: float,
) -> NDArray[np.float64]:
    """ΔT per stage: the settled window's median minus the baseline stage's median [K].

    NaN for a stage whose settled window holds no temperature sample.
    """
    time = np.asarray(time_s, dtype=np.float64)
    temp = np.asarray(temp_c, dtype=np.float64)
    names = [s.name for s in stages]
    base = stages[names.index(baseline_stage)]
    in_base = (time >= base.start_s) & (time <= base.end_s)
    if not np.any(in_base):
        return np.full(len(stages), np.nan)
    reference = float(np.median(temp[in_base]))
    return np.array(
        [
            float(np.median(temp[w])) - reference if np.any(w) else np.nan
            for w in _windows(time, stages, settled_fraction)
        ]
    )


def series_temperature_rise_k(
    sample_time_s: ArrayLike,
    time_s: ArrayLike,
    temp_c: ArrayLike,
    stages: tuple[Stage, ...],
    baseline_stage: str,
) -> NDArray[np.float64]:
    """ΔT at every sample time: the probe's temperature interpolated there, minus T_ref [K]."""
    time = np.asarray(time_s, dtype=np.float64)
    temp = np.asarray(temp_c, dtype=np.float64)
    names = [s.name for s in stages]
    base = stages[names.index(baseline_stage)]
    in_base = (time >= base.start_s) & (time <= base.end_s)
    reference = float(np.median(temp[in_base])) if np.any(in_base) else float(np.median(temp))
    order = np.argsort(time, kind="stable")
    at = np.interp(np.asarray(sample_time_s, dtype=np.float64), time[order], temp[order])
    return np.asarray(at - reference)
