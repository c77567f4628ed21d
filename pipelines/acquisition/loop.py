"""The acquisition loop of ``microdisp acquire``: a plan's poses, one by one, into a dataset.

1. The dataset folder is the request's files (iotools.acquired) plus calibration/poses.csv; a
   journal in it (journal.py) makes the run resumable: what is journaled is never redone.
2. Before any move: the controller's preamble (``ERR?`` = 0, servo on, referenced, ``VLS``), the
   pivot (``SPI?`` = the plan's, set at zero rotation if not; ``pivot_axes`` R S T or X Y Z), and
   ``VMO?`` on every pose still to measure: one unreachable pose refuses the run, naming it.
3. Per pose, sensor by sensor in sensors.csv order, repeat by repeat, in plan order: ``MOV``,
   wait on target (``ONT?``), settle ``settle_ms``, an optional trigger pulse (``DIO``), read the
   DAQ, ``POS?``; the measured pose and the reading are journaled (fsync) before the next move.
4. At the end the hexapod returns home (all axes 0). On Ctrl-C or SIGTERM (KeyboardInterrupt,
   cli.Terminated) or a controller/DAQ failure it is halted (``HLT``, ``STP``); either way
   calibration/poses.csv is rewritten from the journal: a consistent, possibly partial dataset
   that ``microdisp run`` accepts, and running the same command again resumes it. A new dataset
   stopped before its first reading (an unreachable pose, a wrong pivot) is removed again.
"""

from __future__ import annotations

import hashlib
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from pipelines.acquisition.bench import pi_pose
from pipelines.acquisition.daq import Daq
from pipelines.acquisition.hexapod import AcquisitionError, Hexapod
from pipelines.acquisition.journal import JOURNAL_DIR, JOURNAL_FILE, Journal, now_iso
from pipelines.iotools.acquired import prepare_dataset, sensor_order, write_acquired_poses
from pipelines.iotools.plans import JSON_FILE, POSES_FILE, PlanFolder, read_plan

DEFAULT_SETTLE_MS = 200
MAX_NAMED = 5  # unreachable poses named in the refusal


@dataclass(frozen=True)
class AcquireSettings:
    """How to run a plan on the bench.

    Attributes
    ----------
    settle_ms : float
        Wait after on-target before reading [ms].
    pivot_axes : {"RST", "XYZ"}
        SPI's axis letters on this controller.
    trigger_line : int or None
        Digital output pulsed (``DIO n 1``, ``DIO n 0``) before each reading, for a DAQ that
        records on a hardware trigger; None = no pulse.
    velocity : float or None
        ``VLS`` before the run; None = the controller's.
    """

    settle_ms: float = DEFAULT_SETTLE_MS
    pivot_axes: str = "RST"
    trigger_line: int | None = None
    velocity: float | None = None


@dataclass(frozen=True)
class AcquireOutcome:
    """What a session did: poses measured now and before, and whether the plan is complete."""

    dataset: Path
    measured: int
    resumed_from: int
    total: int
    complete: bool
    stop_reason: str


@dataclass(frozen=True)
class _Pose:
    sensor_id: str
    channel: int
    repeat: int
    sample: int
    index: int  # place in the sensor's acquisition order (TDMS recordings)
    pose: NDArray[np.float64]  # dataset order α β γ l m n


def _plan_sha256(plan_dir: Path) -> str:
    digest = hashlib.sha256()
    for name in (JSON_FILE, POSES_FILE):
        digest.update((plan_dir / name).read_bytes())
    return digest.hexdigest()


def _poses(plan: PlanFolder, sensors: list[str]) -> Iterator[_Pose]:
    for sid in sensors:
        if sid not in plan.poses:
            continue
        poses = plan.poses[sid]
        repeats, n, _ = poses.shape
        for repeat in range(repeats):
            for sample in range(n):
                yield _Pose(
                    sid,
                    sensors.index(sid) + 1,
                    repeat,
                    sample,
                    repeat * n + sample,
                    poses[repeat, sample],
                )


