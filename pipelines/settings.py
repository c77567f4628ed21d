"""Run settings: what a run may be told, and how the dataset manifest and defaults fill the rest."""

import math
from dataclasses import asdict, dataclass
from typing import Any

DEFAULT_BINS = 20  # K of Eq. 18, as in the paper's Fig. 7
DEFAULT_SETTLED_FRACTION = (
    0.25  # final part of a stage whose median gives "D (Aft.)" (method.md §6)
)
DEFAULT_TOLERANCE_UM = 76.0  # tooling-inspection requirement quoted by the paper
#: Coverage factor of every expanded uncertainty U = k u: the verdicts (pipelines.run.conformity),
#: run.json and the report's bands (ISO 14253-1 decisions, JCGM 100 §6.2 with k = 2).
COVERAGE_K = 2.0
DEFAULT_HOLDOUT_FOLDS = 5
DEFAULT_TRACKER_MPE_UM = (15.0, 6.0)  # laser tracker MPE ±(15 µm + 6 µm/m)
DEFAULT_CHARACTERISTIC_MAX_ORDER = 3  # robust method (docs/robust.md): cubic at most
DEFAULT_WORKING_RANGE_M = 7.0  # the paper's production-site range: 15 + 6 · 7 = 57 µm
# Instrument-class defaults of the Type B inputs a dataset does not declare in dataset.toml
# [uncertainty] (docs/uncertainty.md "Defaults"): each the class's specification read as the
# budget reads a declared value.
#: Eddy-current displacement sensor: linearity ±0.25 % of full scale (a typical datasheet's
#: figure), full scale = the sensor's range_max_mm in sensors.csv [-].
DEFAULT_LINEARITY_FS_FRACTION = 0.0025
#: Calibration plane of a lapped/ground target: flatness 2 µm peak to valley over its CMM patch.
DEFAULT_PLANE_FLATNESS_UM = 2.0
#: Half-width of the patch a plane's flatness holds over (the CMM patch) [mm].
DEFAULT_PLANE_PATCH_HALF_MM = 50.0
#: Hexapod class PI H-811: repeatability 3 µrad / 0.15 µm per axis read as the pose's σ.
DEFAULT_HEXAPOD_ROTATION_URAD = 3.0
DEFAULT_HEXAPOD_TRANSLATION_UM = 0.15
#: Hexapod pivot: the controller's rotation centre against the true one, per axis [µm].
DEFAULT_PIVOT_UM = 10.0
#: CMM class (MPE_E ≈ 2 µm over the probed volume, read as 2σ): u per point coordinate [µm].
DEFAULT_CMM_POINT_UM = 1.0
#: Fitted CMM plane without its points: u of its normal per tilt axis and of its offset, for
#: DEFAULT_CMM_POINT_UM on a 3 × 3 grid of ±25 mm (σ/√Σu², σ/√9).
DEFAULT_PLANE_NORMAL_URAD = 16.0
DEFAULT_PLANE_OFFSET_UM = 0.33
#: Largest K of Eq. 18: far above any useful histogram (the paper uses 20), far below the memory
#: a histogram per fit would take (10⁹ bins asked numpy for 7 GiB).
MAX_BINS = 10_000
#: `microdisp plan`: poses per calibration run, the design's minimum to a maximum that plans in
#: ≈ 20 s and 0.5 GB (measured: 20 000 poses, 2 sensors, 19.7 s, 466 MB peak; 10⁹ ran 75 s into
#: a MemoryError), and calibration runs per sensor (pipelines.planning.checks).
PLAN_POSES_BOUNDS = (12, 20_000)
PLAN_REPEATS_BOUNDS = (1, 100)


def bins_problem(value: object) -> str | None:
    """Why ``value`` cannot be K of Eq. 18, or None (one rule for dataset.toml and ``--bins``)."""
    if not isinstance(value, int) or isinstance(value, bool):
        return f"must be a whole number from 1 to {MAX_BINS}, got {value!r}"
    if not 1 <= value <= MAX_BINS:
        return f"must be from 1 to {MAX_BINS}, got {value}"
    return None


def epsilon_problem(value: object) -> str | None:
    """Why ``value`` cannot be ε of Eq. 19 [mm], or None (dataset.toml and ``--epsilon-mm``)."""
    if (
        not isinstance(value, int | float)
        or isinstance(value, bool)
        or not math.isfinite(value)
        or value < 0
    ):
        return f"must be a finite number ≥ 0 [mm], got {value!r}"
    return None


@dataclass(frozen=True)
class RunSettings:
    """Settings of one run. ``None`` means: take it from dataset.toml, else the default.

    Attributes
    ----------
    bins : int | None
        K of Eq. 18 [-].
    epsilon_mm : float | None
        ε of Eq. 19 [mm]; None = RMS of the unweighted residuals of the same run (method.md §4).
    pivot_mm : tuple[float, float, float] | None
        Hexapod rotation centre in CPCS [mm].
    baseline_stage : str | None
        Monitoring stage whose median reading is δ_ref; None = the first stage in time.
    settled_fraction : float
        Final fraction of each stage used for "D (Aft.)" [-].
    tolerance_um : float
        Accuracy requirement the report checks against [µm].
    holdout_folds : int
        k of the k-fold hold-out used when a sensor has no validation planes [-].
    tracker_mpe_um : tuple[float, float]
        Laser-tracker MPE (constant [µm], per metre [µm/m]).
    working_range_m : float
        Range over which the tracker's MPE is evaluated for the error budget [m].
    characteristic_max_order : int
        Largest order p of the sensor characteristic the robust method may fit (0 = none);
        the order itself is chosen by BIC [-].
    """

    bins: int | None = None
    epsilon_mm: float | None = None
    pivot_mm: tuple[float, float, float] | None = None
    baseline_stage: str | None = None
    settled_fraction: float = DEFAULT_SETTLED_FRACTION
    tolerance_um: float = DEFAULT_TOLERANCE_UM
    holdout_folds: int = DEFAULT_HOLDOUT_FOLDS
    tracker_mpe_um: tuple[float, float] = DEFAULT_TRACKER_MPE_UM
    working_range_m: float = DEFAULT_WORKING_RANGE_M
    characteristic_max_order: int = DEFAULT_CHARACTERISTIC_MAX_ORDER

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready view (tuples become lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}
