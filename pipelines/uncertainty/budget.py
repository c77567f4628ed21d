"""Type B inputs of a calibration run propagated to (O, t), and the uncertainty budget.

Model (JCGM 100 §4.3, §5; the implicit-function theorem for an estimator, JCGM 102 §6.5):
the fit solves Σ ψ(f_i(θ; p)) ∂f_i/∂θ = 0 for θ = (O, u). An input p that shifts the constraint
f_i by ∂f_i/∂p dp moves the solution by

    dθ/dp = −(Jᵀ W J − μ I_u)⁻¹ Jᵀ W ∂f/∂p,      W = diag(ψ′(f_i)) = result.effective_weights,

μ = result.multiplier_mm2 (the curvature of ‖t‖ = 1 on the tangent block u), so every method
(least squares, dead band, robust) is served by the same code.

Which inputs, and how they are correlated
------------------------------------------
f_i = n_0 · y_i + d_0 with y_i = R_iᵀ (x_i − c − T_i) + c the hit point x_i = O + δ_i t carried
back to pose 0 (Eq. 13 with the pivot c).

- Hexapod pose repeatability u_rot [µrad] per angle (α, β, γ), u_tr [µm] per axis: the actual pose
  differs from the logged one, independently per pose and per repeat, and identically for all
  samples logged at one pose. ∂f_i/∂T = −n_i, ∂f_i/∂a_j = (∂R_i/∂a_j n_0) · (x_i − c − T_i).
  Samples of different poses are independent, which the Type A scatter already holds; only the
  correlation between samples of the same pose is added (zero with one sample per pose). The
  part held by Type A is reported beside it (`in_type_a`), not added twice.
- CMM plane at pose 0: tilts (a, b) about two tangent axes through the calibration spot p_ref and
  a shift h along n_0, u_n [µrad] each tilt, u_d [µm] the shift: ∂f_i/∂(a, b, h) =
  (e₁·(y_i − p_ref), e₂·(y_i − p_ref), 1). Common to every sample and every repeat of a station:
  it does not average down.
- Sensor linearity ±a [µm] (deviation from a straight line, rectangular: u = a/√3): a reading
  error e(δ) of unknown shape, systematic (the same in every repeat), represented by the
  Legendre shapes P_0 … P_3 of w = (δ − δ_mid)/δ_half over the reading window, each at its
  bound: e = Σ_k c_k P_k(w), max |P_k| = 1, each c_k rectangular in ±b_k a, b_k =
  (2k + 1)/2 ∫|P_k| = 1, 1.5, 1.92, 2.2 the largest coefficient an error within ±a can have
  (u = b_k a/√3, JCGM 100 §4.3.7), independent; ∂f_i/∂c_k = (n_i · t) P_k(w_i). The
  design's own sensitivities decide where each shape goes: on the paper's grid the reading
  follows the tilt, so P_1 … P_3 move O across the beam and t; on a planned design less so.
- Plane form error PV [µm] (flatness: the surface within ±PV/2 of its best-fit plane): its
  Taylor modes over the patch the beam sweeps (half-widths s_1, s_2 along the plane's tangent
  axes about the hit points' centroid): the height (u = PV/(2√3)), the two slopes and the three
  curvatures, degree d at the bound (PV/2) (π s/L)^d / d! that a form with no wavelength
  shorter than the CMM patch 2L has (Bernstein's inequality), each rectangular and independent;
  ∂f_i/∂b_m = the mode's value at y_i.
- Hexapod pivot c [µm per axis] (the controller's rotation centre against the true one):
  systematic, ∂f_i/∂c = n_0 − R_i n_0 (Eq. 13), u per axis.
- Residual structure: the reading shapes P_0 … P_5 (over the fitted readings' own span) that
  the fit leaves visible in its residuals (the part of each shape outside the span of the
  fit's own Jacobian, a characteristic included), fitted to the residuals by weighted least
  squares; an amplitude ĉ_k beyond three standard errors is structure the model does not
  absorb, and enters as an uncorrected bias of u = √(ĉ_k² + u(ĉ_k)²) through the same
  sensitivity as the linearity shapes. A shape mostly inside the fit's span is seen through a
  small remainder, and its amplitude is that remainder extrapolated (20× at the visible share
  0.05): an error beyond P_5 then passes for a huge low-order one. So each u is capped at
  b_k A, the largest coefficient of P_k that a reading error within ±A can have, A the larger
  of the linearity bound and the largest structure the residuals show (the fitted visible
  part, at most the largest residual, in reading units): the evidence never states more than
  the data or the class allow. Samples a robust loss gives a negative ψ′ (beyond Tukey's
  inflection) carry no weight in this regression.

A budget keeps Type A and the per-run random sources as covariances and every common-mode
source as a loading L (cov = L Lᵀ, inputs of unit variance), so the mean of repeats averages the
loadings (common-mode terms do not average down) and the covariances (they do, 1/R).
"""

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from functools import cache, cached_property, lru_cache
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipelines.calibration.characteristic import powers
from pipelines.calibration.constraint import expansion, tangent_basis
from pipelines.calibration.result import CalibrationResult
from pipelines.errors import CalibrationError
from pipelines.geometry.covariance import scaled_inverse
from pipelines.geometry.planes import Plane, transport_plane
from pipelines.geometry.rigid import RigidTransform
from pipelines.geometry.rotation import rotation_matrices
from pipelines.settings import DEFAULT_PLANE_PATCH_HALF_MM
from pipelines.uncertainty.jacobian import point_to_plane_jacobian

Array = NDArray[np.float64]
MM_PER_UM = 1e-3
RAD_PER_URAD = 1e-6
SQRT3 = float(np.sqrt(3.0))
#: sources[name] of an input that the dataset did not declare starts with this.
DEFAULT_SOURCE_PREFIX = "default"
#: Reading-error shapes P_0 … P_3 (module docstring).
READING_SHAPE_ORDER = 3


def _legendre_bounds(order: int) -> NDArray[np.float64]:
    """b_k = (2k + 1)/2 ∫₋₁¹ |P_k(w)| dw: the largest coefficient of P_k that a reading error
    within ±1 can have (|c_k| = (2k + 1)/2 |∫ e P_k| ≤ b_k max |e|), k = 0 … order."""
    w = np.linspace(-1.0, 1.0, 200_001)
    values = np.abs(np.polynomial.legendre.legvander(w, order))
    integral = np.sum(0.5 * (values[1:] + values[:-1]), axis=0) * (w[1] - w[0])
    return np.asarray(0.5 * (2 * np.arange(order + 1) + 1) * integral)


@cache
def shape_bounds() -> NDArray[np.float64]:
    """Bound of each shape's coefficient per unit linearity bound: 1, 1.5, 1.92, 2.2 (a sine of
    amplitude a over the window reaches 1.25 a in P_1 and P_2), shape (READING_SHAPE_ORDER + 1,).

    Computed on first use (read-only), not at import: the quadrature is a fixed start-up cost.
    """
    bounds = _legendre_bounds(READING_SHAPE_ORDER)
    bounds.flags.writeable = False
    return bounds


