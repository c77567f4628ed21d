"""PI GCS 2.0 command scripts for a C-887-controlled hexapod (PI H-811 class), one macro per sensor.

How the dataset's pose (α, β, γ, l, m, n) with pivot c maps onto PI's coordinates
---------------------------------------------------------------------------------
PI's hexapod manuals (H-820, H-845, H-850 with the C-887; MS207E/MS202E §3 "Motion") state:
translations X, Y, Z are along the spatially fixed axes; rotations U, V, W are about the axes
X, Y, Z that meet at the centre of rotation (the pivot point, set with ``SPI`` as R, S, T) and
move together with the platform; the resulting rotation is built in the order U → V → W. Rotations
about axes that move with the platform, applied U then V then W, compose as
R = Rx(U) · Ry(V) · Rz(W) — exactly Eq. 6 (method.md §2). The pivot moves with the platform's
translation, so a platform point goes to R (p − c) + c + (X, Y, Z), the dataset's
p_i = R (p_0 − c) + c + T. Hence, with the dataset's CPCS equal to the controller's default
(ZERO) coordinate system and SPI set to the dataset's pivot_mm:

    U = α, V = β, W = γ [°],   X = l, Y = m, Z = n [mm],   SPI R S T = pivot_mm (c)

Units of the C-887 defaults: mm and degrees. Check the rotation order once on the controller with
a non-zero pivot (a round trip of ``MOV`` and ``POS?``) before trusting a plan: this mapping
is derived from PI's manuals, not measured here.

Script layout (GCS 2.0 syntax: a command mnemonic, then axis–value pairs separated by spaces)::

    MAC BEG <name>                 record a macro on the controller
    MOV U 0 V 0 W 0                rotations to zero: the pivot may only change there
    WAC ONT? U = 1  (… V, W)       wait for on-target (WAC works inside macros)
    SPI R <cx> S <cy> T <cz>       the pivot of dataset.toml
    MOV X <l> Y <m> Z <n> U <α> V <β> W <γ>   one line per pose, in plan order
    WAC ONT? X = 1  (… Y, Z, U, V, W)          wait until every axis is on target
    DEL <settle_ms>                settle, then the DAQ records the reading(s) of this pose
    MAC END

Run a sensor's calibration with ``MAC START <name>``, once per repeat. The DAQ logs the readings
against poses.csv (sensor_id, repeat, sample = the pose's index). Pure: builds text only.
"""

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

AXES = ("X", "Y", "Z", "U", "V", "W")
PIVOT_AXES = ("R", "S", "T")
DEFAULT_SETTLE_MS = 200
DECIMALS = 6  # 1 nm and 1 µ° resolution


def _number(value: float) -> str:
    text = f"{value:.{DECIMALS}f}"
    return "0.000000" if text == "-0.000000" else text


def macro_name(index: int) -> str:
    """Macro name of the index-th sensor: short and plain (PI limits macro names)."""
    return f"CAL{index + 1}"


def move_line(pose: NDArray[np.float64]) -> str:
    """``MOV X l Y m Z n U α V β W γ`` for a dataset pose (α, β, γ, l, m, n)."""
    values = (pose[3], pose[4], pose[5], pose[0], pose[1], pose[2])
    pairs = " ".join(f"{axis} {_number(float(v))}" for axis, v in zip(AXES, values, strict=True))
    return f"MOV {pairs}"


def _wait(axes: tuple[str, ...]) -> list[str]:
    return [f"WAC ONT? {axis} = 1" for axis in axes]


def sensor_macro(
    name: str,
    poses: NDArray[np.float64],
    pivot_mm: NDArray[np.float64],
    settle_ms: int = DEFAULT_SETTLE_MS,
) -> list[str]:
    """The lines of one sensor's macro (module docstring)."""
    lines = [f"MAC BEG {name}", "MOV U 0.000000 V 0.000000 W 0.000000", *_wait(("U", "V", "W"))]
    pivot = " ".join(
        f"{axis} {_number(float(v))}" for axis, v in zip(PIVOT_AXES, pivot_mm, strict=True)
    )
    lines.append(f"SPI {pivot}")
    for pose in poses:
        lines.append(move_line(pose))
        lines.extend(_wait(AXES))
        lines.append(f"DEL {int(settle_ms)}")
    lines.append("MAC END")
    return lines


def gcs_script(
    poses_by_sensor: Mapping[str, NDArray[np.float64]],
    pivot_mm: NDArray[np.float64],
    settle_ms: int = DEFAULT_SETTLE_MS,
) -> tuple[str, dict[str, str]]:
    """The whole plan.gcs text and the macro name of each sensor."""
    lines: list[str] = []
    names: dict[str, str] = {}
    for index, (sensor_id, poses) in enumerate(poses_by_sensor.items()):
        names[sensor_id] = macro_name(index)
        lines.extend(sensor_macro(names[sensor_id], poses, pivot_mm, settle_ms))
    return "\n".join(lines) + "\n", names
