"""Makes the calibration tests' known-truth twin importable here (importlib import mode)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[1] / "calibration"))