if TYPE_CHECKING:
    #: :func:`shape_bounds`, as a module attribute (looked up lazily by ``__getattr__``).
    SHAPE_BOUNDS: NDArray[np.float64]


def __getattr__(name: str) -> object:
    """``SHAPE_BOUNDS`` on first use (PEP 562)."""
    if name == "SHAPE_BOUNDS":
        return shape_bounds()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


#: Reading shapes P_0 … P_5 are fitted to the residuals (residual structure): the data can show
#: orders the linearity bound does not name.
STRUCTURE_SHAPE_ORDER = 5
#: A residual-structure amplitude counts when |ĉ| exceeds this many standard errors.
STRUCTURE_SIGNIFICANCE = 3.0
#: Curvature ratio (:func:`curvature_ratio`, a sensor's largest over its repeats and methods:
#: the design's) up to which the linear budget is relied on without a check. Above it the
#: weighted and unweighted runs are refitted (:func:`refitted_budget`) and the refits say
#: whether the design is linear (REFIT_CHANGE_LIMIT). The ratio alone does not separate the
#: designs: per sensor the paper's grid measured 0.67-9.26 and plans of 525 poses × 3 repeats
#: 0.18-1.30 (realistic twin, nothing declared, seeds 5000-5006); no grid sensor below 0.5.
LINEAR_RATIO_LIMIT = 0.5
#: Largest factor by which refits may change a standard uncertainty of O_x, O_y, O_z or t from
#: the linear budget's for the design to count as linear (:func:`refit_change`): refits on the
#: planned sensors above LINEAR_RATIO_LIMIT changed u by at most 1.24×, on grid sensors by
#: 1.28-10× (seeds 5000-5001; all but one grid sensor above 1.8×).
REFIT_CHANGE_LIMIT = 1.3
#: A reading shape is visible in the residuals when this share of its norm survives the fit.
VISIBLE_SHARE = 0.05
#: b_k of the residual structure's shapes P_0 … P_5: the ceiling of each amplitude per unit
#: bound of the reading error (the linearity class or the structure the residuals show).
STRUCTURE_BOUNDS = _legendre_bounds(STRUCTURE_SHAPE_ORDER)

#: Source names, in budget order, and what they mean (for run.json and the report).
SOURCES: dict[str, str] = {
    "type_a": "Type A: scatter of the fit residuals (reading noise and every error that is "
    "independent from sample to sample)",
    "hexapod": "hexapod pose repeatability, correlated between the samples of one pose",
    "plane": "CMM uncertainty of the calibration plane at pose 0 (normal and offset)",
    "linearity": "sensor linearity (reading-error shapes P_0 … P_3 over the reading window, each "
    "at the bound, rectangular)",
    "form": "form error of the calibration plane (height, slopes and curvatures over the patch "
    "the beam sweeps, each at its bound, rectangular)",
    "pivot": "hexapod pivot (rotation centre) misplacement, per axis",
    "residual_structure": "residual structure the model does not absorb: reading shapes fitted "
    "to the residuals (uncorrected bias)",
    "registration": "CPCS → WCS registration (datum holes' u through the weighted rigid fit)",
}

#: Error sources no budget models (named in the report).
NOT_MODELLED = (
    "sensor non-linearity beyond the cubic shape (higher orders show in the residuals)",
    "plane form beyond curvature over the swept patch, and wavelengths shorter than the CMM patch",
    "hexapod systematic errors (scale, orthogonality)",
    "temperature and drift during a run",
    "probe glitches and outliers (they show in the residual diagnosis)",
)


@dataclass(frozen=True)
class TypeBInputs:
    """Declared Type B inputs (dataset.toml [uncertainty]); 0 means not declared.

    Attributes
    ----------
    hexapod_rotation_urad : float
        Standard uncertainty (k = 1) of each actual pose angle about the logged one [µrad].
    hexapod_translation_um : float
        Standard uncertainty (k = 1) of each actual pose translation [µm].
    plane_normal_urad : float
        Standard uncertainty of the pose-0 plane's normal, per tilt axis [µrad].
    plane_offset_um : float
        Standard uncertainty of the pose-0 plane's position along its normal at the calibration
        spot [µm].
    cmm_point_um : float
        Standard uncertainty of one CMM point along any axis [µm] (plane points, CPCS datum
        holes).
    linearity_um : float
        Sensor linearity specification: the reading error stays within ±this [µm].
    plane_form_um : float
        Flatness of the calibration plane, peak to valley [µm].
    pivot_um : float
        Standard uncertainty of the hexapod pivot per axis [µm].
    plane_patch_half_mm : float
        Half-width L of the patch the plane's flatness holds over (the CMM's patch) [mm]; it
        bounds the form's slopes and curvatures (module docstring). 0 = the default
        (pipelines.settings.DEFAULT_PLANE_PATCH_HALF_MM).
    sources : dict
        Input name → where its value came from: the manifest, or "default: …" with the
        instrument class (pipelines.settings).
    """

    hexapod_rotation_urad: float = 0.0
    hexapod_translation_um: float = 0.0
    plane_normal_urad: float = 0.0
    plane_offset_um: float = 0.0
    cmm_point_um: float = 0.0
    linearity_um: float = 0.0
    plane_form_um: float = 0.0
    pivot_um: float = 0.0
    plane_patch_half_mm: float = 0.0
    sources: Mapping[str, str] = field(default_factory=dict)

    def declared(self) -> dict[str, float]:
        """The inputs that are not zero, by name (every field but ``sources``, in order)."""
        values = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "sources"}
        return {name: float(value) for name, value in values.items() if value}

    def defaulted(self) -> tuple[str, ...]:
        """Names of the inputs taken from an instrument-class default, in field order."""
        return tuple(
            f.name
            for f in fields(self)
            if str(self.sources.get(f.name, "")).startswith(DEFAULT_SOURCE_PREFIX)
        )


