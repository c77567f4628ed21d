"""Makes this folder's and the calibration tests' known-truth twins importable by name
(importlib import mode does not put test folders on sys.path)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[1] / "calibration"))
sys.path.insert(0, str(Path(__file__).parent))
