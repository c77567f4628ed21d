"""PI GCS 2.0 command scripts for a C-887-controlled hexapod (PI H-811 class): a host check
script and macros of a bounded size per sensor.

How the dataset's pose (α, β, γ, l, m, n) with pivot c maps onto PI's coordinates
---------------------------------------------------------------------------------
PI's hexapod manuals (H-820, H-845, H-850 with the C-887; MS207E/MS202E §3 "Motion") state:
translations X, Y, Z are along the spatially fixed axes; rotations U, V, W are about the axes
X, Y, Z that meet at the centre of rotation (the pivot point, set with ``SPI``) and move together
with the platform; the resulting rotation is built in the order U → V → W. Rotations about axes
that move with the platform, applied U then V then W, compose as R = Rx(U) · Ry(V) · Rz(W) —
exactly Eq. 6 (method.md §2). The pivot moves with the platform's translation, so a platform
point goes to R (p − c) + c + (X, Y, Z), the dataset's p_i = R (p_0 − c) + c + T. Hence, with the
dataset's CPCS equal to the controller's default (ZERO) coordinate system and SPI set to the
dataset's pivot_mm:

    U = α, V = β, W = γ [°],   X = l, Y = m, Z = n [mm],   SPI = pivot_mm (c)

The pivot's axis letters are a setting (:attr:`GcsSettings.pivot_axes`): R S T (PI's own EPICS
driver for GCS 2 hexapods: ``SPI R x``, ``SPI? R S T``; the twin controller's default) or X Y Z
(other public C-887 driver code; some try both).
``SPI?`` with the chosen letters is the first check of the run: a controller that does not know
them answers with an error, before anything moves.

Two parts (docs/planning.md, "plan.gcs")
----------------------------------------
``plan_check.gcs``, sent line by line by the host before any macro (each answer checked):
``ERR?`` (0), ``SVO? X Y Z U V W`` (all 1), ``FRF? X Y Z U V W`` (all 1, referenced),
``SPI? <letters>`` (the plan's pivot; else move the rotations to 0 and send ``SPI``), then
``VMO? X … W …`` for every distinct pose (each 1): an unreachable pose stops the run before the
first move. A macro cannot act on a ``VMO?`` answer (GCS macros branch only on one-axis
conditions), so the check of every pose is on the host; ``microdisp acquire`` does the same
checks through PIPython.

``plan.gcs``: per sensor, macros ``C<k>P<j>`` (sensor k in sensors.csv order, part j) of at most
:attr:`GcsSettings.macro_poses` poses each (default 100, ≈ 1,100 lines: a bounded size for the
controller's macro memory, which only the controller's manual states); the first part zeroes the
rotations and sets the pivot (``SPI``) and the velocity (``VLS``, when set); per pose ``MOV``,
``WAC ONT? <axis> = 1`` per axis, ``DEL <settle_ms>``, then the DAQ trigger: ``DIO <line> 1``,
``DEL <pulse_ms>``, ``DIO <line> 0`` (trigger ``dio``: the DAQ records on the edge) or
``WAC DIO? <line> = 1`` (trigger ``wac``: wait until the DAQ raises its done line) or nothing
(``none``); the last part returns home (every axis 0). Run a sensor's parts in order, each to
its end, once per repeat. Pure: builds text only.
"""

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

AXES = ("X", "Y", "Z", "U", "V", "W")
PIVOT_AXES = {"RST": ("R", "S", "T"), "XYZ": ("X", "Y", "Z")}
TRIGGERS = ("none", "dio", "wac")
DEFAULT_SETTLE_MS = 200
DEFAULT_MACRO_POSES = 100
DECIMALS = 6  # 1 nm and 1 µ° resolution


@dataclass(frozen=True)
class GcsSettings:
    """How plan.gcs drives the bench ([gcs] of dataset.toml, docs/dataset.md).

    Attributes
    ----------
    pivot_axes : {"RST", "XYZ"}
        The axis letters of ``SPI``/``SPI?`` on this controller.
    settle_ms : int
        Wait after on-target before the reading [ms].
    trigger : {"none", "dio", "wac"}
        Per-pose DAQ trigger (module docstring).
    trigger_line : int
        The digital line of the trigger.
    pulse_ms : int
        Length of a ``dio`` pulse [ms].
    velocity : float or None
        ``VLS`` in the first macro part (controller units, mm/s on a C-887); None = unchanged.
    macro_poses : int
        Poses per macro at most.
    """

    pivot_axes: str = "RST"
    settle_ms: int = DEFAULT_SETTLE_MS
    trigger: str = "none"
    trigger_line: int = 1
    pulse_ms: int = 10
    velocity: float | None = None
    macro_poses: int = DEFAULT_MACRO_POSES


def check_gcs_settings(settings: GcsSettings) -> GcsSettings:
    """Refuse settings plan.gcs cannot express, quoting what was given."""
    if settings.pivot_axes not in PIVOT_AXES:
        raise ValueError(f"pivot_axes must be 'RST' or 'XYZ', got {settings.pivot_axes!r}")
    if settings.trigger not in TRIGGERS:
        raise ValueError(f"trigger must be one of {TRIGGERS}, got {settings.trigger!r}")
    if settings.macro_poses < 1:
        raise ValueError(f"macro_poses must be ≥ 1, got {settings.macro_poses}")
    if settings.settle_ms < 0 or settings.pulse_ms < 1 or settings.trigger_line < 1:
        raise ValueError(
            f"settle_ms ≥ 0, pulse_ms ≥ 1 and trigger_line ≥ 1 required, got "
            f"{settings.settle_ms}, {settings.pulse_ms}, {settings.trigger_line}"
        )
    if settings.velocity is not None and not settings.velocity > 0.0:
        raise ValueError(f"velocity must be > 0, got {settings.velocity}")
    return settings


