"""dataset.toml: the manifest of a dataset (dataset.md). Read with tomllib; unknown keys warn."""

import math
import re
import tomllib
from dataclasses import dataclass, field
from typing import Any

from pipelines.errors import InputError
from pipelines.iotools.ids import check_dataset_id
from pipelines.settings import DEFAULT_BINS, bins_problem, epsilon_problem
from schemas._ids import ID_PATTERN, ID_PATTERN_TEXT, MAX_TEXT_LENGTH

FILE = "dataset.toml"
DEFAULT_PIVOT_MM = (0.0, 0.0, 0.0)
#: Free text (description, baseline_stage) is bounded by MAX_TEXT_LENGTH (10 000 characters,
#: a page): a 10 MB description kept the PDF renderer busy for more than 10 minutes.

#: Known sections and their keys.
KNOWN_KEYS: dict[str, tuple[str, ...]] = {
    "dataset": ("id", "description"),
    # travel/tilt/pivot_axes: read by iotools.plans
    "hexapod": (
        "pivot_mm",
        "travel_mm",
        "tilt_deg",
        "pivot_axes",
        "base_joints_mm",
        "platform_joints_mm",
        "strut_mm",
    ),
    "calibration": ("bins", "epsilon_mm"),
    "monitoring": ("baseline_stage", "tdms"),
    # [plan]: read by pipelines.iotools.plans (microdisp plan), docs/dataset.md.
    "plan": (
        "poses",
        "repeats",
        "max_tilt_deg",
        "seed",
        "spread_fraction",
        "margin_mm",
        "origin_error_mm",
        "direction_error_deg",
        "reading_sigma_um",
        "validation_poses",
        "target_sd_um",
        "target_t_deg",
        "criterion",
        "characteristic_order",
    ),
    # [gcs]: how plan.gcs drives the bench, read by pipelines.iotools.plans.
    "gcs": ("settle_ms", "trigger", "trigger_line", "pulse_ms", "velocity", "macro_poses"),
    "tracker": ("file", "format", "units"),
    "uncertainty": (
        "hexapod_rotation_urad",
        "hexapod_translation_um",
        "plane_normal_urad",
        "plane_offset_um",
        "cmm_point_um",
        "linearity_um",
        "plane_form_um",
        "temperature_k",
        "pivot_um",
        "plane_patch_half_mm",
    ),
}
TDMS_KEYS = ("group", "time_channel", "channels")
TRACKER_FORMATS = ("csv", "sa-ascii")
TRACKER_UNITS = ("mm", "m", "in")
DEFAULT_TRACKER_FILE = "tracker/datum_holes.csv"


@dataclass(frozen=True)
class TrackerSource:
    """Where the laser tracker's datum holes come from: dataset.toml ``[tracker]``.

    Attributes
    ----------
    file : str or None
        Path inside the dataset (key ``file``); None = tracker/datum_holes.csv (or .parquet).
    format : {"csv", "sa-ascii"}
        ``csv``: the tracker table of dataset.md (mm); ``sa-ascii``: a SpatialAnalyzer ASCII
        export (pipelines.iotools.sa_ascii), which needs ``file``.
    units : {"mm", "m", "in"}
        Length units of an SA export (the SA job's units); a CSV is in mm (its column names).
    """

    file: str | None = None
    format: str = "csv"
    units: str = "mm"


