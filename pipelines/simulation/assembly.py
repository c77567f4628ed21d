"""Monitoring streams through the paper's six assembly stages (Section 5.3, Fig. 12, Table 4).

Each positioner's true offset along the beam, o(τ) [µm], starts at 0 in the baseline stage. In
stage k it moves smoothly from the previous settled value o_{k−1} to o_k while vibrating with
the amplitude of Table 4's "d (Dur.)" (half its min–max range), during the first
``ACTIVE_FRACTION`` of the stage; then it is settled at o_k until the next stage. The settled
offsets are Table 4's "D (Aft.)" vectors projected on t^W, o_k = D_k · t^W, so the true 3-D
displacement after stage k is o_k t^W (method.md §6), exactly what the method can recover.
"""

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

STAGES: tuple[str, ...] = ("Prewrite", "Spar", "Actuator", "Hinge", "Lower panel", "Upper panel")
SENSOR_ORDER: tuple[str, ...] = ("SP1", "AP1", "AP2", "HP1", "HP2", "SP2")

# Table 4 "d (Dur.)": (min, max) [µm] per stage (rows) and sensor (columns, SENSOR_ORDER).
TABLE4_DURING_UM: tuple[tuple[tuple[float, float], ...], ...] = (
    ((0.0, 0.0),) * 6,
    ((-57.7, 56.2), (-4.4, 4.6), (-4.2, 4.4), (-3.9, 4.8), (-4.7, 4.1), (-71.2, 69.8)),
    ((-33.1, 38.0), (-17.8, 18.4), (-44.5, 42.3), (-4.5, 4.7), (-5.1, 3.9), (-20.9, 14.6)),
    ((-24.8, 28.5), (-9.5, 8.2), (-19.8, 24.6), (-25.4, 25.7), (-56.7, 59.2), (-19.6, 15.9)),
    ((-63.9, 69.5), (-20.7, 19.3), (-50.8, 55.7), (-21.5, 22.9), (-62.6, 67.3), (-82.4, 77.5)),
    ((-60.4, 64.2), (-18.0, 17.5), (-44.1, 47.5), (-19.0, 21.0), (-54.0, 61.4), (-79.6, 71.5)),
)

# Table 4 "D (Aft.)": 3-D displacement [µm] after each stage, WCS, per sensor.
TABLE4_AFTER_UM: tuple[tuple[tuple[float, float, float], ...], ...] = (
    ((0.0, 0.0, 0.0),) * 6,
    ((-0.1, 2.3, -1.0), (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), (-0.2, -3.1, 0.3)),
    (
        (-0.1, 1.6, -0.7),
        (-0.2, -0.1, 0.6),
        (-0.3, 2.4, 0.1),
        (0, 0, 0),
        (0, 0, 0),
        (-0.1, -1.8, 0.2),
    ),
    (
        (-0.1, 2.6, -1.2),
        (-0.2, 0.1, 0.6),
        (-0.3, 2.4, 0.1),
        (0, -0.1, -0.7),
        (0.7, 2.3, -0.4),
        (-0.2, -2.5, 0.2),
    ),
    (
        (-0.1, 1.7, -0.8),
        (-0.1, 0.1, 0.3),
        (-0.2, 1.7, 0),
        (0, -0.2, -1.0),
        (1.1, 3.6, -0.6),
        (-0.3, -4.0, 0.4),
    ),
    (
        (0, 1.5, -0.7),
        (-0.1, 0, 0.2),
        (0.1, -0.9, 0),
        (0, 0.1, 0.5),
        (0.4, 1.5, -0.3),
        (0.1, 1.7, -0.2),
    ),
)

ACTIVE_FRACTION = 0.6  # share of a stage with movement and vibration; the rest is settled


@dataclass(frozen=True)
class Timeline:
    """Stage boundaries and sample times of a monitoring run.

    Attributes
    ----------
    stages : tuple of str
        Stage names in assembly order.
    starts_s, ends_s : array, shape (n_stages,)
        Stage boundaries [s] from the start of monitoring; stages do not overlap.
    time_s : array, shape (n_samples,)
        Sample times [s], never on a stage boundary.
    """

    stages: tuple[str, ...]
    starts_s: NDArray[np.float64]
    ends_s: NDArray[np.float64]
    time_s: NDArray[np.float64]


def make_timeline(duration_s: float, gap_s: float, period_s: float) -> Timeline:
    """Six stages of ``duration_s`` separated by ``gap_s``, sampled every ``period_s`` [s].

    Samples sit at (j + ½) · period, so none falls on a boundary when boundaries are multiples of
    the period.
    """
    index = np.arange(len(STAGES), dtype=np.float64)
    starts = index * (duration_s + gap_s)
    ends = starts + duration_s
    n_samples = int(np.floor(ends[-1] / period_s))
    time = (np.arange(n_samples, dtype=np.float64) + 0.5) * period_s
    return Timeline(stages=STAGES, starts_s=starts, ends_s=ends, time_s=time)


def settled_offsets_um(
    sensor_index: int, direction_wcs: NDArray[np.float64]
) -> NDArray[np.float64]:
    """o_k = D_k · t^W per stage for one sensor (Table 4 "D (Aft.)" projected on the beam) [µm]."""
    after = np.array([row[sensor_index] for row in TABLE4_AFTER_UM], dtype=np.float64)
    return after @ direction_wcs


def vibration_amplitudes_um(sensor_index: int) -> NDArray[np.float64]:
    """Half the "d (Dur.)" range of Table 4 per stage for one sensor [µm]."""
    during = np.array([row[sensor_index] for row in TABLE4_DURING_UM], dtype=np.float64)
    return 0.5 * (during[:, 1] - during[:, 0])


def offset_series_um(
    timeline: Timeline,
    settled_um: NDArray[np.float64],
    amplitudes_um: NDArray[np.float64],
    *,
    frequency_hz: float,
    phases_rad: NDArray[np.float64],
) -> NDArray[np.float64]:
    """True offset along the beam o(τ) at every sample [µm], vectorised over samples.

    Parameters
    ----------
    timeline : Timeline
    settled_um : array, shape (n_stages,)
        Settled offset after each stage [µm]; stage 0 is the baseline (normally 0).
    amplitudes_um : array, shape (n_stages,)
        Vibration amplitude during each stage [µm].
    frequency_hz : float
        Vibration frequency [Hz].
    phases_rad : array, shape (n_stages,)
        Vibration phase per stage [rad].

    Returns
    -------
    array, shape (n_samples,)
    """
    time = timeline.time_s
    stage = np.clip(np.searchsorted(timeline.starts_s, time, side="right") - 1, 0, None)
    duration = timeline.ends_s[stage] - timeline.starts_s[stage]
    progress = np.clip((time - timeline.starts_s[stage]) / (duration * ACTIVE_FRACTION), 0.0, 1.0)
    previous = np.concatenate([[settled_um[0]], settled_um[:-1]])[stage]
    smooth = progress * progress * (3.0 - 2.0 * progress)  # smoothstep 0 → 1
    envelope = np.sin(np.pi * progress) ** 2  # 0 at both ends of the active part
    vibration = (
        amplitudes_um[stage]
        * envelope
        * np.sin(2.0 * np.pi * frequency_hz * time + phases_rad[stage])
    )
    offset: NDArray[np.float64] = previous + (settled_um[stage] - previous) * smooth + vibration
    return offset
