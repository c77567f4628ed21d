"""Run the GCS twin controller on loopback for demos: ``python -m pipelines.acquisition``.

    python -m pipelines.acquisition --scenario planning --seed 7 [--port 0] [--move-time-s 0]
        [--pivot-axes RST] [--travel-mm 17 17 6.5] [--tilt-deg 10 10 21] [--port-file FILE]

Prints ``port N`` (and writes N to --port-file) once listening, then serves until SIGINT or
SIGTERM. Its workspace: the ± box and the H-811-class strut geometry (planning/hexapod.py).
The scenario and seed must be those of the request the plan was made for (the twin's
truths come from them); the DAQ spec ``twin`` reads its sensors.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path
from types import FrameType


def main(argv: list[str] | None = None) -> int:
    import numpy as np

    from pipelines.acquisition.bench import TwinBench
    from pipelines.acquisition.gcs_server import TwinController, Workspace
    from pipelines.planning.hexapod import h811_geometry
    from pipelines.simulation import SCENARIOS

    parser = argparse.ArgumentParser(prog="python -m pipelines.acquisition")
    parser.add_argument("--scenario", default="planning", choices=sorted(SCENARIOS))
    parser.add_argument("--seed", type=int, default=2021)
    parser.add_argument("--noise-seed", type=int, default=0)
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=0)
    parser.add_argument("--port-file", type=Path)
    parser.add_argument("--move-time-s", type=float, default=0.0)
    parser.add_argument("--pivot-axes", default="RST", choices=("RST", "XYZ"))
    parser.add_argument("--travel-mm", type=float, nargs=3, default=(17.0, 17.0, 6.5))
    parser.add_argument("--tilt-deg", type=float, nargs=3, default=(10.0, 10.0, 21.0))
    args = parser.parse_args(argv)
    bench = TwinBench(SCENARIOS[args.scenario], args.seed, np.zeros(3), args.noise_seed)
    workspace = Workspace(tuple(args.travel_mm), tuple(args.tilt_deg), h811_geometry())
    stop = threading.Event()

    def _stop(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    with TwinController(
        bench,
        workspace=workspace,
        pivot_axes=args.pivot_axes,
        move_time_s=args.move_time_s,
        host=args.host,
        port=args.port,
    ) as controller:
        if args.port_file is not None:
            args.port_file.write_text(f"{controller.port}\n", encoding="ascii")
        print(f"port {controller.port}", flush=True)
        while not stop.wait(0.2):
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
