"""Calibration plane from a point cloud: RANSAC rejects outliers, least squares fits the inliers."""

import importlib.util
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from pipelines.errors import InputError
from pipelines.geometry import fit_plane
from pipelines.iotools import dataset_content_hash, read_dataset

MakeDataset = Callable[..., Path]
HAS_OPEN3D = importlib.util.find_spec("open3d") is not None
# 1 µm noise over ±50 mm with 300 points: slope SD ≈ 1e-3 / (29 · √300) ≈ 2e-6; 5 SD.
ATOL_NORMAL = 1e-5
ATOL_OFFSET_MM = 1e-4  # 0.1 µm


def _ply(points: np.ndarray) -> str:
    header = (
        "ply\nformat ascii 1.0\n"
        f"element vertex {len(points)}\n"
        "property float64 x\nproperty float64 y\nproperty float64 z\n"
        "end_header\n"
    )
    return header + "".join(f"{x:.9f} {y:.9f} {z:.9f}\n" for x, y, z in points)


def _cloud(seed: int = 3) -> tuple[np.ndarray, np.ndarray, float]:
    """300 points on a tilted plane (1 µm noise) and 30 gross outliers 1–5 mm off it."""
    rng = np.random.default_rng(seed)
    normal = np.array([0.01, -0.02, 1.0])
    normal /= np.linalg.norm(normal)
    offset = -28.0
    u = np.cross(normal, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    ab = rng.uniform(-50, 50, size=(300, 2))
    on = -offset * normal + ab[:, :1] * u + ab[:, 1:] * v
    on += rng.normal(0.0, 1e-3, size=(300, 1)) * normal
    bad = -offset * normal + rng.uniform(-50, 50, size=(30, 1)) * u
    bad += rng.uniform(1.0, 5.0, size=(30, 1)) * normal
    return np.vstack([on, bad]), normal, offset


@pytest.mark.skipif(not HAS_OPEN3D, reason="open3d (optional extra 'pointcloud') is not installed")
def test_ply_with_outliers(make_dataset: MakeDataset) -> None:
    points, normal, offset = _cloud()
    root = make_dataset(
        **{"calibration/plane.csv": None, "calibration/plane_points.ply": _ply(points)}
    )
    ds = read_dataset(root)
    plane = ds.plane_for("S1")
    np.testing.assert_allclose(plane.normal, normal, atol=ATOL_NORMAL)
    # exactly the least-squares plane of the true inliers: every outlier was rejected
    reference = fit_plane(points[:300])
    np.testing.assert_allclose(plane.normal, reference.normal, atol=1e-12)
    assert plane.offset_mm == pytest.approx(reference.offset_mm, abs=1e-9)
    assert plane.offset_mm == pytest.approx(offset, abs=ATOL_OFFSET_MM)
    source = ds.plane_sources[None]
    assert (source.n_points, source.n_outliers) == (300, 30)
    assert source.rms_um == pytest.approx(1.0, rel=0.2)
    assert ds.warnings == (
        "calibration/plane_points.ply: RANSAC kept 300 of 330 points "
        "(30 farther than 0.05 mm from the plane)",
    )
    assert "calibration/plane_points.ply" in ds.files
    assert ds.content_hash == dataset_content_hash(root)


@pytest.mark.skipif(not HAS_OPEN3D, reason="open3d (optional extra 'pointcloud') is not installed")
def test_plane_csv_shadows_a_cloud(make_dataset: MakeDataset) -> None:
    points, _, _ = _cloud()
    ds = read_dataset(make_dataset(**{"calibration/plane_points.ply": _ply(points)}))
    assert ds.warnings == (
        "calibration/plane_points.ply ignored: calibration/plane.csv gives the plane",
    )
    assert "calibration/plane_points.ply" not in ds.files


def test_missing_open3d_message(monkeypatch: pytest.MonkeyPatch, make_dataset: MakeDataset) -> None:
    import builtins

    real_import = builtins.__import__

    def fake_import(name: str, *args: object, **kwargs: object) -> object:
        if name == "open3d":
            raise ImportError("No module named 'open3d'")
        return real_import(name, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(builtins, "__import__", fake_import)
    root = make_dataset(
        **{
            "calibration/plane.csv": None,
            "calibration/plane_points.xyz": "0 0 28\n1 0 28\n0 1 28\n",
        }
    )
    with pytest.raises(
        InputError,
        match=r"^reading point clouds needs the optional extra: "
        r"pip install 'microdisp\[pointcloud\]'",
    ):
        read_dataset(root)