def _check_reachable(hexapod: Hexapod, todo: list[_Pose]) -> None:
    unreachable = [p for p in todo if not hexapod.reachable(pi_pose(p.pose))]
    if unreachable:
        named = ", ".join(
            f"{p.sensor_id} repeat {p.repeat} sample {p.sample}" for p in unreachable[:MAX_NAMED]
        )
        more = f" and {len(unreachable) - MAX_NAMED} more" if len(unreachable) > MAX_NAMED else ""
        raise AcquisitionError(
            f"{len(unreachable)} of {len(todo)} poses are unreachable (VMO? = 0): {named}{more}; "
            "nothing was moved"
        )


def acquire(
    plan_dir: Path,
    request_dir: Path,
    out_dir: Path,
    hexapod: Hexapod,
    daq: Daq,
    settings: AcquireSettings,
    progress: Callable[[int, int], None] | None = None,
) -> AcquireOutcome:
    """Run a plan on the bench into ``out_dir`` (module docstring); resumes a journal there."""
    plan = read_plan(plan_dir)
    sensors = sensor_order(request_dir)
    unknown = sorted(set(plan.poses) - set(sensors))
    if unknown:
        raise AcquisitionError(f"the plan's sensors {unknown} are not in the request's sensors.csv")
    journal_path = out_dir / JOURNAL_DIR / JOURNAL_FILE
    resuming = prepare_dataset(request_dir, out_dir, journal_path)
    journal = Journal.open(journal_path)
    sha = _plan_sha256(plan_dir)
    if resuming and journal.plan_sha256() not in (None, sha):
        raise AcquisitionError(f"{journal_path} belongs to another plan than {plan_dir}")
    done = journal.done()
    every = list(_poses(plan, sensors))
    todo = [p for p in every if (p.sensor_id, p.repeat, p.sample) not in done]
    measured, reason = 0, "done"
    if not todo:  # a complete journal: nothing to move
        write_acquired_poses(journal.poses(), sensors, out_dir)
        return AcquireOutcome(out_dir, 0, len(done), len(every), True, reason)
    journal.append(
        {
            "event": "start",
            "plan_sha256": sha,
            "controller": hexapod.identify(),
            "resumed_from": len(done),
            "time": now_iso(),
        }
    )
    try:
        hexapod.preamble(settings.velocity)
        hexapod.check_pivot(np.asarray(plan.pivot_mm), settings.pivot_axes)
        _check_reachable(hexapod, todo)
        for p in todo:
            hexapod.move(pi_pose(p.pose))
            time.sleep(settings.settle_ms / 1000.0)
            if settings.trigger_line is not None:
                hexapod.trigger(settings.trigger_line)
            reading = daq.read_mm(p.sensor_id, p.channel, p.index)
            measured_pose = hexapod.position()
            journal.append({
                "event": "pose", "sensor_id": p.sensor_id, "repeat": p.repeat,
                "sample": p.sample, "commanded": p.pose.tolist(),
                "measured": [*measured_pose[3:].tolist(), *measured_pose[:3].tolist()],
                "delta_mm": reading, "time": now_iso(),
            })  # fmt: skip
            measured += 1
            if progress is not None:
                progress(len(done) + measured, len(every))
        hexapod.move(np.zeros(6))  # home
    except KeyboardInterrupt as interrupt:
        reason = "SIGTERM" if type(interrupt).__name__ == "Terminated" else "SIGINT"
        hexapod.halt()
        raise
    except AcquisitionError as error:
        reason = str(error)
        hexapod.halt()
        raise
    finally:
        recorded = Journal.open(journal_path).poses()  # the file: a signal may beat the memory
        if not resuming and not recorded:
            # Refused or stopped before the first reading of a new dataset: leave nothing, so
            # that the same --out can take a corrected plan.
            shutil.rmtree(out_dir, ignore_errors=True)
        else:
            journal.append({"event": "stop", "reason": reason, "time": now_iso()})
            write_acquired_poses(recorded, sensors, out_dir)
    return AcquireOutcome(out_dir, measured, len(done), len(every), True, reason)
