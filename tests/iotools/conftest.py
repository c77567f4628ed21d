"""Small hand-made datasets for the ingest tests (no dependence on data/demo/).

:func:`make_dataset` writes a valid dataset of two sensors from known truth with the forward model,
as plain text files, and lets a test override any file's text before writing.
"""

from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import pytest

from pipelines.geometry import Plane, rotation_matrices, transport_plane
from pipelines.simulation.forward import exact_readings_mm

TRUTH = {
    "S1": (np.array([1.0, 2.0, 30.0]), np.array([0.0, 0.0, -1.0])),
    "S2": (np.array([-2.0, 1.0, 31.0]), np.array([0.05, -0.03, -1.0])),
}
PLANE0 = Plane.from_coefficients([0.0, 0.0, 1.0], -28.0)  # z = 28 mm
POSE_HEADER = "sensor_id,repeat,sample,alpha_deg,beta_deg,gamma_deg,l_mm,m_mm,n_mm,delta_mm"


def poses() -> np.ndarray:
    """(α, β, γ, l, m, n) of 18 poses that tilt about X and Y and move along the normal."""
    tilts = np.array([-0.3, 0.0, 0.3])
    alpha, beta, n = np.meshgrid(tilts, tilts, [-0.2, 0.2], indexing="ij")
    zeros = np.zeros(alpha.size)
    return np.column_stack([alpha.ravel(), beta.ravel(), zeros, zeros, zeros, n.ravel()])


def pose_rows(sensor_id: str) -> list[str]:
    """CSV rows of one sensor's noise-free calibration log."""
    design = poses()
    origin, direction = TRUTH[sensor_id]
    direction = direction / np.linalg.norm(direction)
    normals, offsets = transport_plane(
        PLANE0, rotation_matrices(np.deg2rad(design[:, :3])), design[:, 3:]
    )
    delta = exact_readings_mm(origin, direction, normals, offsets)
    return [
        f"{sensor_id},0,{i}," + ",".join(f"{v:.6f}" for v in pose) + f",{d:.9f}"
        for i, (pose, d) in enumerate(zip(design, delta, strict=True))
    ]


def base_files() -> dict[str, str]:
    """relpath → text of a small valid dataset with every table."""
    holes = {"H1": (0, 0, 0), "H2": (100, 0, 0), "H3": (0, 100, 0), "H4": (100, 100, 5)}
    tracker = [
        f"{sid},{hid},{x + 1000 * k:.3f},{y:.3f},{z:.3f},0.01"
        for k, sid in enumerate(TRUTH)
        for hid, (x, y, z) in holes.items()
    ]
    return {
        "dataset.toml": '[dataset]\nid = "tiny"\ndescription = "test"\n\n'
        "[hexapod]\npivot_mm = [0.0, 0.0, 0.0]\n\n[calibration]\nbins = 5\n",
        "sensors.csv": "sensor_id,positioner,range_min_mm,range_max_mm\n"
        "S1,SP 1,0.5,4.5\nS2,SP 2,0.5,4.5\n",
        "calibration/poses.csv": "\n".join([POSE_HEADER, *pose_rows("S1"), *pose_rows("S2")])
        + "\n",
        "calibration/plane.csv": "nx,ny,nz,d_mm\n0,0,2,-56\n",
        "calibration/datum_holes.csv": "hole_id,x_mm,y_mm,z_mm\n"
        + "".join(f"{h},{x},{y},{z}\n" for h, (x, y, z) in holes.items()),
        "tracker/datum_holes.csv": "sensor_id,hole_id,x_mm,y_mm,z_mm,u_mm\n"
        + "\n".join(tracker)
        + "\n",
        "validation/planes.csv": "sensor_id,pose_id,nx,ny,nz,d_mm\n"
        "S1,V1,0,0,1,-28.1\nS2,V1,0,0,1,-27.9\n",
        "validation/readings.csv": "sensor_id,pose_id,delta_mm\nS1,V1,1.9\nS1,V1,1.91\nS2,V1,3.1\n",
        "monitoring/distances.csv": "sensor_id,time,delta_mm\n"
        "S1,0.0,2.0\nS1,1.0,2.001\nS1,2.0,2.002\nS1,3.0,2.003\n"
        "S2,0.0,3.0\nS2,1.0,3.0\nS2,2.0,2.999\nS2,3.0,2.998\n",
        "monitoring/stages.csv": "stage,start,end\nPrewrite,0.0,1.5\nJoin,1.5,3.0\n",
    }


def write_files(root: Path, files: Mapping[str, str | bytes | None]) -> Path:
    """Write relpath → text (bytes as is; None = do not write)."""
    for relpath, content in files.items():
        if content is None:
            continue
        path = root / relpath
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content, encoding="utf-8")
    return root


MakeDataset = Callable[..., Path]


@pytest.fixture
def make_dataset(tmp_path: Path) -> MakeDataset:
    """Write the base dataset with overrides: ``make_dataset(**{"sensors.csv": "..."})``.

    A value None removes that file; ``name=`` picks the folder name.
    """
    counter = iter(range(1000))

    def make(name: str | None = None, **overrides: str | bytes | None) -> Path:
        files: dict[str, str | bytes | None] = dict(base_files())
        files.update(overrides)
        root = tmp_path / (name or f"ds{next(counter)}")
        root.mkdir()
        return write_files(root, files)

    return make


class Kit:
    """The helpers above, for tests (conftest is not importable under --import-mode=importlib)."""

    POSE_HEADER = POSE_HEADER
    TRUTH = TRUTH
    PLANE0 = PLANE0
    base_files = staticmethod(base_files)
    pose_rows = staticmethod(pose_rows)
    write_files = staticmethod(write_files)


@pytest.fixture
def kit() -> type[Kit]:
    """Helpers to build dataset files: ``kit.base_files()``, ``kit.pose_rows("S1")``, ..."""
    return Kit