@dataclass(frozen=True)
class TdmsLayout:
    """Where monitoring/*.tdms keeps the stream: dataset.toml ``[monitoring.tdms]``.

    Attributes
    ----------
    group : str
        The group holding one channel per sensor (key ``group``, default ``monitoring``).
    time_channel : str or None
        A channel of sample times, seconds or timestamps (key ``time_channel``); None = waveform
        timing: sample i at ``wf_start_offset + i · wf_increment`` [s], plus ``wf_start_time``
        when stages.csv holds timestamps.
    channels : dict[str, str]
        Channel name → sensor_id (table ``[monitoring.tdms.channels]``); empty = every channel
        but the time channel is a sensor named by its sensor_id; else only the listed ones.
    """

    group: str = "monitoring"
    time_channel: str | None = None
    channels: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Manifest:
    """The settings a dataset carries, defaults filled in.

    Attributes
    ----------
    dataset_id : str
        Names the results folder (the rule of :mod:`pipelines.iotools.ids`).
    description : str
        Free text ("" when absent), at most :data:`MAX_TEXT_LENGTH` characters.
    pivot_mm : tuple[float, float, float]
        Hexapod rotation centre c in CPCS [mm] (method.md §2); default (0, 0, 0).
    bins : int
        K of Eq. 18 (1 ≤ K ≤ :data:`pipelines.settings.MAX_BINS`); default
        :data:`pipelines.settings.DEFAULT_BINS` (20).
    epsilon_mm : float or None
        ε of Eq. 19 [mm] (≥ 0); None = the RMS of the unweighted residuals (method.md §4).
    baseline_stage : str or None
        The monitoring baseline stage; None = the first stage in time.
    tdms : TdmsLayout
        Group, time channel and channel names of monitoring/*.tdms.
    uncertainty : dict of str to float
        Declared Type B inputs of [uncertainty] (pipelines.uncertainty.budget.TypeBInputs), each
        a finite number ≥ 0; absent keys are not declared.
    """

    dataset_id: str
    description: str = ""
    pivot_mm: tuple[float, float, float] = DEFAULT_PIVOT_MM
    bins: int = DEFAULT_BINS
    epsilon_mm: float | None = None
    baseline_stage: str | None = None
    tdms: TdmsLayout = field(default_factory=TdmsLayout)
    uncertainty: dict[str, float] = field(default_factory=dict)
    tracker: TrackerSource = field(default_factory=TrackerSource)


def _tracker_source(section: dict[str, Any]) -> TrackerSource:
    """``[tracker]``: file, format, units (checked: known values, a relative path inside)."""
    file = section.get("file")
    fmt = section.get("format", "csv")
    units = section.get("units", "mm")
    if fmt not in TRACKER_FORMATS:
        raise _fail(f"[tracker] format must be one of {', '.join(TRACKER_FORMATS)}, got {fmt!r}")
    if units not in TRACKER_UNITS:
        raise _fail(f"[tracker] units must be one of {', '.join(TRACKER_UNITS)}, got {units!r}")
    if file is not None:
        if not isinstance(file, str) or not file.strip():
            raise _fail(f"[tracker] file must be a path inside the dataset, got {file!r}")
        parts = file.replace("\\", "/").split("/")
        if file.startswith(("/", "\\")) or ":" in file or ".." in parts:
            raise _fail(
                f"[tracker] file must be a relative path inside the dataset folder, got {file!r}"
            )
    if fmt == "sa-ascii" and file is None:
        raise _fail('[tracker] format = "sa-ascii" needs file (the export, e.g. "tracker/job.txt")')
    if fmt == "csv" and units != "mm":
        raise _fail(
            f'[tracker] units = {units!r} is for format = "sa-ascii": the CSV is in mm '
            "(x_mm, y_mm, z_mm)"
        )
    return TrackerSource(file=file, format=fmt, units=units)


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _fail(message: str) -> InputError:
    return InputError(message, file=FILE)


def _section(document: dict[str, Any], name: str) -> dict[str, Any]:
    value = document.get(name, {})
    if not isinstance(value, dict):
        raise _fail(f"[{name}] must be a table, got {value!r}")
    return value