@dataclass(frozen=True)
class RunGeometry:
    """What a run's sensitivities need besides its CalibrationResult (fitted samples only).

    Attributes
    ----------
    plane0 : Plane
        The calibration plane at pose 0 (CPCS).
    angles_deg : array, shape (n_used, 3)
        Logged (α, β, γ) of each fitted sample [deg].
    translations_mm : array, shape (n_used, 3)
        Logged (l, m, n) [mm].
    pivot_mm : array, shape (3,)
        Hexapod rotation centre c [mm].
    reading_window_mm : (float, float)
        The sensor's usable reading window (linearity shapes are defined over it) [mm].
    plane_tilt_covariance_rad2 : array, shape (2, 2), optional
        Covariance of the pose-0 plane's tilts about tangent_basis(n_0) (from CMM points); when
        given it replaces plane_normal_urad, and plane_offset_sd_mm replaces plane_offset_um.
    plane_reference_mm : array, shape (3,), optional
        The point the plane tilts about (the centroid of the CMM points); default: the
        calibration spot.
    """

    plane0: Plane
    angles_deg: Array
    translations_mm: Array
    pivot_mm: Array
    reading_window_mm: tuple[float, float]
    plane_tilt_covariance_rad2: Array | None = None
    plane_offset_sd_mm: float | None = None
    plane_reference_mm: Array | None = None

    # What depends on the logged poses alone is computed once per run and shared by every
    # method's budget of it (read-only; the arrays above are not to be changed after this).

    @cached_property
    def rotations(self) -> Array:
        """R_i of every logged pose (Eq. 6), shape (n_used, 3, 3)."""
        angles = np.asarray(self.angles_deg, dtype=np.float64)
        return _readonly(rotation_matrices(np.radians(angles)))

    @cached_property
    def pose_normals(self) -> Array:
        """n_i = R_i n_0 of every logged pose (Eq. 13, as pose_planes), shape (n_used, 3)."""
        normals, _ = self.pose_planes
        return normals

    @cached_property
    def pose_planes(self) -> tuple[Array, Array]:
        """(normals (n_used, 3), offsets (n_used,) [mm]) of the plane at every logged pose:
        pipelines.calibration.poses.pose_planes on these poses, from :attr:`rotations`."""
        moves = np.asarray(self.translations_mm, dtype=np.float64)
        pivot = np.asarray(self.pivot_mm, dtype=np.float64)
        normals, offsets = transport_plane(self.plane0, self.rotations, moves, pivot)
        return _readonly(normals), _readonly(offsets)

    @cached_property
    def plane_basis(self) -> Array:
        """tangent_basis(n_0) of the pose-0 plane, shape (3, 2)."""
        return _readonly(tangent_basis(self.plane0.normal))

    @cached_property
    def pose_ids(self) -> NDArray[np.intp]:
        """The logged pose of every sample (:func:`pose_groups`), shape (n_used,)."""
        ids = pose_groups(
            np.asarray(self.angles_deg, dtype=np.float64),
            np.asarray(self.translations_mm, dtype=np.float64),
        )
        ids.flags.writeable = False
        return ids


def _readonly(array: Array) -> Array:
    out = np.asarray(array, dtype=np.float64)
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class Budget:
    """Covariance of (O, t) split by source, in one frame (6 × 6 blocks, [mm², mm, -]).

    Attributes
    ----------
    type_a : array, shape (6, 6)
        The fit's own (Type A) covariance.
    random : dict of str to (6, 6)
        Per-run random sources beyond Type A (independent between repeats).
    common : dict of str to (6, m)
        Loadings of common-mode sources (the same input in every repeat).
    in_type_a : dict of str to (6, 6)
        Parts of declared sources that the Type A scatter already holds (shown, not added).
    n_runs : int
        Repeats averaged (1 for a single run).
    curvature_ratio : float
        (|μ| + max |Δμ_k|) / λ_min of t's information (:func:`curvature_ratio`; the largest
        over averaged runs, or the design's when the caller sets it): above
        LINEAR_RATIO_LIMIT the linear budget is not to be relied on [-].
    refitted : bool
        The reading systematics (linearity, residual structure) were propagated by refits at
        their bounds, not by dθ/dp (every averaged run).
    refit_change : float
        The largest factor by which refits of this design (the sensor's weighted and
        unweighted runs) changed a standard uncertainty from the linear budget's
        (:func:`refit_change`); NaN when the design was not refitted. Up to
        REFIT_CHANGE_LIMIT the design is linear and so is this budget, refitted or not.
    """

    type_a: Array
    random: Mapping[str, Array] = field(default_factory=dict)
    common: Mapping[str, Array] = field(default_factory=dict)
    in_type_a: Mapping[str, Array] = field(default_factory=dict)
    n_runs: int = 1
    curvature_ratio: float = 0.0
    refitted: bool = False
    refit_change: float = math.nan

    @property
    def linear(self) -> bool:
        """The estimate is close enough to linear in its inputs for this budget to hold (a
        small curvature ratio, or refits of the design that moved u little), or its reading
        systematics were propagated by refits (:func:`refitted_budget`)."""
        return linear_enough(self.curvature_ratio, self.refitted, self.refit_change)

    @property
    def covariance(self) -> Array:
        """The combined covariance of (O, t), 6 × 6: the sum of every contribution."""
        total = np.zeros((6, 6))
        for part in self.contributions().values():
            total = total + part
        return np.asarray(0.5 * (total + total.T))

    def contributions(self) -> dict[str, Array]:
        """Each source's covariance (6 × 6), Type A first."""
        out = {"type_a": np.asarray(self.type_a)}
        out.update({name: np.asarray(c) for name, c in self.random.items()})
        out.update({name: np.asarray(lo @ lo.T) for name, lo in self.common.items()})
        return out

    def transformed(self, jacobian: Array, extra: Mapping[str, Array] | None = None) -> "Budget":
        """The budget of y = g(O, t) with dy = jacobian d(O, t) (6 × 6), plus extra loadings."""

        def cov(c: Array) -> Array:
            return np.asarray(jacobian @ c @ jacobian.T)

        common = {name: np.asarray(jacobian @ lo) for name, lo in self.common.items()}
        common.update(extra or {})
        return Budget(
            type_a=cov(self.type_a),
            random={name: cov(c) for name, c in self.random.items()},
            common=common,
            in_type_a={name: cov(c) for name, c in self.in_type_a.items()},
            n_runs=self.n_runs,
            curvature_ratio=self.curvature_ratio,
            refitted=self.refitted,
            refit_change=self.refit_change,
        )


def linear_enough(curvature_ratio: float, refitted: bool, refit_change: float = math.nan) -> bool:
    """A budget holds on its design: its reading systematics were refitted, or the design's
    curvature ratio is at most LINEAR_RATIO_LIMIT, or refits of the design changed u by at most
    REFIT_CHANGE_LIMIT (NaN: not refitted, no evidence)."""
    return (
        refitted
        or curvature_ratio <= LINEAR_RATIO_LIMIT
        or refit_change <= REFIT_CHANGE_LIMIT  # NaN compares False
    )


def refit_change(linear: "Budget", refitted: "Budget") -> float:
    """The largest factor (≥ 1, either way) between the standard uncertainties of O_x, O_y,
    O_z and t of a refitted budget and the linear one of the same run [-]."""
    before = np.append(origin_u_um(linear.covariance), direction_u_deg(linear.covariance))
    after = np.append(origin_u_um(refitted.covariance), direction_u_deg(refitted.covariance))
    keep = (before > 0) & (after > 0)
    if not keep.any():
        return 1.0
    q = after[keep] / before[keep]
    return float(np.max(np.maximum(q, 1.0 / q)))


