"""The calibration layer is pure maths: importing it loads neither polars nor prefect."""

import subprocess
import sys


def test_calibration_imports_neither_polars_nor_prefect() -> None:
    code = (
        "import pipelines.calibration, sys; "
        "assert 'polars' not in sys.modules and 'prefect' not in sys.modules, "
        "sorted(m for m in sys.modules if m.split('.')[0] in ('polars', 'prefect'))"
    )
    completed = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=False, timeout=120
    )
    assert completed.returncode == 0, completed.stderr
