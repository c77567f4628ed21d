"""Regenerate a simulated dataset: ``python -m pipelines.simulation [OUT] --scenario --seed``.

Without arguments it rewrites the committed demo dataset data/demo (scenario ``demo``, seed
2021) and data/demo.truth.json beside it.
"""

import argparse
from pathlib import Path

from pipelines.simulation.scenarios import SCENARIOS
from pipelines.simulation.twin import simulate
from pipelines.simulation.writer import truth_path, write_dataset

DEMO_SCENARIO = "demo"
DEMO_SEED = 2021
DEMO_FOLDER = Path(__file__).resolve().parents[2] / "data" / "demo"


def main(argv: list[str] | None = None) -> int:
    """Parse the arguments, simulate and write; returns the exit code."""
    parser = argparse.ArgumentParser(prog="python -m pipelines.simulation", description=__doc__)
    parser.add_argument(
        "out",
        nargs="?",
        type=Path,
        default=DEMO_FOLDER,
        help="dataset folder to (re)write (default: the repo's data/demo)",
    )
    parser.add_argument("--scenario", choices=sorted(SCENARIOS), default=DEMO_SCENARIO)
    parser.add_argument("--seed", type=int, default=DEMO_SEED)
    args = parser.parse_args(argv)
    folder = write_dataset(simulate(SCENARIOS[args.scenario], args.seed), args.out, overwrite=True)
    print(f"wrote {folder} and {truth_path(folder)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