@dataclass(frozen=True)
class _Linearisation:
    """One run's fit linearised about its solution: what every budget term propagates through.

    Attributes
    ----------
    delta : array, shape (n,)
        The fitted readings δ_i [mm].
    angles, moves : array, shape (n, 3)
        Logged pose angles [deg] and translations [mm].
    pivot : array, shape (3,)
        Hexapod rotation centre c [mm].
    normals : array, shape (n, 3)
        Plane normals n_i at each sample's pose.
    direction : array, shape (3,)
        The fitted t.
    weighted : array, shape (n, 5 + p)
        W J, the constraint Jacobian J (with a fitted characteristic's p columns) scaled by
        the effective weights.
    solve_map : array, shape (6, 5 + p)
        dθ₆ = solve_map · Jᵀ W df.
    rotations : array, shape (n, 3, 3)
        R_i of the logged poses (Eq. 6).
    lever : array, shape (n, 3)
        x_i − c − T_i [mm].
    back : array, shape (n, 3)
        y_i, the hit points carried back to pose 0 [mm].
    jacobian : array, shape (n, 5 + p)
        J.
    bread_inverse : array, shape (5 + p, 5 + p)
        (Jᵀ W J − μ I_u)⁻¹.
    weights : array, shape (n,)
        The effective weights W.
    along : array, shape (n,)
        n_i · t, ∂f_i/∂δ_i.
    information : array, shape (5 + p, 5 + p)
        Jᵀ W J (without the multiplier's curvature).
    plane_basis : array, shape (3, 2)
        tangent_basis(n_0) of the pose-0 plane.
    """

    delta: Array
    angles: Array
    moves: Array
    pivot: Array
    normals: Array
    direction: Array
    weighted: Array
    solve_map: Array
    rotations: Array
    lever: Array
    back: Array
    jacobian: Array
    bread_inverse: Array
    weights: Array
    along: Array
    information: Array
    plane_basis: Array
    #: What several budget terms read, computed on first use (:meth:`shapes`, :meth:`centroid`).
    _memo: dict[object, Array] = field(default_factory=dict, repr=False, compare=False)

    @property
    def n(self) -> int:
        """Samples fitted."""
        return int(self.delta.shape[0])

    def shapes(self, window_mm: tuple[float, float], order: int) -> Array:
        """∂f/∂c_k of the reading shapes P_0 … P_order over the window, (n_i · t) P_k(w_i),
        (n, order + 1) (:func:`reading_shapes`; shared by the terms that read them)."""
        key = ("shapes", window_mm, order)
        if key not in self._memo:
            raw = reading_shapes(self.delta, window_mm, order)
            self._memo[key] = raw * self.along[:, np.newaxis]
        return self._memo[key]

    def centroid(self) -> Array:
        """The mean of the hit points carried back to pose 0, shape (3,) [mm]."""
        if "centroid" not in self._memo:
            self._memo["centroid"] = self.back.mean(axis=0)
        return self._memo["centroid"]

    def loading(self, per_sample: Array) -> Array:
        """(6, m) loading of inputs with ∂f/∂p = per_sample (n, m), unit-variance inputs."""
        return np.asarray(self.solve_map @ (self.weighted.T @ per_sample))


def _linearise(result: CalibrationResult, geometry: RunGeometry) -> _Linearisation:
    """The fit of ``result`` linearised about its solution (module docstring: dθ/dp).

    A fitted characteristic (robust) adds its columns (n_i · t)(δ_i − δ_c)^k to J: what it
    absorbs moves c, not (O, t), and the (O, t) rows of the solve map keep only the rest."""
    delta = np.asarray(result.delta_mm, dtype=np.float64)
    n = delta.shape[0]
    angles = np.asarray(geometry.angles_deg, dtype=np.float64)
    moves = np.asarray(geometry.translations_mm, dtype=np.float64)
    if angles.shape != (n, 3) or moves.shape != (n, 3):
        raise ValueError(
            f"angles_deg and translations_mm must have shape ({n}, 3), got {angles.shape}, "
            f"{moves.shape}"
        )
    pivot = np.asarray(geometry.pivot_mm, dtype=np.float64)
    normals = geometry.pose_normals  # pose_planes(plane0, angles, moves, pivot), once per run
    origin = np.asarray(result.origin_mm)
    t = np.asarray(result.direction)
    basis = tangent_basis(t)  # the solve map's; the Jacobian's is taken at t / ‖t‖
    unit = t / np.linalg.norm(t)
    jacobian = point_to_plane_jacobian(
        normals, delta, t, basis if np.array_equal(unit, t) else tangent_basis(unit)
    )
    characteristic = result.characteristic
    along = normals @ t  # ∂f_i/∂δ_i
    if characteristic is not None and characteristic.order > 0:
        columns = powers(delta, characteristic.centre_mm, characteristic.order)
        jacobian = np.hstack([jacobian, along[:, np.newaxis] * columns])
    w = (
        np.ones(n)
        if result.effective_weights is None
        else np.asarray(result.effective_weights, dtype=np.float64)
    )
    weighted = jacobian * w[:, np.newaxis]
    information = jacobian.T @ weighted
    bread = information.copy()
    bread[3:5, 3:5] -= float(result.multiplier_mm2) * np.eye(2)  # curvature of ‖t‖ = 1
    bread_inverse = scaled_inverse(bread)
    solve_map = -expansion(t, basis) @ bread_inverse[:5]  # (6, 5 + p): dθ₆ = solve_map·JᵀW df
    hits = origin + delta[:, np.newaxis] * t  # x_i
    rotations = geometry.rotations
    lever = hits - pivot - moves  # x_i − c − T_i
    back = np.einsum("nji,nj->ni", rotations, lever) + pivot  # y_i in pose-0 coordinates
    return _Linearisation(
        delta,
        angles,
        moves,
        pivot,
        normals,
        t,
        weighted,
        solve_map,
        rotations,
        lever,
        back,
        jacobian,
        bread_inverse,
        w,
        along,
        information,
        geometry.plane_basis,
    )


def curvature_ratio(
    lin: _Linearisation, multiplier_mm2: float, perturbations: Array | None = None
) -> float:
    """(|μ| + max_k |Δμ_k|) / λ_min(S_uu): the curvature of ‖t‖ = 1 against t's weakest
    information [-].

    S_uu = A_uu − A_uO A_OO⁻¹ A_Ou is the information on t's tangent block u with O profiled
    out, A = JᵀWJ (a robust characteristic is held at its estimate). The linear budget takes
    dθ/dp from the normal equations at the solution; the second-order term of ‖t‖ = 1 moves f
    by ½ |du|² δ (n · t), whose size against the first-order term is this ratio. μ is the
    fit's own multiplier (Σ ψ(f_i) δ_i n_i · t); Δμ_k the one a systematic at its bound adds,
    Σ w_i r_ik δ_i (n_i · t) with r_k the part of its ∂f/∂p (``perturbations``, (n, m)) the
    fit leaves in the residuals: an exact fit has μ = 0 and can still be far from linear in
    a reading shape at its bound. Near 0 the estimate is linear in the readings'
    systematics; near 1 a shape at its bound moves t several times as far as dθ/dp predicts.
    """
    information = lin.information[:5, :5]
    keep = [0, 1, 2]
    a_uu = information[3:5, 3:5]
    a_un = information[3:5][:, keep]
    a_nn = information[np.ix_(keep, keep)]
    schur = a_uu - a_un @ scaled_inverse(a_nn) @ a_un.T
    weakest = float(np.min(np.linalg.eigvalsh(0.5 * (schur + schur.T))))
    if not weakest > 0:
        return math.inf
    added = 0.0
    if perturbations is not None and perturbations.shape[1] > 0:
        left = perturbations - lin.jacobian @ (lin.bread_inverse @ (lin.weighted.T @ perturbations))
        added = float(np.max(np.abs((lin.weights * lin.delta * lin.along) @ left)))
    return (abs(float(multiplier_mm2)) + added) / weakest


