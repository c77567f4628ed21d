"""Degenerate pose designs are refused with a message that says what is missing."""

import numpy as np
import pytest
from calibration_twin import SENSORS, simulate

from pipelines.calibration import calibrate, check_observability
from pipelines.errors import ObservabilityError

SENSOR = SENSORS["table2"]
STEPS = np.arange(-2, 3) * 0.3  # tilts [deg]
MOVES = np.arange(-10, 11) * 0.1  # normal translations [mm]


def _poses(
    alpha: np.ndarray,
    beta: np.ndarray,
    n_mm: np.ndarray,
    l_mm: np.ndarray | None = None,
    m_mm: np.ndarray | None = None,
) -> np.ndarray:
    zeros = np.zeros(alpha.size)
    return np.column_stack(
        [alpha, beta, zeros, zeros if l_mm is None else l_mm, zeros if m_mm is None else m_mm, n_mm]
    )


def _grid(*axes: np.ndarray) -> list[np.ndarray]:
    return [a.ravel() for a in np.meshgrid(*axes, indexing="ij")]


def test_translation_only_poses_leave_t_unobservable() -> None:
    l_mm, m_mm, n_mm = _grid(MOVES[::4], MOVES[::4], MOVES[::2])
    poses = _poses(0 * l_mm, 0 * l_mm, n_mm, l_mm, m_mm)
    normals, offsets, delta = simulate(SENSOR, poses, np.random.default_rng(0))
    with pytest.raises(ObservabilityError, match=r"^poses never tilt the plane: t is unobservable"):
        calibrate(normals, offsets, delta)


def test_fewer_than_five_poses() -> None:
    poses = np.repeat(
        _poses(
            np.array([0.3, -0.3, 0.0, 0.0]),
            np.array([0.0, 0.3, -0.3, 0.0]),
            np.array([0.0, 0.5, -0.5, 1.0]),
        ),
        3,
        axis=0,
    )
    normals, offsets, delta = simulate(SENSOR, poses, np.random.default_rng(0))
    with pytest.raises(
        ObservabilityError,
        match=r"^only 4 distinct poses among 12 samples \(told "
        r"apart by \(normal, offset\)\): at least 5 are needed",
    ):
        calibrate(normals, offsets, delta)
    with pytest.raises(
        ObservabilityError,
        match=r"^only 4 distinct poses among 12 samples \(told "
        r"apart by \(normal, reading\)\)",
    ):
        check_observability(normals, delta)


def test_tilt_about_one_axis_only_names_the_missing_axis() -> None:
    alpha, n_mm = _grid(STEPS, MOVES)
    normals, offsets, delta = simulate(
        SENSOR, _poses(alpha, 0 * alpha, n_mm), np.random.default_rng(0)
    )
    with pytest.raises(
        ObservabilityError,
        match=r"^poses tilt the plane about one axis only, "
        r"\(1\.000, 0\.000, 0\.000\): O along that axis is unobservable; add tilts "
        r"about \(0\.000, 1\.000, 0\.000\)",
    ):
        calibrate(normals, offsets, delta)
    beta, n_mm = _grid(STEPS, MOVES)
    normals, offsets, delta = simulate(
        SENSOR, _poses(0 * beta, beta, n_mm), np.random.default_rng(0)
    )
    with pytest.raises(
        ObservabilityError,
        match=r"one axis only, \(0\.000, 1\.000, 0\.000\): .* add "
        r"tilts about \(1\.000, 0\.000, 0\.000\)",
    ):
        check_observability(normals, delta, offsets)


def test_constant_readings_cannot_separate_o_and_t() -> None:
    # Pure tilts about a pivot where the beam meets the plane: every reading is the same 2 mm.
    alpha, beta = _grid(STEPS, STEPS)
    pivot = SENSOR.origin_mm + 2.0 * SENSOR.direction
    normals, offsets, delta = simulate(
        SENSOR, _poses(alpha, beta, 0 * alpha), np.random.default_rng(0), pivot_mm=tuple(pivot)
    )
    with pytest.raises(
        ObservabilityError,
        match=r"^readings never change \(spread [0-9.e+-]+ µm "
        r"over 25 samples\): O and t cannot be separated",
    ):
        calibrate(normals, offsets, delta)


def test_plane_that_never_moves_along_its_normal() -> None:
    # Pure tilts about a pivot on the plane but off the beam: readings change, yet every plane
    # passes through the pivot, which makes Eq. 15 homogeneous in (O − c, t).
    alpha, beta = _grid(STEPS, STEPS)
    pivot = SENSOR.origin_mm + 2.0 * SENSOR.direction + [30.0, 20.0, 0.0]
    normals, offsets, delta = simulate(
        SENSOR, _poses(alpha, beta, 0 * alpha), np.random.default_rng(0), pivot_mm=tuple(pivot)
    )
    point = r"\({:.3f}, {:.3f}, {:.3f}\)".format(*pivot)
    with pytest.raises(
        ObservabilityError,
        match=r"^the plane never moves along its normal: every "
        rf"pose passes through the point {point} mm",
    ):
        calibrate(normals, offsets, delta)
    # Without the offsets the same design shows up as a rank-deficient Jacobian.
    with pytest.raises(
        ObservabilityError,
        match=r"^the poses do not separate the unknowns of Eq. 15: "
        r"Jacobian rank 5 of 6, condition number inf",
    ):
        check_observability(normals, delta)


def test_paper_grid_passes() -> None:
    alpha, beta, n_mm = _grid(STEPS, STEPS, MOVES)
    normals, offsets, delta = simulate(SENSOR, _poses(alpha, beta, n_mm), np.random.default_rng(0))
    check_observability(normals, delta, offsets)
    check_observability(normals, delta)


def test_shapes_are_checked() -> None:
    with pytest.raises(ValueError, match=r"normals must have shape \(n, 3\), got \(4,\)"):
        check_observability(np.zeros(4), np.zeros(4))
    with pytest.raises(ValueError, match=r"delta_mm must have shape \(4,\), got \(3,\)"):
        check_observability(np.zeros((4, 3)), np.zeros(3))
    with pytest.raises(ValueError, match=r"offsets_mm must have shape \(4,\), got \(5,\)"):
        check_observability(np.zeros((4, 3)), np.zeros(4), np.zeros(5))
