"""Per-sensor slices of a dataset (pipelines.flows.slices): a run whose sensor tasks each get
only their sensor's slice, pickled as a Dask worker would receive it, writes the plain run's
files byte for byte, and the slices together weigh about what the dataset weighs."""

from __future__ import annotations

import json
import pickle
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from pipelines.flows.slices import sensor_slices, sliced_work
from pipelines.iotools import read_dataset
from pipelines.run import Progress, run_dataset

T = TypeVar("T")
U = TypeVar("U")

DEMO = Path(__file__).resolve().parents[2] / "data" / "demo"
FILES = ("calibration.csv", "accuracy.csv", "repeatability.csv", "monitoring.csv")
#: Pickled slices of all sensors over the pickled dataset at most [-] (shared parts repeat).
MAX_SLICES_OVER_DATASET = 1.5
#: A demo sensor task's pickled work at most [bytes] (0.16 MiB measured; the whole demo dataset
#: is 23 MiB: a larger payload means the sensors stage's work no longer has the shape
#: sliced_work recognises, partial(process_sensor, dataset, ...), and ships the whole dataset).
MAX_TASK_BYTES = 2**20


class SlicedExecutor:
    """The sensors stage as the Prefect executor runs it on Dask: a pickled slice per task,
    each sensor's uncertainty computed with its work."""

    def __init__(self) -> None:
        self.pickled_bytes: list[int] = []
        self.uncertainties = 0

    def call(self, name: str, fn: Callable[[], T]) -> T:
        return fn()

    def map(
        self, name: str, fn: Callable[[T], U], items: Sequence[T], progress: Progress
    ) -> list[U]:
        if name != "sensors":
            return [fn(item) for item in items]
        ids = [str(item) for item in items]
        out: list[Any] = []
        works = sliced_work(fn, ids, with_uncertainty=True)  # type: ignore[arg-type]
        for work, sid in zip(works, ids, strict=True):
            payload = pickle.dumps(work)
            self.pickled_bytes.append(len(payload))
            result = pickle.loads(pickle.dumps(pickle.loads(payload)(sid)))  # back, pickled
            self.uncertainties += result.uncertainty is not None
            out.append(result)
        return out


def without_times(record: dict[str, Any]) -> dict[str, Any]:
    """run.json without what differs between two runs of the same data (times, folders)."""
    return {k: v for k, v in record.items() if k not in ("timings_s", "started_at", "finished_at")}


def test_sliced_sensor_tasks_write_the_plain_runs_files(tmp_path: Path) -> None:
    plain = run_dataset(DEMO, tmp_path / "plain")
    executor = SlicedExecutor()
    sliced = run_dataset(DEMO, tmp_path / "sliced", executor=executor)
    assert plain.exit_code == sliced.exit_code
    assert len(executor.pickled_bytes) == 6
    assert max(executor.pickled_bytes) <= MAX_TASK_BYTES
    assert executor.uncertainties == 6  # computed with each sensor's work, not after
    for name in FILES:
        assert (tmp_path / "sliced" / "demo" / name).read_bytes() == (
            tmp_path / "plain" / "demo" / name
        ).read_bytes(), name
    plain_json, sliced_json = (
        json.loads((tmp_path / side / "demo" / "run.json").read_text())
        for side in ("plain", "sliced")
    )
    assert without_times(sliced_json) == without_times(plain_json)


def test_slices_hold_one_sensor_each_and_weigh_about_the_dataset() -> None:
    dataset = read_dataset(DEMO)
    ids = list(dataset.sensors)
    slices = sensor_slices(dataset, ids)
    for sid, part in slices.items():
        assert list(part.sensors) == [sid]
        assert set(part.poses["sensor_id"].unique()) == {sid}
        assert part.monitoring_stream is None
    whole = len(pickle.dumps(dataset))
    total = sum(len(pickle.dumps(part)) for part in slices.values())
    assert total <= MAX_SLICES_OVER_DATASET * whole, (total, whole)


def test_sensor_batches_are_contiguous_balanced_and_a_few_per_worker_thread() -> None:
    from pipelines.flows.slices import BATCHES_PER_WORKER_THREAD, sensor_batches

    ids = [f"S{i}" for i in range(48)]
    batches = sensor_batches(ids, 2)
    assert len(batches) == 2 * BATCHES_PER_WORKER_THREAD
    assert [sid for batch in batches for sid in batch] == ids  # in order, each sensor once
    assert {len(batch) for batch in batches} == {6}
    uneven = sensor_batches(ids[:11], 1)
    assert [len(batch) for batch in uneven] == [3, 3, 3, 2]
    assert sensor_batches(ids[:3], 64) == [["S0"], ["S1"], ["S2"]]  # one sensor per task
    assert sensor_batches(ids[:5], 0) == sensor_batches(ids[:5], 1)
    assert sensor_batches([], 2) == []
