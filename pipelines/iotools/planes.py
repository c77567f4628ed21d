"""The calibration plane at pose 0 (CPCS) from plane.csv, plane_points.csv or a point cloud.

- plane.csv gives n · p + d = 0 at any scale; it is normalised (METHOD.md §2).
- plane_points.csv gives CMM points; the plane is the orthogonal least-squares fit
  (:func:`pipelines.geometry.fit_plane`), per station when the file has ``sensor_id``.
- calibration/plane_points.ply|pcd|xyz is read with open3d (the optional extra ``pointcloud``):
  RANSAC (``segment_plane``) rejects gross outliers, then the exact least-squares plane is fitted
  to the inliers with ``fit_plane``.
"""

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from pipelines.errors import DegenerateGeometryError, InputError
from pipelines.geometry import Plane, fit_plane
from pipelines.iotools.tables import LINE, QuarantinedRows

#: RANSAC inlier distance for point clouds [mm]: well above CMM noise and plane flatness (µm),
#: well below fixtures or edges caught in a scan.
RANSAC_THRESHOLD_MM = 0.05
RANSAC_ITERATIONS = 2000
RANSAC_SEED = 0
POINTCLOUD_EXTRA_MESSAGE = (
    "reading point clouds needs the optional extra: pip install 'microdisp[pointcloud]'"
)

PlaneResult = tuple[dict[str | None, Plane], dict[str | None, "PlaneSource"], dict[str, str]]


@dataclass(frozen=True)
class PlaneSource:
    """Where one plane came from.

    Attributes
    ----------
    file : str
        The file, relative to the dataset.
    sensor_id : str or None
        The station, or None for a plane shared by all stations.
    n_points : int
        Points used by the fit (0 for plane.csv coefficients).
    rms_um : float or None
        RMS orthogonal distance of the used points to the fitted plane [µm]; None for coefficients.
    n_outliers : int
        Points rejected by RANSAC (point clouds only).
    """

    file: str
    sensor_id: str | None
    n_points: int = 0
    rms_um: float | None = None
    n_outliers: int = 0


def _why_none(relpath: str, quarantined: Sequence[QuarantinedRows]) -> str:
    if not quarantined:
        return "the file has a header but no rows"
    rules = ", ".join(f"{q.count} × {q.rule}" for q in quarantined)
    return f"every row was excluded ({rules})"


def planes_from_coefficients(
    frame: pl.DataFrame, relpath: str, quarantined: Sequence[QuarantinedRows]
) -> PlaneResult:
    """Planes from plane.csv rows (nx, ny, nz, d_mm; optional sensor_id), normalised."""
    shared = frame["sensor_id"].null_count() == frame.height
    if shared and frame.height > 1:
        raise InputError(
            "expected one plane row (or a sensor_id column for one plane per station), "
            f"got {frame.height}",
            file=relpath,
            line=int(frame[LINE][1]),
        )
    if frame.is_empty():
        if shared:
            raise InputError(
                f"no valid calibration plane: {_why_none(relpath, quarantined)}", file=relpath
            )
        return {}, {}, {}
    coefficients = frame.select("nx", "ny", "nz").to_numpy()
    offsets = frame["d_mm"].to_numpy()
    keys: list[str | None] = [None] if shared else list(frame["sensor_id"])
    planes: dict[str | None, Plane] = {}
    sources: dict[str | None, PlaneSource] = {}
    for key, normal, offset in zip(keys, coefficients, offsets, strict=True):
        planes[key] = Plane.from_coefficients(normal, float(offset))
        sources[key] = PlaneSource(file=relpath, sensor_id=key)
    return planes, sources, {}


def _fit(
    points_mm: np.ndarray[Any, np.dtype[np.float64]], relpath: str, key: str | None
) -> tuple[Plane, PlaneSource]:
    plane = fit_plane(points_mm)
    rms_um = float(np.sqrt(np.mean(plane.signed_distance_mm(points_mm) ** 2)) * 1e3)
    return plane, PlaneSource(file=relpath, sensor_id=key, n_points=len(points_mm), rms_um=rms_um)


def planes_from_points(
    frame: pl.DataFrame, relpath: str, quarantined: Sequence[QuarantinedRows]
) -> PlaneResult:
    """Least-squares planes through plane_points.csv rows, per station when sensor_id is given."""
    shared = frame["sensor_id"].null_count() == frame.height
    if shared and frame.is_empty():
        raise InputError(f"no valid plane points: {_why_none(relpath, quarantined)}", file=relpath)
    planes: dict[str | None, Plane] = {}
    sources: dict[str | None, PlaneSource] = {}
    errors: dict[str, str] = {}
    groups = [(None, frame)] if shared else frame.group_by("sensor_id", maintain_order=True)
    for key, group in groups:
        station = None if key is None else str(key[0])
        points = group.select("x_mm", "y_mm", "z_mm").to_numpy().astype(np.float64)
        try:
            planes[station], sources[station] = _fit(points, relpath, station)
        except DegenerateGeometryError as exc:
            if station is None:
                raise InputError(f"cannot fit the calibration plane: {exc}", file=relpath) from None
            errors[station] = f"{relpath}: {exc}"
    return planes, sources, errors


def _open3d() -> Any:
    try:
        import open3d
    except ImportError as exc:
        raise InputError(f"{POINTCLOUD_EXTRA_MESSAGE} ({exc})") from None
    return open3d


def planes_from_cloud(path: Path, relpath: str, warnings: list[str]) -> PlaneResult:
    """One plane for all stations from a PLY/PCD/XYZ cloud: RANSAC inliers, then least squares.

    Raises
    ------
    InputError
        open3d is not installed, the file has no points, or the inliers do not define a plane.
    """
    o3d = _open3d()
    o3d.utility.random.seed(RANSAC_SEED)
    cloud = o3d.io.read_point_cloud(str(path))
    points = np.asarray(cloud.points, dtype=np.float64)
    if points.shape[0] < 3:
        raise InputError(
            f"a point cloud needs at least 3 points, read {points.shape[0]}", file=relpath
        )
    if not np.all(np.isfinite(points)):
        finite = np.all(np.isfinite(points), axis=1)
        warnings.append(f"{relpath}: {int((~finite).sum())} non-finite point(s) ignored")
        cloud = cloud.select_by_index(np.flatnonzero(finite).tolist())
        points = points[finite]
    _, inliers = cloud.segment_plane(
        distance_threshold=RANSAC_THRESHOLD_MM, ransac_n=3, num_iterations=RANSAC_ITERATIONS
    )
    kept = points[np.asarray(inliers, dtype=np.int64)]
    try:
        plane, source = _fit(kept, relpath, None)
    except DegenerateGeometryError as exc:
        raise InputError(f"cannot fit the calibration plane: {exc}", file=relpath) from None
    outliers = points.shape[0] - kept.shape[0]
    source = PlaneSource(
        file=relpath,
        sensor_id=None,
        n_points=kept.shape[0],
        rms_um=source.rms_um,
        n_outliers=outliers,
    )
    if outliers:
        warnings.append(
            f"{relpath}: RANSAC kept {kept.shape[0]} of {points.shape[0]} points "
            f"({outliers} farther than {RANSAC_THRESHOLD_MM} mm from the plane)"
        )
    return {None: plane}, {None: source}, {}