def _linearity_perturbations(lin: _Linearisation, found: "Systematics") -> Array:
    """∂f/∂c_k × b_k a of the linearity shapes P_0 … P_3 at their bounds, (n, 4) [mm]."""
    shapes = lin.shapes(found.window_mm, READING_SHAPE_ORDER)
    return np.asarray(shapes * shape_bounds() * found.linearity_mm)


def _hexapod_sensitivities(lin: _Linearisation, n0: Array, u_rot: float, u_tr: float) -> Array:
    """(n, 6): ∂f_i/∂(α, β, γ) × u_rot and ∂f_i/∂T × u_tr of every sample."""
    # ∂R/∂α = [e_x]× R, ∂R/∂β = R_x [e_y]× R_xᵀ R, ∂R/∂γ = R [e_z]× (R = Rx Ry Rz, Eq. 6), so
    # (∂R/∂a_j n_0) · lever = (axis_j × n_i) · lever with axis_j = e_x, R_x e_y, and for γ
    # (R (e_z × n_0)) · lever. The cross products with e_x, R_x e_y = (0, cos α, sin α) and
    # e_z are written out (the terms np.cross would form, its zero terms dropped).
    n, normals, lever = lin.n, lin.normals, lin.lever
    alpha = np.radians(lin.angles[:, 0])
    cos_a, sin_a = np.cos(alpha), np.sin(alpha)
    nx, ny, nz = normals[:, 0], normals[:, 1], normals[:, 2]
    lx, ly, lz = lever[:, 0], lever[:, 1], lever[:, 2]
    per_pose = np.empty((n, 6))
    per_pose[:, 0] = -nz * ly + ny * lz  # (e_x × n_i) · lever
    per_pose[:, 1] = (cos_a * nz - sin_a * ny) * lx + sin_a * nx * ly - cos_a * nx * lz
    e_z_cross_n0 = np.array([-n0[1], n0[0], 0.0])
    per_pose[:, 2] = np.einsum("nij,j,ni->n", lin.rotations, e_z_cross_n0, lever)
    per_pose[:, :3] *= u_rot
    per_pose[:, 3:] = -normals * u_tr
    return per_pose


def _hexapod_terms(
    lin: _Linearisation, geometry: RunGeometry, inputs: TypeBInputs
) -> tuple[Array | None, Array | None]:
    """Hexapod pose repeatability: (the part Type A holds, the same-pose correlation added).

    (None, None) without the input; the added part is None with one sample per pose.
    """
    u_rot = inputs.hexapod_rotation_urad * RAD_PER_URAD
    u_tr = inputs.hexapod_translation_um * MM_PER_UM
    if not (u_rot > 0 or u_tr > 0):
        return None, None
    per_pose = _hexapod_sensitivities(lin, geometry.plane0.normal, u_rot, u_tr)
    weighted, solve_map = lin.weighted, lin.solve_map
    pose_ids = geometry.pose_ids
    independent = np.sum(per_pose**2, axis=1)  # variance of f_i from its own pose
    own = weighted.T @ (weighted * independent[:, np.newaxis])
    held = solve_map @ own @ solve_map.T
    if not pose_ids.max() + 1 < lin.n:  # one sample per pose: nothing to add
        return np.asarray(held), None
    # several samples per pose: add their correlation. sums[k] = Σ_(i at pose k) (W J)_iᵀ s_i,
    # (5 + p, 6) per pose, summed over the pose's samples in sample order
    groups = int(pose_ids.max()) + 1
    order = np.argsort(pose_ids, kind="stable")
    starts = np.flatnonzero(np.r_[True, pose_ids[order][1:] != pose_ids[order][:-1]])
    products = weighted[order][:, :, np.newaxis] * per_pose[order][:, np.newaxis, :]
    sums = np.zeros((groups, weighted.shape[1], 6))
    sums[pose_ids[order][starts]] = np.add.reduceat(products, starts, axis=0)
    full = np.einsum("kab,kcb->ac", sums, sums)
    extra = solve_map @ (full - own) @ solve_map.T
    return np.asarray(held), _psd(extra)


def _plane_loading(lin: _Linearisation, geometry: RunGeometry, inputs: TypeBInputs) -> Array | None:
    """The CMM plane at pose 0 (tilts about p_ref, shift along n_0): its (6, 3) loading."""
    tilt_cov = geometry.plane_tilt_covariance_rad2
    offset_sd = geometry.plane_offset_sd_mm
    if tilt_cov is None:
        u_tilt = inputs.plane_normal_urad * RAD_PER_URAD
        tilt_cov = np.eye(2) * u_tilt**2
    if offset_sd is None:
        offset_sd = inputs.plane_offset_um * MM_PER_UM
    if not (np.any(tilt_cov) or offset_sd > 0):
        return None
    reference = (
        geometry.plane_reference_mm
        if geometry.plane_reference_mm is not None
        else _on_plane(geometry.plane0, lin.centroid())
    )
    arms = (lin.back - reference) @ lin.plane_basis  # (n, 2): e_k · (y_i − p_ref)
    tilt_root = _shared_sqrt_psd(np.asarray(tilt_cov, dtype=np.float64))
    per_sample = np.column_stack([arms @ tilt_root, np.full(lin.n, offset_sd)])
    return lin.loading(per_sample)


def reading_shapes(
    delta_mm: Array, window_mm: tuple[float, float], order: int = READING_SHAPE_ORDER
) -> Array:
    """Legendre shapes P_0 … P_order of w = (δ − δ_mid)/δ_half over the window, (n, order + 1).

    Each has max |P_k| = 1 on the window (module docstring: sensor linearity). A window that
    is not finite or empty falls back to the readings' own span."""
    delta = np.asarray(delta_mm, dtype=np.float64)
    low, high = window_mm
    if not (np.isfinite(low) and np.isfinite(high) and high > low):
        low, high = float(delta.min()), float(delta.max())
    w = (delta - 0.5 * (low + high)) / (0.5 * (high - low))
    return np.asarray(np.polynomial.legendre.legvander(w, order))


@dataclass(frozen=True)
class Systematics:
    """The systematic inputs of one run at their bounds, per sample: what the linear budget
    propagates and what Monte Carlo draws (pipelines.uncertainty.montecarlo).

    Attributes
    ----------
    window_mm : (float, float)
        Reading window of the linearity shapes [mm].
    linearity_mm : float
        Bound a of every reading shape [mm] (0: none).
    form_modes_mm : array, shape (n, m)
        Each plane-form mode at its bound, at every sample's hit point [mm] (m = 0: none).
    pivot_sd_mm : float
        u of the pivot per axis [mm].
    structure_span_mm : (float, float)
        The fitted readings' span, over which the residual structure's shapes are defined [mm].
    structure_orders : tuple of int
        Reading shapes k fitted to the residuals beyond their noise (residual structure).
    structure_mm : array, shape (len(structure_orders),)
        Their fitted amplitudes ĉ_k [mm].
    structure_sd_mm : array, shape (len(structure_orders),)
        Their standard errors u(ĉ_k) [mm].
    """

    window_mm: tuple[float, float]
    linearity_mm: float
    form_modes_mm: Array
    pivot_sd_mm: float
    structure_span_mm: tuple[float, float]
    structure_orders: tuple[int, ...]
    structure_mm: Array
    structure_sd_mm: Array


