"""Checks of a plan request before anything is designed, as `run` checks a dataset. Pure numpy.

Every sensor that cannot be planned is named with its reason, all at once: a sensors.csv row
that was excluded (a NaN or zero nominal), a nominal beam that does not meet the calibration
plane (parallel to it, or pointing away from it), a plane the hexapod cannot bring into the
sensor's reading window, a margin that empties the window. The options are bounded
(:data:`POSES_BOUNDS`, :data:`REPEATS_BOUNDS`) so that a typo is refused at once instead of
running for minutes into a MemoryError. Messages name the file and the key.

Reach (method.md §2): the nominal beam O + s t meets the plane n · p + d = 0 at
s* = −(n · O + d) / (n · t). A hexapod translation T moves the plane by n · T along its
normal, hence the reading by −(n · T) / (n · t); within the travel ±(Tx, Ty, Tz) that is at
most ``Σ |n_i| T_i / |n · t|``. The window [range_min + margin, range_max − margin] must meet
[s* − reach, s* + reach].
"""

from collections.abc import Mapping, Sequence

import numpy as np

from pipelines.errors import InputError
from pipelines.planning.design import SensorNominal
from pipelines.settings import PLAN_POSES_BOUNDS, PLAN_REPEATS_BOUNDS

#: Poses per calibration run and calibration runs per sensor (pipelines.settings says why).
POSES_BOUNDS = PLAN_POSES_BOUNDS
REPEATS_BOUNDS = PLAN_REPEATS_BOUNDS
#: |n · t| below this: the beam runs along the plane (more than 89.4° from its normal).
MIN_INCIDENCE = 1e-2
SENSORS_FILE = "sensors.csv"
MANIFEST_FILE = "dataset.toml"


def bound_problem(name: str, value: object, bounds: tuple[int, int]) -> str | None:
    """Why ``value`` is not an integer within ``bounds`` (inclusive), or None."""
    low, high = bounds
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        return f"{name} must be an integer from {low} to {high}, got {value!r}"
    if not low <= int(value) <= high:
        return f"{name} must be from {low} to {high}, got {value}"
    return None


def option_problems(poses: object, repeats: object) -> list[str]:
    """The [plan] poses and repeats of dataset.toml (or their command-line overrides) checked."""
    found = [
        bound_problem("[plan] poses (or --poses)", poses, POSES_BOUNDS),
        bound_problem("[plan] repeats (or --repeats)", repeats, REPEATS_BOUNDS),
    ]
    return [p for p in found if p is not None]


def beam_problem(
    nominal: SensorNominal, margin_mm: float, travel_mm: Sequence[float]
) -> str | None:
    """Why a sensor's nominal beam cannot be planned, or None (module docstring: reach)."""
    origin, direction = nominal.origin_mm, nominal.direction
    if not (np.all(np.isfinite(origin)) and np.all(np.isfinite(direction))):
        return "its nominal o_x_mm … t_z are not all finite numbers"
    norm = float(np.linalg.norm(direction))
    if not norm > 0:
        return "its nominal direction (t_x, t_y, t_z) is zero"
    t = direction / norm
    low, high = nominal.range_mm[0] + margin_mm, nominal.range_mm[1] - margin_mm
    if not low < high:
        return (
            f"[plan] margin_mm = {margin_mm:g} ({MANIFEST_FILE}) empties its reading window "
            f"{nominal.range_mm[0]:g}–{nominal.range_mm[1]:g} mm"
        )
    normal, offset = nominal.plane0.normal, nominal.plane0.offset_mm
    incidence = float(normal @ t)
    if abs(incidence) < MIN_INCIDENCE:
        return "its nominal beam runs along the calibration plane and never meets it"
    distance = -(float(normal @ origin) + offset) / incidence
    if distance < 0:
        return (
            f"its nominal beam points away from the calibration plane (the plane is "
            f"{-distance:.3g} mm behind O along t)"
        )
    reach = float(np.abs(normal) @ np.asarray(travel_mm, dtype=np.float64)) / abs(incidence)
    if distance + reach < low or distance - reach > high:
        return (
            f"the plane is {distance:.4g} mm along its beam, and the hexapod's travel moves it by "
            f"at most ±{reach:.3g} mm: it never reaches the reading window {low:g}–{high:g} mm"
        )
    return None


def check_plan_request(
    nominals: Sequence[SensorNominal],
    excluded: Mapping[str, str],
    margin_mm: float,
    travel_mm: Sequence[float],
    poses: object,
    repeats: object,
    source: str = SENSORS_FILE,
) -> None:
    """Refuse a request that cannot be planned whole, naming every problem at once.

    Parameters
    ----------
    nominals : sequence of SensorNominal
        The sensors read with a nominal and a plane.
    excluded : mapping of str to str
        Sensor id → why its sensors.csv row was excluded (the row rule and its line).
    margin_mm : float
        [plan] margin_mm [mm].
    travel_mm : sequence of float, (3,)
        [hexapod] travel_mm, ± per axis [mm].
    poses, repeats : int
        The settings in force (dataset.toml's [plan], or the command line's).
    source : str
        Where the nominals came from (sensors.csv, or a --nominal calibration.csv).

    Raises
    ------
    InputError
        One line per problem: the options first, then every refused sensor with its reason.
    """
    problems = option_problems(poses, repeats)
    refused = dict(excluded)
    for nominal in nominals:
        reason = beam_problem(nominal, margin_mm, travel_mm)
        if reason is not None:
            refused.setdefault(nominal.sensor_id, f"{source}: {reason}")
    problems += [f"sensor {sid} refused: {reason}" for sid, reason in refused.items()]
    if problems:
        raise InputError("the request cannot be planned: " + "; ".join(problems))


def excluded_sensors(rows: Sequence[tuple[str, str | None, int]]) -> dict[str, str]:
    """(rule, sensor_id, line) of the sensors.csv rows the reader excluded → id → reason."""
    out: dict[str, str] = {}
    for rule, sensor_id, line in rows:
        key = sensor_id if sensor_id is not None else f"on line {line}"
        out.setdefault(key, f"{SENSORS_FILE} line {line}: {rule}")
    return out
