"""Shared fixtures of the nightly tests: the fake pipeline module and small inboxes."""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

HERE = Path(__file__).parent


def _load_fakes() -> ModuleType:
    if "nightly_fakes" in sys.modules:
        return sys.modules["nightly_fakes"]
    spec = importlib.util.spec_from_file_location("nightly_fakes", HERE / "nightly_fakes.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["nightly_fakes"] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def fakes() -> ModuleType:
    """The nightly_fakes module (fake pipeline + dataset writer)."""
    return _load_fakes()


SENSORS = {
    "S1": ((10.0, 20.0, 30.0), (0.0, 0.0, 1.0)),
    "S2": ((-5.0, 1.0, 2.0), (0.0, 0.6, 0.8)),
}


@pytest.fixture
def make_dataset(fakes: ModuleType) -> Callable[..., Path]:
    """Write a fake dataset: ``make_dataset(folder, dataset_id, sensors=None, **flags)``."""

    def make(folder: Path, dataset_id: str, sensors: Any = None, **flags: Any) -> Path:
        path: Path = fakes.write_dataset(folder, dataset_id, sensors or SENSORS, **flags)
        return path

    return make


class CountingProcess:
    """Wraps the fake pipeline and records the dataset folders it was called on."""

    def __init__(self, fakes: ModuleType) -> None:
        self.calls: list[Path] = []
        self._fakes = fakes

    def __call__(self, dataset_dir: Path, out_dir: Path, *, settings: Any = None) -> Any:
        self.calls.append(Path(dataset_dir))
        return self._fakes.fake_process(dataset_dir, out_dir, settings=settings)


@pytest.fixture
def counting_process(fakes: ModuleType) -> CountingProcess:
    """A fresh call-recording fake pipeline."""
    return CountingProcess(fakes)