def systematics(
    result: CalibrationResult, geometry: RunGeometry, inputs: TypeBInputs
) -> Systematics:
    """The systematic inputs of ``result``'s run (module docstring), for Monte Carlo."""
    return _systematics(_linearise(result, geometry), result, geometry, inputs)


def _systematics(
    lin: _Linearisation, result: CalibrationResult, geometry: RunGeometry, inputs: TypeBInputs
) -> Systematics:
    span = (float(lin.delta.min()), float(lin.delta.max()))
    orders, amplitudes, sds = _residual_structure(
        lin, result, span, inputs.linearity_um * MM_PER_UM
    )
    return Systematics(
        window_mm=geometry.reading_window_mm,
        linearity_mm=inputs.linearity_um * MM_PER_UM,
        form_modes_mm=_form_modes(lin, geometry, inputs),
        pivot_sd_mm=inputs.pivot_um * MM_PER_UM,
        structure_span_mm=span,
        structure_orders=orders,
        structure_mm=amplitudes,
        structure_sd_mm=sds,
    )


def _linearity_loading(lin: _Linearisation, found: Systematics) -> Array | None:
    """Sensor linearity (P_0 … P_3 at the bound, rectangular): its (6, 4) loading."""
    if not found.linearity_mm > 0:
        return None
    shapes = lin.shapes(found.window_mm, READING_SHAPE_ORDER)  # × ∂f_i/∂δ_i = n_i · t
    return lin.loading(shapes * shape_bounds() * found.linearity_mm / SQRT3)


def _form_modes(lin: _Linearisation, geometry: RunGeometry, inputs: TypeBInputs) -> Array:
    """(n, 6) plane-form modes at their bounds at every hit point (module docstring) [mm]."""
    if not inputs.plane_form_um > 0:
        return np.zeros((lin.n, 0))
    patch = inputs.plane_patch_half_mm or DEFAULT_PLANE_PATCH_HALF_MM
    half_pv = 0.5 * inputs.plane_form_um * MM_PER_UM
    arms = (lin.back - lin.centroid()) @ lin.plane_basis  # (n, 2)
    spans = np.maximum(np.max(np.abs(arms), axis=0), 1e-9)  # s_1, s_2 [mm]
    unit = arms / spans  # in [−1, 1]
    scale = np.pi * spans / patch  # π s / L per axis
    u, v = unit[:, 0], unit[:, 1]
    modes = np.column_stack(
        [
            np.ones(lin.n),
            scale[0] * u,
            scale[1] * v,
            0.5 * scale[0] ** 2 * u**2,
            scale[0] * scale[1] * u * v,
            0.5 * scale[1] ** 2 * v**2,
        ]
    )
    return np.asarray(half_pv * modes)


def _form_loading(lin: _Linearisation, found: Systematics) -> Array | None:
    """Plane form modes (rectangular, each at its bound): their (6, m) loading."""
    if found.form_modes_mm.shape[1] == 0:
        return None
    return lin.loading(found.form_modes_mm / SQRT3)


def _pivot_loading(lin: _Linearisation, n0: Array, found: Systematics) -> Array | None:
    """Hexapod pivot per axis: ∂f_i/∂c = n_0 − R_i n_0 (Eq. 13), its (6, 3) loading."""
    if not found.pivot_sd_mm > 0:
        return None
    moved = np.einsum("nij,j->ni", lin.rotations, n0)
    return lin.loading((n0 - moved) * found.pivot_sd_mm)


def _residual_structure(
    lin: _Linearisation,
    result: CalibrationResult,
    window_mm: tuple[float, float],
    linearity_mm: float = 0.0,
) -> tuple[tuple[int, ...], Array, Array]:
    """Reading shapes the residuals hold beyond their noise: (orders, ĉ_k [mm], u(ĉ_k) [mm]).

    Each shape's part outside the fit's span (S⊥ = S − J (JᵀWJ)⁻¹ JᵀW S, a characteristic's
    columns included) is regressed on the residuals with the fit's weights; shapes with less
    than VISIBLE_SHARE of their norm outside the span are confounded with the fit and left to
    the linearity term. √(ĉ_k² + u(ĉ_k)²) is capped at b_k A (module docstring), ĉ_k and
    u(ĉ_k) scaled together, A = max(linearity_mm, min(the visible structure's largest
    |value|, the largest |residual|) / |n · t|)."""
    residuals = np.asarray(result.residuals_um, dtype=np.float64) * MM_PER_UM
    if residuals.shape[0] != lin.n or lin.n <= lin.jacobian.shape[1] + STRUCTURE_SHAPE_ORDER + 1:
        return (), np.zeros(0), np.zeros(0)
    along = lin.along
    shapes = lin.shapes(window_mm, STRUCTURE_SHAPE_ORDER)
    # Tukey's ψ′ is negative beyond its inflection: those samples carry no evidence here
    w = np.clip(lin.weights, 0.0, None)
    perp = shapes - lin.jacobian @ (lin.bread_inverse @ (lin.weighted.T @ shapes))
    share = np.sqrt((w @ perp**2) / (w @ shapes**2))
    visible = np.flatnonzero(share > VISIBLE_SHARE)
    if visible.size == 0:
        return (), np.zeros(0), np.zeros(0)
    x = perp[:, visible]
    normal_matrix = x.T @ (x * w[:, np.newaxis])
    scale = np.sqrt(np.diag(normal_matrix))
    # shapes that are collinear after the fit share one amplitude (pseudo-inverse)
    inverse = _hermitian_pinv(normal_matrix / np.outer(scale, scale), 1e-8)
    inverse = inverse / np.outer(scale, scale)
    amplitude = inverse @ (x.T @ (w * residuals))
    dof = max(lin.n - lin.jacobian.shape[1] - visible.size, 1)
    left = residuals - x @ amplitude
    sigma2 = float(np.sum(w * left**2)) / dof
    sd = np.sqrt(np.clip(np.diag(inverse) * sigma2, 0.0, None))
    keep = np.abs(amplitude) > STRUCTURE_SIGNIFICANCE * sd
    if not np.any(keep):
        return (), np.zeros(0), np.zeros(0)
    cosine = np.where(np.abs(along) > 1e-6, along, 1e-6)
    seen = np.abs(x[:, keep] @ amplitude[keep] / cosine)
    shown = np.abs(residuals / cosine)[w > 0]  # the structure seen is within the residuals
    bound_mm = max(float(linearity_mm), min(float(np.max(seen)), float(np.max(shown))))
    size = np.hypot(amplitude, sd)
    ceiling = STRUCTURE_BOUNDS[visible] * bound_mm
    scale = np.where(size > ceiling, ceiling / np.where(size > 0, size, 1.0), 1.0)
    amplitude, sd = amplitude * scale, sd * scale
    return (
        tuple(int(k) for k in visible[keep]),
        np.asarray(amplitude[keep]),
        np.asarray(sd[keep]),
    )