@dataclass(frozen=True)
class GcsScript:
    """plan.gcs, plan_check.gcs and the macro names of each sensor, in run order."""

    text: str
    check_text: str
    macros: dict[str, list[str]]


def _number(value: float) -> str:
    text = f"{value:.{DECIMALS}f}"
    return "0.000000" if text == "-0.000000" else text


def macro_name(index: int, part: int) -> str:
    """Macro name of the index-th sensor's part (both from 0): short and plain (PI limits
    macro names)."""
    return f"C{index + 1}P{part + 1}"


def _pairs(axes: tuple[str, ...], values: NDArray[np.float64]) -> str:
    return " ".join(f"{a} {_number(float(v))}" for a, v in zip(axes, values, strict=True))


def pi_values(pose: NDArray[np.float64]) -> NDArray[np.float64]:
    """(X, Y, Z, U, V, W) of a dataset pose (α, β, γ, l, m, n)."""
    return np.concatenate([pose[3:], pose[:3]])


def move_line(pose: NDArray[np.float64]) -> str:
    """``MOV X l Y m Z n U α V β W γ`` for a dataset pose (α, β, γ, l, m, n)."""
    return f"MOV {_pairs(AXES, pi_values(pose))}"


def _wait(axes: tuple[str, ...]) -> list[str]:
    return [f"WAC ONT? {axis} = 1" for axis in axes]


def _trigger(settings: GcsSettings) -> list[str]:
    line = settings.trigger_line
    if settings.trigger == "dio":
        return [f"DIO {line} 1", f"DEL {settings.pulse_ms}", f"DIO {line} 0"]
    if settings.trigger == "wac":
        return [f"WAC DIO? {line} = 1"]
    return []


def _setup(pivot_mm: NDArray[np.float64], settings: GcsSettings) -> list[str]:
    lines = ["MOV U 0.000000 V 0.000000 W 0.000000", *_wait(("U", "V", "W"))]
    lines.append(f"SPI {_pairs(PIVOT_AXES[settings.pivot_axes], pivot_mm)}")
    if settings.velocity is not None:
        lines.append(f"VLS {_number(settings.velocity)}")
    return lines


def sensor_macros(
    index: int, poses: NDArray[np.float64], pivot_mm: NDArray[np.float64], settings: GcsSettings
) -> tuple[list[str], list[str]]:
    """The lines of one sensor's macros and their names (module docstring)."""
    lines: list[str] = []
    names: list[str] = []
    parts = max(1, -(-poses.shape[0] // settings.macro_poses))
    for part in range(parts):
        names.append(macro_name(index, part))
        lines.append(f"MAC BEG {names[-1]}")
        if part == 0:
            lines.extend(_setup(pivot_mm, settings))
        for pose in poses[part * settings.macro_poses : (part + 1) * settings.macro_poses]:
            lines.append(move_line(pose))
            lines.extend(_wait(AXES))
            lines.append(f"DEL {int(settings.settle_ms)}")
            lines.extend(_trigger(settings))
        if part == parts - 1:
            lines.append(f"MOV {_pairs(AXES, np.zeros(6))}")  # home
            lines.extend(_wait(AXES))
        lines.append("MAC END")
    return lines, names


def check_lines(
    poses_by_sensor: Mapping[str, NDArray[np.float64]],
    pivot_mm: NDArray[np.float64],
    settings: GcsSettings,
) -> list[str]:
    """plan_check.gcs: the preamble queries and ``VMO?`` of every distinct pose."""
    every = " ".join(AXES)
    letters = " ".join(PIVOT_AXES[settings.pivot_axes])
    lines = ["ERR?", f"SVO? {every}", f"FRF? {every}", f"SPI? {letters}"]
    seen: set[str] = set()
    for poses in poses_by_sensor.values():
        for pose in poses:
            line = f"VMO? {_pairs(AXES, pi_values(pose))}"
            if line not in seen:
                seen.add(line)
                lines.append(line)
    return lines


def gcs_script(
    poses_by_sensor: Mapping[str, NDArray[np.float64]],
    pivot_mm: NDArray[np.float64],
    settings: GcsSettings | None = None,
) -> GcsScript:
    """plan.gcs, plan_check.gcs and each sensor's macro names (module docstring)."""
    settings = check_gcs_settings(settings or GcsSettings())
    lines: list[str] = []
    names: dict[str, list[str]] = {}
    for index, (sensor_id, poses) in enumerate(poses_by_sensor.items()):
        macro_lines, names[sensor_id] = sensor_macros(index, poses, pivot_mm, settings)
        lines.extend(macro_lines)
    check = check_lines(poses_by_sensor, pivot_mm, settings)
    return GcsScript("\n".join(lines) + "\n", "\n".join(check) + "\n", names)
