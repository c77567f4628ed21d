"""Fixtures of the calibration tests; makes calibration_twin importable under importlib mode."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from calibration_twin import SENSORS, Sensor


@pytest.fixture(params=sorted(SENSORS))
def sensor(request: pytest.FixtureRequest) -> Sensor:
    """Each known-truth sensor in turn."""
    return SENSORS[str(request.param)]