def _hermitian_pinv(matrix: Array, rcond: float) -> Array:
    """np.linalg.pinv(matrix, rcond, hermitian=True) of a real symmetric matrix, the same
    operations in the same order (eigh, singular values |λ| in descending order with their
    signs moved into v, those above rcond × the largest inverted), without its wrappers."""
    values, vectors = np.linalg.eigh(matrix)
    order = np.argsort(np.abs(values))[::-1]
    s = np.abs(values)[order]
    u = vectors[:, order]
    v = u * np.sign(values)[order][np.newaxis, :]
    large = s > rcond * np.max(s)
    s = np.divide(1, s, where=large, out=s)
    s[~large] = 0
    return np.asarray(np.matmul(v, np.multiply(s[:, np.newaxis], u.T)))


def _structure_loading(lin: _Linearisation, found: Systematics) -> Array | None:
    """Residual structure (uncorrected bias, u = √(ĉ² + u(ĉ)²)): its (6, 6) loading, one
    column per shape P_0 … P_5 (zero where no structure was found: the repeats' loadings
    average column by column)."""
    if not found.structure_orders:
        return None
    shapes = lin.shapes(found.structure_span_mm, STRUCTURE_SHAPE_ORDER)  # × n_i · t
    u = np.zeros(STRUCTURE_SHAPE_ORDER + 1)
    u[list(found.structure_orders)] = np.sqrt(found.structure_mm**2 + found.structure_sd_mm**2)
    return lin.loading(shapes * u)


def run_budget(result: CalibrationResult, geometry: RunGeometry, inputs: TypeBInputs) -> Budget:
    """The uncertainty budget of one calibration run in CPCS.

    Parameters
    ----------
    result : CalibrationResult
        Any method's result; its effective_weights and covariance are used.
    geometry : RunGeometry
        Plane, logged poses and pivot of the fitted samples (same order as result.delta_mm).
    inputs : TypeBInputs
        The declared inputs.
    """
    lin = _linearise(result, geometry)
    random: dict[str, Array] = {}
    common: dict[str, Array] = {}
    in_type_a: dict[str, Array] = {}
    held, correlated = _hexapod_terms(lin, geometry, inputs)
    if held is not None:
        in_type_a["hexapod"] = held
    if correlated is not None:
        random["hexapod"] = correlated
    found = _systematics(lin, result, geometry, inputs)
    for name, loading in (
        ("plane", _plane_loading(lin, geometry, inputs)),
        ("linearity", _linearity_loading(lin, found)),
        ("form", _form_loading(lin, found)),
        ("pivot", _pivot_loading(lin, geometry.plane0.normal, found)),
        ("residual_structure", _structure_loading(lin, found)),
    ):
        if loading is not None:
            common[name] = loading
    return Budget(
        type_a=np.asarray(result.covariance),
        random=random,
        common=common,
        in_type_a=in_type_a,
        curvature_ratio=curvature_ratio(
            lin, result.multiplier_mm2, _linearity_perturbations(lin, found)
        ),
    )


#: Refits one run's samples with changed readings: (normals (n, 3), offsets (n,) [mm],
#: readings (n,) [mm]) → the method's result (as pipelines.uncertainty.montecarlo refits).
Refit = Callable[[Array, Array, Array], CalibrationResult]


def refitted_budget(
    budget: Budget,
    result: CalibrationResult,
    geometry: RunGeometry,
    inputs: TypeBInputs,
    refit: Refit,
) -> Budget:
    """``budget`` with its reading systematics propagated by refits instead of dθ/dp.

    Where the estimate is not linear in the readings (a large curvature ratio: the paper's
    grid), dθ/dp misjudges how far a reading shape at its bound moves t (a 3 µm P_2 moved t
    2.3× as far). Each shape s_k (linearity P_0 … P_3 at ±b_k a; each residual-structure
    shape at ±√(ĉ² + u(ĉ)²)) is added to the readings and the run refitted: θ(±B) − θ̂ =
    ±g B + h B² to second order, so the loading takes the odd part g B (over √3 for the
    rectangular linearity inputs, as is for the structure's standard u) and the even part
    h B² (over √5 for a rectangular input: E[(h c²)²] = h² B⁴/5 about θ̂; as is for the
    structure). A refit that fails (a local minimum at the bound) leaves the budget as it
    was (``refitted`` False)."""
    lin = _linearise(result, geometry)
    found = _systematics(lin, result, geometry, inputs)
    normals, offsets = geometry.pose_planes
    base = np.hstack([np.asarray(result.origin_mm), lin.direction])

    def moved(extra_mm: Array) -> Array:
        fitted = refit(normals, offsets, lin.delta + extra_mm)
        t = np.asarray(fitted.direction)
        sign = 1.0 if float(t @ lin.direction) >= 0 else -1.0
        return np.hstack([np.asarray(fitted.origin_mm), sign * t]) - base

    def columns(shapes: Array, bounds: Array, odd: float, even: float) -> Array:
        # (6, 2m): the odd parts in the linear loading's column order, then the even parts
        # (a linear loading is the same with zero even parts: mean_budget pads it so)
        out = np.zeros((6, 2 * shapes.shape[1]))
        for k in range(shapes.shape[1]):
            if not bounds[k] > 0:
                continue
            plus, minus = moved(bounds[k] * shapes[:, k]), moved(-bounds[k] * shapes[:, k])
            out[:, k] = 0.5 * (plus - minus) / odd
            out[:, shapes.shape[1] + k] = 0.5 * (plus + minus) / even
        return out

    common = dict(budget.common)
    try:
        if found.linearity_mm > 0:
            shapes = reading_shapes(lin.delta, found.window_mm)
            common["linearity"] = columns(
                shapes, shape_bounds() * found.linearity_mm, SQRT3, math.sqrt(5.0)
            )
        if found.structure_orders:
            shapes = reading_shapes(lin.delta, found.structure_span_mm, STRUCTURE_SHAPE_ORDER)
            sizes = np.zeros(STRUCTURE_SHAPE_ORDER + 1)
            sizes[list(found.structure_orders)] = np.hypot(
                found.structure_mm, found.structure_sd_mm
            )
            common["residual_structure"] = columns(shapes, sizes, 1.0, 1.0)
    except (CalibrationError, np.linalg.LinAlgError, ValueError):
        return budget
    return replace(budget, common=common, refitted=True)


def pose_groups(angles: Array, moves: Array) -> NDArray[np.intp]:
    """Index of the logged pose of every sample (samples logged at one pose share it)."""
    rows = np.hstack([angles, moves])
    order = np.lexsort(rows.T[::-1])
    changes = np.any(rows[order][1:] != rows[order][:-1], axis=1)
    labels = np.empty(rows.shape[0], dtype=np.intp)
    labels[order] = np.concatenate([[0], np.cumsum(changes)])
    return labels


