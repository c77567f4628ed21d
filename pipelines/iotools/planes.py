"""The calibration plane at pose 0 (CPCS) from plane.csv, plane_points.csv or a point cloud.

- plane.csv gives n · p + d = 0 at any scale; it is normalised (method.md §2).
- plane_points.csv gives CMM points; they are screened for outliers first
  (:func:`screen_plane_points`: least-squares fit, reject points whose residual exceeds
  max(k · 1.4826 · MAD, floor), refit, until the set is stable), then the plane is the orthogonal
  least-squares fit (:func:`pipelines.geometry.fit_plane`) of the kept points, per station when the
  file has ``sensor_id``. Rejected points go to the quarantine (rule :data:`OUTLIER_RULE`).
- calibration/plane_points.ply|pcd|xyz is read with open3d (the optional extra ``pointcloud``):
  RANSAC (``segment_plane``) rejects gross outliers, then the exact least-squares plane is fitted
  to the inliers with ``fit_plane``.
"""

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
from numpy.typing import NDArray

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

#: Plane-point screening: reject |residual| > max(OUTLIER_K · 1.4826 · MAD, OUTLIER_FLOOR_MM).
#: 1.4826 · MAD estimates σ of Gaussian residuals; k = 5 keeps a Gaussian point with
#: probability 1 − 6e-7. The floor (5 µm, the order of a fine plane's flatness) stops a near
#: perfect plane (MAD → 0) from rejecting its own form.
OUTLIER_K = 5.0
OUTLIER_FLOOR_MM = 0.005
OUTLIER_MAX_ROUNDS = 10
OUTLIER_RULE = "plane point is an outlier (farther from the fitted plane than the threshold)"