def parse_manifest(data: bytes) -> tuple[Manifest, list[str]]:
    """Parse dataset.toml bytes into a :class:`Manifest` and warnings (unknown keys).

    Raises
    ------
    InputError
        Unparsable TOML (with its line), a missing or malformed ``[dataset] id``, or a setting
        of the wrong type or range.
    """
    try:
        document = tomllib.loads(data.decode("utf-8-sig"))
    except UnicodeDecodeError:
        raise _fail("not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        found = re.search(r"\(at line (\d+), column \d+\)", str(exc))
        line = int(found.group(1)) if found else None
        reason = re.sub(r"\s*\(at line \d+, column \d+\)", "", str(exc))
        raise InputError(f"not valid TOML: {reason}", file=FILE, line=line) from None

    warnings = [
        f"{FILE}: unknown section [{name}] ignored" for name in document if name not in KNOWN_KEYS
    ]
    for name, keys in KNOWN_KEYS.items():
        section = _section(document, name)
        warnings += [
            f"{FILE}: unknown key [{name}] {key} ignored" for key in section if key not in keys
        ]

    dataset = _section(document, "dataset")
    if "id" not in dataset:
        raise _fail("[dataset] id is required")
    dataset_id = check_dataset_id(dataset["id"], file=FILE)
    description = dataset.get("description", "")
    if not isinstance(description, str):
        raise _fail(f"[dataset] description must be text, got {description!r}")
    if len(description) > MAX_TEXT_LENGTH:
        raise _fail(
            f"[dataset] description is {len(description)} characters long: "
            f"at most {MAX_TEXT_LENGTH} are allowed"
        )

    pivot = _section(document, "hexapod").get("pivot_mm", list(DEFAULT_PIVOT_MM))
    if (
        not isinstance(pivot, list)
        or len(pivot) != 3
        or not all(_is_number(v) and math.isfinite(v) for v in pivot)
    ):
        raise _fail(f"[hexapod] pivot_mm must be 3 finite numbers [mm], got {pivot!r}")

    calibration = _section(document, "calibration")
    bins = calibration.get("bins", DEFAULT_BINS)
    problem = bins_problem(bins)
    if problem is not None:
        raise _fail(f"[calibration] bins {problem}")
    epsilon = calibration.get("epsilon_mm")
    problem = None if epsilon is None else epsilon_problem(epsilon)
    if problem is not None:
        raise _fail(f"[calibration] epsilon_mm {problem}")

    baseline = _section(document, "monitoring").get("baseline_stage")
    if baseline is not None and (not isinstance(baseline, str) or not baseline):
        raise _fail(f"[monitoring] baseline_stage must be a stage name, got {baseline!r}")
    if baseline is not None and len(baseline) > MAX_TEXT_LENGTH:
        raise _fail(
            f"[monitoring] baseline_stage is {len(baseline)} characters long: "
            f"at most {MAX_TEXT_LENGTH} are allowed"
        )

    tdms, tdms_warnings = _tdms_layout(_section(document, "monitoring").get("tdms", {}))
    warnings += tdms_warnings
    uncertainty: dict[str, float] = {}
    for key, value in _section(document, "uncertainty").items():
        if key not in KNOWN_KEYS["uncertainty"]:
            continue
        if not (_is_number(value) and math.isfinite(value) and value >= 0):
            raise _fail(f"[uncertainty] {key} must be a number ≥ 0, got {value!r}")
        uncertainty[key] = float(value)

    manifest = Manifest(
        dataset_id=dataset_id,
        description=description,
        pivot_mm=(float(pivot[0]), float(pivot[1]), float(pivot[2])),
        bins=bins,
        epsilon_mm=None if epsilon is None else float(epsilon),
        baseline_stage=baseline,
        tdms=tdms,
        uncertainty=uncertainty,
        tracker=_tracker_source(_section(document, "tracker")),
    )
    return manifest, warnings


def _tdms_layout(table: object) -> tuple[TdmsLayout, list[str]]:
    """``[monitoring.tdms]``: group, time_channel, and a [monitoring.tdms.channels] table."""
    if not isinstance(table, dict):
        raise _fail(f"[monitoring.tdms] must be a table, got {table!r}")
    warnings = [
        f"{FILE}: unknown key [monitoring.tdms] {key} ignored"
        for key in table
        if key not in TDMS_KEYS
    ]
    group = table.get("group", "monitoring")
    if not isinstance(group, str) or not group:
        raise _fail(f"[monitoring.tdms] group must be a group name, got {group!r}")
    time_channel = table.get("time_channel")
    if time_channel is not None and (not isinstance(time_channel, str) or not time_channel):
        raise _fail(f"[monitoring.tdms] time_channel must be a channel name, got {time_channel!r}")
    channels = table.get("channels", {})
    if not isinstance(channels, dict) or not all(
        isinstance(v, str) and re.fullmatch(ID_PATTERN, v) for v in channels.values()
    ):
        raise _fail(
            "[monitoring.tdms.channels] must map channel names to sensor ids "
            f"({ID_PATTERN_TEXT}), got {channels!r}"
        )
    return TdmsLayout(group=group, time_channel=time_channel, channels=dict(channels)), warnings