def _on_plane(plane: Plane, point: Array) -> Array:
    return np.asarray(point - plane.signed_distance_mm(point[np.newaxis])[0] * plane.normal)


def _sqrt_psd(matrix: Array) -> Array:
    """L with L Lᵀ = matrix for a symmetric positive semi-definite matrix."""
    values, vectors = np.linalg.eigh(0.5 * (matrix + matrix.T))
    return np.asarray(vectors * np.sqrt(np.clip(values, 0.0, None)))


def _shared_sqrt_psd(matrix: Array) -> Array:
    """:func:`_sqrt_psd` of a small input that many budgets share (a station's registration
    covariance, the plane's tilt covariance), computed once per distinct matrix (read-only)."""
    square = np.ascontiguousarray(matrix, dtype=np.float64)
    return _sqrt_psd_of(square.tobytes(), square.shape[0])


@lru_cache(maxsize=256)
def _sqrt_psd_of(data: bytes, size: int) -> Array:
    root = _sqrt_psd(np.frombuffer(data, dtype=np.float64).reshape(size, size))
    root.flags.writeable = False
    return root


def _psd(matrix: Array) -> Array:
    """The nearest positive semi-definite matrix (negative eigenvalues clipped)."""
    root = _sqrt_psd(matrix)
    return np.asarray(root @ root.T)


def _padded(matrix: Array, shape: tuple[int, ...]) -> Array:
    """A loading with zero columns appended up to ``shape`` (a linear loading beside a refitted
    one: the refitted one's extra columns are even parts the linear one has as 0)."""
    if matrix.shape == shape:
        return matrix
    out = np.zeros(shape)
    out[:, : matrix.shape[1]] = matrix
    return out


def mean_budget(budgets: Sequence[Budget]) -> Budget:
    """Budget of the mean of R runs: covariances average down (Σ C / R²), loadings do not
    (common-mode inputs are the same in every run: the mean's loading is the mean loading)."""
    r = len(budgets)
    if r == 0:
        raise ValueError("mean_budget needs at least one budget")

    def average(parts: list[Mapping[str, Array]], power: int) -> dict[str, Array]:
        # a source some runs lack (residual structure found in one repeat only) is zero there
        names = list(dict.fromkeys(name for p in parts for name in p))
        out = {}
        for name in names:
            shape = max((p[name].shape for p in parts if name in p), key=lambda s: s[-1])
            total = sum((_padded(p[name], shape) if name in p else np.zeros(shape)) for p in parts)
            out[name] = np.asarray(total / r**power)
        return out

    return Budget(
        type_a=np.asarray(sum(b.type_a for b in budgets) / r**2),
        random=average([b.random for b in budgets], 2),
        common=average([b.common for b in budgets], 1),
        in_type_a=average([b.in_type_a for b in budgets], 2),
        n_runs=r,
        curvature_ratio=max(b.curvature_ratio for b in budgets),
        refitted=all(b.refitted for b in budgets),
        refit_change=max((b.refit_change for b in budgets), key=_nan_last),
    )


def _nan_last(value: float) -> float:
    """Sort key: NaN below every number (max then picks a number when there is one)."""
    return -math.inf if math.isnan(value) else value


@dataclass(frozen=True)
class Consistency:
    """χ² test of the scatter between repeats against the predicted per-run random part.

    χ² = Σ_r (θ_r − θ̄)ᵀ C̄⁻¹ (θ_r − θ̄) over θ = (O, u) (5-DOF, u in the tangent plane of the
    mean t), C̄ the mean of the runs' random covariance (Type A + per-run sources; common-mode
    sources cancel in θ_r − θ̄); χ² ~ χ²(5 (R − 1)) when the prediction is right.
    """

    chi2: float
    dof: int
    p_value: float

    @property
    def consistent(self) -> bool:
        """p ≥ CONSISTENCY_ALPHA (0.1 %)."""
        return self.p_value >= CONSISTENCY_ALPHA


CONSISTENCY_ALPHA = 1e-3
"""Significance of the repeat-scatter χ² test: a warning when p < 0.1 % (12 tests per run of
6 sensors × 2 methods: a false alarm in about 1 % of honest runs)."""


def repeat_consistency(
    origins_mm: ArrayLike, directions: ArrayLike, budgets: Sequence[Budget]
) -> Consistency | None:
    """χ² consistency of R ≥ 2 runs with their predicted random covariance; None for R < 2."""
    origins = np.asarray(origins_mm, dtype=np.float64)
    directions_ = np.asarray(directions, dtype=np.float64)
    r = origins.shape[0]
    if r < 2:
        return None
    mean_t = directions_.mean(axis=0)
    mean_t /= np.linalg.norm(mean_t)
    basis = tangent_basis(mean_t)
    theta = np.hstack([origins - origins.mean(axis=0), (directions_ - mean_t) @ basis])
    theta -= theta.mean(axis=0)
    jacobian_map = expansion(mean_t, basis)
    predicted = sum(
        jacobian_map.T
        @ (b.type_a + sum((c for c in b.random.values()), np.zeros((6, 6))))
        @ jacobian_map
        for b in budgets
    ) / len(budgets)
    inverse = scaled_inverse(np.asarray(predicted))
    chi2 = float(np.einsum("ri,ij,rj->", theta, inverse, theta))
    dof = 5 * (r - 1)
    from scipy import special  # here, not at import: scipy.special imports scipy.linalg

    return Consistency(chi2=chi2, dof=dof, p_value=float(special.chdtrc(dof, chi2)))


def origin_u_um(covariance: ArrayLike) -> Array:
    """Standard uncertainty of each component of O (k = 1) from a 6 × 6 covariance [µm]."""
    c = np.asarray(covariance, dtype=np.float64)
    return np.asarray(np.sqrt(np.clip(np.diag(c)[:3], 0.0, None)) * 1e3)


def direction_u_deg(covariance: ArrayLike) -> float:
    """u_t: √ trace of the t block, the RMS angle between estimate and truth [deg]."""
    c = np.asarray(covariance, dtype=np.float64)
    return float(np.degrees(np.sqrt(max(float(np.trace(c[3:, 3:])), 0.0))))


def wcs_budget(
    budget: Budget,
    origin_cpcs_mm: ArrayLike,
    direction_cpcs: ArrayLike,
    transform: RigidTransform,
    registration_covariance: Array | None,
) -> Budget:
    """The budget of (O^W, t^W) = (R O + T, R t): every CPCS source rotated by R, plus the
    registration as a common-mode loading (the same transform serves every repeat of a station).
    Without a registration covariance the registration is not in the budget (the caller says so).
    """
    from pipelines.registration.uncertainty import wcs_jacobians

    carry, by_registration = wcs_jacobians(origin_cpcs_mm, direction_cpcs, transform)
    extra = {}
    if registration_covariance is not None:
        extra["registration"] = np.asarray(
            by_registration @ _shared_sqrt_psd(np.asarray(registration_covariance))
        )
    return budget.transformed(carry, extra)