#: A coordinate beyond ±this [mm] (1 km) is no point of a calibration plane: a typo, an unset
#: value (1e300), a wrong unit by far. Such points are refused by name before any fit.
ABSURD_MM = 1e6
ABSURD_RULE = f"plane point is absurd (a coordinate beyond ±{ABSURD_MM:g} mm)"
#: Unit check of a point cloud against the CPCS datum holes (same artefact, same frame): the
#: cloud's spread (RMS distance to its centroid) over the holes' spread. A plane patch is
#: smaller than the part, but not 100 times smaller or larger; a cloud in m (or µm) read as mm
#: is 1000 times off.
SCALE_RATIO_LIMIT = 100.0
LIKELY_UNITS = (("m", 1000.0), ("cm", 10.0), ("µm", 1e-3))
_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")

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
        Points rejected: by RANSAC (point clouds) or by the screening of plane_points.csv.
    screened : ScreenedPoints or None
        For plane_points.csv: every point of the station and which were kept (for a later fit of
        a form surface on the same points); None otherwise.
    """

    file: str
    sensor_id: str | None
    n_points: int = 0
    rms_um: float | None = None
    n_outliers: int = 0
    screened: "ScreenedPoints | None" = None


@dataclass(frozen=True)
class ScreenedPoints:
    """Plane points after outlier screening (:func:`screen_plane_points`).

    Attributes
    ----------
    points_mm : array, shape (n, 3)
        Every point given, in CPCS [mm].
    inliers : array of bool, shape (n,)
        True for the points kept.
    plane : Plane
        The least-squares plane of the kept points.
    residuals_um : array, shape (n,)
        Signed distance of every point to that plane [µm].
    threshold_um : float
        The rejection threshold of the last round [µm].
    """

    points_mm: NDArray[np.float64]
    inliers: NDArray[np.bool_]
    plane: Plane
    residuals_um: NDArray[np.float64]
    threshold_um: float

    @property
    def n_outliers(self) -> int:
        """Points rejected."""
        return int((~self.inliers).sum())


def screen_plane_points(
    points_mm: NDArray[np.float64],
    *,
    k: float = OUTLIER_K,
    floor_mm: float = OUTLIER_FLOOR_MM,
    max_rounds: int = OUTLIER_MAX_ROUNDS,
) -> ScreenedPoints:
    """Reject gross outliers from plane points, then fit the plane to the rest.

    Each round fits the least-squares plane to the points kept so far, takes the residuals of
    *all* points (so a point wrongly rejected early can come back), and keeps those with
    |r − median(r_kept)| ≤ max(k · 1.4826 · MAD(r_kept), floor). It stops when the kept set no
    longer changes (or after ``max_rounds``). Fewer than 3 points kept, or collinear points,
    raise :class:`~pipelines.errors.DegenerateGeometryError` (from ``fit_plane``).
    """
    points = np.asarray(points_mm, dtype=np.float64)
    inliers = np.ones(points.shape[0], dtype=bool)
    plane = fit_plane(points)
    threshold_mm = floor_mm
    for _ in range(max_rounds):
        residuals = plane.signed_distance_mm(points)
        kept = residuals[inliers]
        centre = float(np.median(kept))
        mad = float(np.median(np.abs(kept - centre)))
        threshold_mm = max(k * 1.4826 * mad, floor_mm)
        new = np.abs(residuals - centre) <= threshold_mm
        if np.array_equal(new, inliers) or int(new.sum()) < 3:
            break
        inliers = new
        plane = fit_plane(points[inliers])
    return ScreenedPoints(
        points_mm=points,
        inliers=inliers,
        plane=plane,
        residuals_um=plane.signed_distance_mm(points) * 1e3,
        threshold_um=threshold_mm * 1e3,
    )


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
    frame: pl.DataFrame,
    relpath: str,
    quarantined: Sequence[QuarantinedRows],
    outliers: list[QuarantinedRows] | None = None,
) -> PlaneResult:
    """Screened least-squares planes through plane_points.csv rows, per station when sensor_id
    is given. The rejected points are appended to ``outliers`` (one entry for the file)."""
    shared = frame["sensor_id"].null_count() == frame.height
    if shared and frame.is_empty():
        raise InputError(f"no valid plane points: {_why_none(relpath, quarantined)}", file=relpath)
    planes: dict[str | None, Plane] = {}
    sources: dict[str | None, PlaneSource] = {}
    errors: dict[str, str] = {}
    rejected: list[pl.DataFrame] = []
    groups = [(None, frame)] if shared else frame.group_by("sensor_id", maintain_order=True)
    absurd_rows: list[pl.DataFrame] = []
    for key, group in groups:
        station = None if key is None else str(key[0])
        points = group.select("x_mm", "y_mm", "z_mm").to_numpy().astype(np.float64)
        absurd = ~np.all(np.abs(points) <= ABSURD_MM, axis=1)
        if absurd.any():  # before the fit: 1e300 squared is inf, and every point looks bad
            absurd_rows.append(group.filter(pl.Series(absurd)))
            group, points = group.filter(pl.Series(~absurd)), points[~absurd]
        try:
            screened = screen_plane_points(points)
            planes[station], source = _fit(points[screened.inliers], relpath, station)
        except DegenerateGeometryError as exc:
            if station is None:
                raise InputError(f"cannot fit the calibration plane: {exc}", file=relpath) from None
            errors[station] = f"{relpath}: {exc}"
            continue
        sources[station] = PlaneSource(
            file=relpath,
            sensor_id=station,
            n_points=source.n_points,
            rms_um=source.rms_um,
            n_outliers=screened.n_outliers,
            screened=screened,
        )
        if screened.n_outliers:
            rejected.append(group.filter(pl.Series(~screened.inliers)))
    if absurd_rows and outliers is not None:
        rows = pl.concat(absurd_rows).sort(LINE)
        outliers.append(QuarantinedRows(table=relpath, rule=ABSURD_RULE, rows=rows))
    if rejected and outliers is not None:
        rows = pl.concat(rejected).sort(LINE)
        outliers.append(QuarantinedRows(table=relpath, rule=OUTLIER_RULE, rows=rows))
    return planes, sources, errors


def _open3d() -> Any:
    try:
        import open3d
    except ImportError as exc:
        raise InputError(f"{POINTCLOUD_EXTRA_MESSAGE} ({exc})") from None
    return open3d


def spread_mm(points_mm: NDArray[np.float64]) -> float:
    """RMS distance of points (n, 3) [mm] to their centroid [mm]."""
    centred = points_mm - points_mm.mean(axis=0)
    return float(np.sqrt(np.mean(np.sum(centred**2, axis=1))))


def scale_problem(
    points_mm: NDArray[np.float64], reference_mm: NDArray[np.float64] | None
) -> str | None:
    """Why a cloud's points are not in mm, judged by the datum holes of the same artefact, or
    None. The cloud's spread over the holes' spread beyond 1/:data:`SCALE_RATIO_LIMIT` …
    :data:`SCALE_RATIO_LIMIT` is refused, naming the unit that brings it closest to 1."""
    if reference_mm is None or reference_mm.shape[0] < 2 or points_mm.shape[0] < 2:
        return None
    cloud, holes = spread_mm(points_mm), spread_mm(reference_mm)
    if not (cloud > 0 and holes > 0):
        return None
    ratio = cloud / holes
    if 1.0 / SCALE_RATIO_LIMIT <= ratio <= SCALE_RATIO_LIMIT:
        return None
    unit, _ = min(LIKELY_UNITS, key=lambda u: abs(np.log(ratio * u[1])))
    return (
        f"the points spread {cloud:.3g} mm around their centre, the CPCS datum holes "
        f"{holes:.3g} mm ({ratio:.2g} times): the cloud is likely in {unit}, not mm; convert "
        "it to mm"
    )


def planes_from_cloud(
    path: Path,
    relpath: str,
    warnings: list[str],
    reference_mm: NDArray[np.float64] | None = None,
) -> PlaneResult:
    """One plane for all stations from a PLY/PCD/XYZ cloud: RANSAC inliers, then least squares.

    Non-finite and absurd points (beyond ±:data:`ABSURD_MM`) are dropped with a warning; the
    rest is checked against ``reference_mm`` (the CPCS datum holes, (m, 3) [mm]) for its unit
    (:func:`scale_problem`).

    Raises
    ------
    InputError
        open3d is not installed, the file has fewer than 3 usable points, its unit is not mm,
        or the inliers do not define a plane.
    """
    o3d = _open3d()
    o3d.utility.random.seed(RANSAC_SEED)
    cloud = o3d.io.read_point_cloud(str(path))
    points = np.asarray(cloud.points, dtype=np.float64)
    read = points.shape[0]
    finite = np.all(np.isfinite(points), axis=1)
    sane = finite & np.all(np.abs(np.where(finite[:, None], points, 0.0)) <= ABSURD_MM, axis=1)
    if not sane.all():
        if (~finite).any():
            warnings.append(f"{relpath}: {int((~finite).sum())} non-finite point(s) ignored")
        if (finite & ~sane).any():
            warnings.append(
                f"{relpath}: {int((finite & ~sane).sum())} point(s) with a coordinate beyond "
                f"±{ABSURD_MM:g} mm ignored"
            )
        cloud = cloud.select_by_index(np.flatnonzero(sane).tolist())
        points = points[sane]
    if points.shape[0] < 3:
        raise InputError(
            f"a point cloud needs at least 3 usable points, got {points.shape[0]} of {read} read",
            file=relpath,
        )
    problem = scale_problem(points, reference_mm)
    if problem is not None:
        raise InputError(problem, file=relpath)
    try:
        _, inliers = cloud.segment_plane(
            distance_threshold=RANSAC_THRESHOLD_MM, ransac_n=3, num_iterations=RANSAC_ITERATIONS
        )
    except RuntimeError as exc:  # open3d's own text, with terminal colour codes
        reason = _ANSI.sub("", str(exc)).strip()
        raise InputError(
            f"cannot fit the calibration plane (RANSAC: {reason})", file=relpath
        ) from None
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
